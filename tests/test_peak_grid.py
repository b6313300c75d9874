"""Peaks from the solution, not the save grid (issues 22 item 9 and 23).

``simulate`` samples its dense output on a peak grid (<= 0.1 ms) whatever ``n_save`` is; the
criteria and the reported peaks are taken there and refined between samples. Checks: the
refinement on known functions (fast), the criteria at n_save 151 against 12001 and against a
10x finer peak grid (slow), and the head peaks of a 10 s run saved at 601 samples (slow)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import neckjax as nj
from neckjax.metrics import injury, peaks
from neckjax.simulation.simulate import PEAK_MAX_SAMPLES, peak_grid_size

CRITERIA = ("NIC", "Nij", "Nkm", "IVNIC", "LIMFRAC", "NTE", "NTF", "NCE", "NCF", "NEA", "NFA",
            "NEP", "NFP", "IVNIC_C4-C5", "IVNIC_C6-C7")  # fmt: skip


def test_peak_grid_size():
    assert peak_grid_size(0.0, 0.3) == 16385  # 15000 intervals -> 16384: spacing 18 us <= 20 us
    assert peak_grid_size(0.0, 0.25) == 16385  # same bucket: no new compile
    assert peak_grid_size(0.0, 0.3, None) == peak_grid_size(0.0, 0.3, 0.0) == 0  # none
    assert peak_grid_size(0.0, 1e3) == PEAK_MAX_SAMPLES
    with pytest.raises(ValueError, match="peak_dt"):
        peak_grid_size(0.0, 0.3, -2e-5)


def test_refined_peak_on_known_functions():
    # a cosine peak between samples: the largest sample misses it by O(h^2), the parabola by O(h^4)
    h = 2e-3
    t = np.arange(0.0, 0.2, h)
    t_peak, w = 0.0731, 2 * math.pi / 0.1
    x = jnp.asarray(np.cos(w * (t - t_peak)) * (t < 0.12))
    coarse = float(injury.peak_max(x, refine=False))
    fine = float(injury.peak_max(x))
    assert 1.0 - coarse > 1e-3  # the sample misses the peak (0.3 of a step away)
    assert abs(fine - 1.0) < (w * h) ** 4 / 24  # exact to the parabola's truncation
    # a quadratic is reproduced exactly, including under a mask and along another axis
    q = jnp.asarray(5.0 - (t - 0.0333) ** 2 * 1e3)
    assert float(injury.peak_max(q)) == pytest.approx(5.0, abs=1e-12)
    both = jnp.stack([q, q - 1.0], axis=-1)  # (n_t, 2), time on axis 0
    np.testing.assert_allclose(injury.peak_max(both, axis=0), [5.0, 4.0], atol=1e-12)
    # the arg-max sample at the mask's edge is not refined (its neighbour is outside)
    mask = jnp.asarray(t < 0.03)
    assert float(injury.peak_max(q, where=mask)) == pytest.approx(float(q[mask].max()))
    end = int(np.searchsorted(t, 0.066))  # a signed peak of -5 at 33.3 ms inside [0, 66 ms)
    peak, when = peaks._peak(t, -np.asarray(q), end, True)
    assert (peak, when) == (pytest.approx(-5.0, abs=1e-12), pytest.approx(0.0333, abs=1e-12))


class _Series:
    """Stand-in on a peak grid (``dense_grid``: refined maxima)."""

    dense_grid = True

    def __init__(self, t, **kw):
        self.t = jnp.asarray(t)
        n = self.t.size
        for k in ("oc_fx", "oc_fz", "oc_my"):
            setattr(self, k, jnp.asarray(kw.get(k, np.zeros(n)), float))
        acc = np.zeros((n, 9, 2))
        acc[:, 7, 0] = kw.get("ax_c1", 0.0)
        self.points_acc, self.points_vel = jnp.asarray(acc), jnp.zeros((n, 9, 2))


def test_quadrant_boundary_and_window_edge_peaks():
    # tension rising linearly while the moment turns from extension to flexion at t* = 10.5 ms:
    # NTE (tension-extension) rises up to the boundary M = 0, where it is Fz(t*)/4500 exactly
    t = np.arange(0.0, 0.02, 1e-3)
    fz = 4500.0 * (0.5 + 10.0 * t)
    my = 10.0 * (t - 0.0105)
    out = injury.nij(_Series(t, oc_fz=fz, oc_my=my))
    assert float(out["NTE"]) == pytest.approx(0.5 + 10.0 * 0.0105, rel=1e-12)
    assert float(out["NTE"]) > fz[10] / 4500 + abs(my[10]) / 125 + 4e-3  # above the last sample
    assert float(out["NTF"]) == pytest.approx(fz[-1] / 4500 + my[-1] / 310, rel=1e-12)
    # NIC increasing through the end of its 150 ms window: the value at 150 ms, not at a sample
    t = np.arange(0.0, 0.3, 7e-3)
    r = _Series(t, ax_c1=-1000.0 * t)  # a_rel = 1000 t -> NIC = 200 t
    assert float(injury.nic(r)) == pytest.approx(200 * 0.150, rel=1e-12)


@pytest.mark.slow  # two compiles of the solver (two save-grid sizes) and a 10x finer peak grid
def test_criteria_do_not_depend_on_the_save_grid():
    """Issue 23: at 151 saved samples the sampled maxima were 6.5 % (NIC) and 4.2 % (Nij) low."""
    case, p = nj.builtin("rear-32kmh"), nj.sagittal()
    kw = dict(t_end=0.3, rtol=1e-5, atol=1e-7)

    def crit(**more):
        r = nj.simulate(p, case.pulse, **kw, **more)
        c = injury.criteria(r, params=p)
        c["NIC_front"] = injury.nic(r, direction="front")
        return {k: float(v) for k, v in c.items()}

    coarse, dense = crit(n_save=151), crit(n_save=12001)
    finer = crit(n_save=151, peak_dt=5e-6)  # 65537 samples of the dense output
    unrefined = crit(n_save=151, peak_dt=0.0)  # the old behaviour: maxima over the saved samples
    for k in coarse:
        assert coarse[k] == pytest.approx(dense[k], rel=1e-4, abs=1e-12), k
        assert coarse[k] == pytest.approx(finer[k], rel=1e-4, abs=1e-12), k
    for k in CRITERIA[:4]:
        assert coarse[k] == pytest.approx(finer[k], rel=1e-5), k  # the margin under 1e-4
    assert unrefined["NIC"] < 0.95 * finer["NIC"]  # the test would catch the save-grid bias
    assert unrefined["Nij"] < 0.97 * finer["Nij"]


@pytest.mark.slow  # a 10 s solve, twice
def test_head_peaks_of_a_long_run_do_not_depend_on_the_save_grid():
    """Issue 22 item 9: ``simulate --t-end 10`` at 601 samples reported head x 143.3 mm for 146.4."""
    case, p = nj.builtin("rear-32kmh"), nj.sagittal()
    runs = [nj.simulate(p, case.pulse, t_end=10.0, n_save=n, max_steps=65536) for n in (601, 40001)]
    a, b = (peaks.peak_summary(r, window="primary") for r in runs)
    for k in ("head_x_m", "head_z_m", "head_rot_rad", "oc_fz_N", "oc_my_Nm"):
        assert a[k]["peak"] == pytest.approx(b[k]["peak"], rel=1e-4), k
        assert a[k]["time_s"] == pytest.approx(b[k]["time_s"], abs=1e-4), k
    sampled = float(np.abs(np.asarray(runs[0].head_x)).max())
    assert abs(a["head_x_m"]["peak"]) > sampled + 1e-3  # the 601-sample grid missed > 1 mm


def test_batched_peak_grid_outputs_equal_each_member():
    """``Response.fine`` of a batch (one compiled program over the batch) gives each member's own
    ``fine()``: made-up states on a short peak grid, so no solve is compiled."""
    import functools

    import diffrax
    import equinox as eqx

    from neckjax.model.dynamics import HeadNeck, initial_state
    from neckjax.simulation.simulate import _response

    pulse = nj.builtin("rear-32kmh").pulse
    t = jnp.linspace(0.0, 0.01, 5)
    stats = {k: jnp.asarray(7) for k in ("num_steps", "num_accepted_steps", "num_rejected_steps")}
    make = eqx.filter_jit(functools.partial(_response, fine_t=t))  # one program, not op by op
    members = []
    for a in (0.01, -0.02):
        field = HeadNeck(nj.sagittal(), pulse)
        y0 = initial_state("1dof")
        ys = y0 + a * jnp.sin(40.0 * t)[:, None] * jnp.arange(1, y0.size + 1)
        members.append(make(field, t[:2], ys[:2], diffrax.RESULTS.successful, stats, fine_y=ys))
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *members)
    together = batch.fine()
    assert together.dense_grid and together.head_x.shape == (2, t.size)
    for i, member in enumerate(members):
        alone = member.fine()
        for name in ("head_x", "head_rot", "oc_fz", "oc_my", "points_acc", "kinetic"):
            np.testing.assert_allclose(np.asarray(getattr(together, name)[i]),
                                       np.asarray(getattr(alone, name)), rtol=1e-12, atol=1e-15,
                                       err_msg=name)
    assert np.abs(np.asarray(together.head_rot[0] - together.head_rot[1])).max() > 1e-4
