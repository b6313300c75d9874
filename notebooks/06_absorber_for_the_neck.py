# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 06 · An absorber for the neck
#
# The vehicle pulse drives the seat + occupant through frustum crush absorbers; the seat's
# acceleration is the T1 pulse of the neck model; NIC, Nij and Nkm follow — and gradients flow from
# NIC back to the absorber's wall thickness, taper and radius. Equations: `docs/design.md`.
#
# The built-in `rear-32kmh` half-sine (Δv 5 m/s in 100 ms, 78.5 m/s² peak) is used as the
# *vehicle* pulse: on the rigid seat it is exactly the T1 pulse of the built-in case.
# `SMOKE=1` shrinks the sweeps and skips the gradient and the optimisation.

# %%
import math
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import neckjax as nj
from neckjax.design import ChainOptions, crush_curve, evaluate
from neckjax.design.absorber import CrushCurve
from neckjax.design.chain import neck_criteria
from neckjax.design.seat import seat_response
from neckjax.frustum import FrustumDesign
from neckjax.metrics import injury

SMOKE = os.environ.get("SMOKE", "0") == "1"
case = nj.builtin("rear-32kmh")
vehicle, params, m = case.pulse, nj.sagittal(), 75.0
opts = ChainOptions(rtol=1e-4, atol=1e-6)  # neck over 0-150 ms (the NIC window)

# %% [markdown]
# ## What 100 mm of stroke allows: an ideal constant-force absorber
# A plateau force `F_c = m A` clips the half-sine: the seat follows the vehicle until
# `m a_v = F_c`, then accelerates at `A` until it has caught up. Less force, more crush.

# %%
ONE = jnp.asarray(1.0)  # one absorber (an array: a Python float would be static under jit)
N_NODES = 20  # the frustum curve below has one node per fold (20 folds): same shapes, one compile


def constant_curve(force):
    e = jnp.linspace(0.0, 0.3, N_NODES + 1)
    return CrushCurve(e, force * e, 0.5 * (e[1:] + e[:-1]), jnp.full(N_NODES, force),
                      jnp.asarray(0.3), jnp.asarray(2e7), jnp.asarray(0.0), jnp.asarray(True),
                      jnp.asarray(True))  # fmt: skip


@eqx.filter_jit
def seat_and_neck(curve, n):
    """Seat on n absorbers of this curve, then the neck: (seat, criteria, response)."""
    s = seat_response(vehicle.t, vehicle.ax, curve, n, m)
    crit, resp = neck_criteria(params, vehicle, s, opts)
    return s, crit, resp


# an absorber that never crushes returns the vehicle pulse bit for bit: the rigid seat
rigid_seat, rigid_crit, rigid_resp = seat_and_neck(constant_curve(1e7), ONE)
assert np.array_equal(np.asarray(rigid_seat.a_seat), np.asarray(vehicle.ax))
print("rigid seat: " + ", ".join(f"{k} = {float(v):.3g}" for k, v in rigid_crit.items()))
plateaus = [40.0, 50.0, 70.0] if SMOKE else [30.0, 35.0, 40.0, 45.0, 50.0, 55.0, 60.0, 70.0]
rows = []
fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
t = np.asarray(vehicle.t) * 1e3
ax[0].plot(t, np.asarray(vehicle.ax), "k", label="vehicle = rigid seat")
for A in plateaus:
    s, c, _ = seat_and_neck(constant_curve(m * A), ONE)
    rows.append((A, float(s.u_max), float(c["NIC"])))
    ax[0].plot(t, np.asarray(s.a_seat), label=f"A = {A:g} m/s²")
    print(f"plateau {A:4.0f} m/s²: crush {float(s.u_max) * 1e3:6.1f} mm, NIC {float(c['NIC']):6.2f} m²/s²")
ax[0].set(xlim=(0, 200), xlabel="t [ms]", ylabel="a_x [m/s²]")
ax[0].legend(fontsize=7)
r = np.array(rows)
ax[1].plot(r[:, 1] * 1e3, r[:, 2], "o-")
ax[1].axhline(float(rigid_crit["NIC"]), color="k", ls=":", label="rigid seat")
ax[1].axhline(0.7 * float(rigid_crit["NIC"]), color="g", ls="--", label="-30 %")
ax[1].axvline(100.0, color="r", ls="--", label="100 mm available")
ax[1].set(xlabel="crush u_max [mm]", ylabel="NIC [m²/s²]")
ax[1].legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# Around 41 m/s² (3.1 kN on 75 kg) uses the 100 mm; NIC falls by about half. A short stroke
# (60-70 m/s²) is *worse* than the rigid seat: the seat pulse then ends in a large step when
# crushing stops, and NIC(t) peaks there (see the NIC(t) plot below). So the
# absorber must be weak and use most of the stroke — an order of magnitude weaker than the thesis'
# foam-filled Table 7.1 sample (tens of kN): an empty, thin, narrow frustum.

# %% [markdown]
# ## The frustum's crush curve
# Fold-mean forces F̄_i (eq 7.24) at the fold centres, the default of the seat model; the
# fold-resolved cell averages carry the kinematic model's singular fold-start spikes.

# %%
design = FrustumDesign(t0=0.9e-3, alpha=math.radians(2.0), R_top=20e-3, L=140e-3,
                       sigma_y=125e6, sigma_foam=0.0, rho_foam=0.0)  # fmt: skip
curve = eqx.filter_jit(crush_curve)(design)
fig, ax = plt.subplots(figsize=(5.5, 3.4))
ax.plot(np.asarray(curve.u_nodes) * 1e3, np.asarray(curve.force) / 1e3, "o-", label="fold means")
if not SMOKE:
    cells = eqx.filter_jit(lambda d: crush_curve(d, force_model="cells"))(design)
    ax.plot(np.asarray(cells.u_nodes) * 1e3, np.asarray(cells.force) / 1e3, lw=0.8, label="cells")
ax.axvline(float(curve.stroke) * 1e3, color="k", ls=":", label="usable stroke 0.75 L")
ax.set(xlim=(0, 150), ylim=(0, 8), xlabel="crush u [mm]", ylabel="F [kN]")
ax.legend()
plt.show()
print(f"absorber mass {float(curve.mass) * 1e3:.1f} g; fold means "
      f"{float(curve.force[0]) / 1e3:.2f}-{float(curve.force[6]) / 1e3:.2f} kN over 7 folds")  # fmt: skip

# %% [markdown]
# ## End to end: vehicle → absorber → seat → neck

# %%
assert curve.force.shape == (N_NODES,)
seat, crit, resp = seat_and_neck(curve, ONE)
for k in ("NIC", "Nij", "Nkm"):
    v, v0 = float(crit[k]), float(rigid_crit[k])
    print(f"{k}: rigid {v0:.3g} -> absorber {v:.3g} ({100 * (1 - v / v0):.1f} % lower)")
print(f"crush {float(seat.u_max) * 1e3:.1f} mm of {float(curve.stroke) * 1e3:.0f} mm usable")
fig, ax = plt.subplots(1, 2, figsize=(10, 3.4))
ax[0].plot(t, np.asarray(vehicle.ax), "k", label="vehicle = rigid seat")
ax[0].plot(t, np.asarray(seat.a_seat), label="seat (T1)")
ax[0].set(xlim=(0, 200), xlabel="t [ms]", ylabel="a_x [m/s²]")
ax[0].legend()
for r_, lab in ((rigid_resp, "rigid"), (resp, "absorber")):
    a_rel, v_rel = injury.nic_relative(r_)
    ax[1].plot(np.asarray(r_.t) * 1e3, np.asarray(injury.nic_series(a_rel, v_rel)), label=lab)
ax[1].set(xlabel="t [ms]", ylabel="NIC(t) [m²/s²]")
ax[1].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Gradients from NIC back to the geometry (skipped under SMOKE)
# One reverse pass through the neck ODE, the seat time stepping and every fold's implicit (m, h)
# optimum. Per unit: mm for t0 and R_top, degree for α.

# %%
if not SMOKE:
    names = ("t0", "alpha", "R_top")
    unit = {"t0": 1e-3, "alpha": math.pi / 180, "R_top": 1e-3}

    def nic_of(x):
        d = design
        for i, nm in enumerate(names):
            d = eqx.tree_at(lambda q, nm=nm: getattr(q, nm), d, x[i])
        return evaluate(d, jnp.asarray(1.0), vehicle, params, m, options=opts).criteria["NIC"]

    x0 = jnp.asarray([float(getattr(design, n)) for n in names])
    g = eqx.filter_jit(jax.grad(nic_of))(x0)
    for i, nm in enumerate(names):
        print(f"dNIC/d{nm} = {float(g[i]) * unit[nm]:+.3f} m²/s² per {'deg' if nm == 'alpha' else 'mm'}")

# %% [markdown]
# ## Optimisation
# `neckjax design` runs the multistart optimisation of the shipped configuration
# (`neckjax/design/default.toml`) and writes the optimum, the criteria before/after, F(u), the
# pulses, neck overlays and the convergence history; see the README for the measured numbers.
