"""Pulse readers: LS-DYNA keyword curves and pulse CSVs (units in the header)."""

import os
from pathlib import Path

import numpy as np
import pytest

from neckjax.io.lsdyna import read_key_curves, read_key_pulse
from neckjax.io.pulse_csv import read_pulse_csv

MIRROR = Path(os.environ.get("NECKJAX_DATA_MIRROR", "NECKJAX_DATA_MIRROR-unset"))  # conftest.py
STEMPER_KEY = MIRROR / "stemper2004-rear/raw/acceleration_pulse_1.8-nooff.key"
KANG_KEY = MIRROR / "kang2018-headneck/raw/Kang-2018.key"
G0 = 9.80665


def _integral(p, t0, t1):
    t = np.linspace(t0, t1, 20001)
    ax, _ = p.accel(t)
    return float(np.trapezoid(np.asarray(ax), t))


# ---- LS-DYNA, real files ------------------------------------------------------------------------
def test_stemper_key_pulse():
    p = read_key_pulse(STEMPER_KEY, time_unit="ms", accel_unit="mm/ms^2")
    t, ax = p.samples()["t"], p.samples()["ax"]
    assert t[0] == pytest.approx(-0.5) and t[-1] == pytest.approx(1.0)  # padding points
    assert ax.max() == pytest.approx(27.3, abs=0.1)  # ~27 m/s^2
    assert t[np.argmax(ax)] == pytest.approx(0.038)
    assert _integral(p, 0.0, 0.2) == pytest.approx(1.83, abs=0.01)  # documented Δv 1.83 m/s
    assert not p.has_rotation and np.all(p.samples()["az"] == 0)


def test_stemper_parameter_reference_is_resolved():
    (c,) = read_key_curves(STEMPER_KEY).values()
    assert c.lcid == 1500 and c.title == "1.83-m/s-T1 acceleration pulse"
    assert c.offa == 0.0  # &Offsetc from *PARAMETER "R Offsetc 0"
    assert c.sfa == 1.0 and c.sfo == 1.0


def test_kang_key_pulse_raw_units():
    # The file scales g by SFO=0.01 (~ mm/ms^2) and shifts time by OFFA=300 ms: raw numbers are g, ms.
    p = read_key_pulse(KANG_KEY, time_unit="ms", accel_unit="g", curve=1500, apply_scale=False)
    t, ax = p.samples()["t"], p.samples()["ax"]
    assert ax.max() / G0 == pytest.approx(11.3, abs=0.05)
    assert t[np.argmax(ax)] * 1e3 == pytest.approx(28.0, abs=0.5)
    assert _integral(p, 0.0, 0.2) == pytest.approx(3.16, abs=0.01)


def test_kang_key_pulse_scaled_as_lsdyna_does():
    p = read_key_pulse(KANG_KEY, time_unit="ms", accel_unit="mm/ms^2",
                       curve="Kang-2018_T1_accleration-14-km-per-h")
    t, ax = p.samples()["t"], p.samples()["ax"]
    assert t[0] == pytest.approx(0.0)  # -300 ms + OFFA 300 ms
    assert t[np.argmax(ax)] == pytest.approx(0.3 + 0.027872)
    assert ax.max() == pytest.approx(11.279 * 0.01 * 1e3)  # SFO 0.01, mm/ms^2 -> m/s^2


def test_kang_key_several_curves_need_a_choice():
    with pytest.raises(ValueError, match=r"holds 2 curves.*1500.*1510.*curve="):
        read_key_pulse(KANG_KEY, time_unit="ms", accel_unit="g")
    with pytest.raises(ValueError, match="no curve with id 7"):
        read_key_pulse(KANG_KEY, time_unit="ms", accel_unit="g", curve=7)


def test_key_units_are_required_and_checked():
    with pytest.raises(TypeError):
        read_key_pulse(STEMPER_KEY)  # keyword files carry no units
    with pytest.raises(ValueError, match="unknown acceleration unit"):
        read_key_pulse(STEMPER_KEY, time_unit="ms", accel_unit="furlong/fortnight^2")


def test_kang_duplicate_time_policy():
    with pytest.raises(ValueError, match="repeats"):
        read_key_pulse(KANG_KEY, time_unit="ms", accel_unit="g", curve=1500, duplicate_times="error")


# ---- LS-DYNA, synthetic formats -----------------------------------------------------------------
_CARD1 = "".join(f.rjust(10) for f in ["7", "0", "&sc", "3.", "-&off", "1."])
FIXED = """$ comment
*KEYWORD
*PARAMETER
R sc      2.0       I off     10
*DEFINE_CURVE
""" + _CARD1 + """
                 0.0                 0.0
                10.0                 2.0
                20.0                 0.0
*END
*DEFINE_CURVE
         8
garbage after END is never read
"""

FREE = """*KEYWORD
*PARAMETER
R,tsc,0.001
*DEFINE_CURVE_TITLE
my pulse
3,0,&tsc,9.81,,
0.0,0.0
5.,1.0
10.0, 0.0
*DEFINE_CURVE
4,,,,,
0,0
1,1
*END
"""

LONG = """*KEYWORD LONG=Y
*DEFINE_CURVE
                   5                   0                  1.                  2.
                                     0.0                                     0.0
                                     1.0                                     1.0
*END
"""


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_fixed_format_with_parameters_scale_and_offset(tmp_path):
    f = _write(tmp_path, "fixed.key", FIXED)
    curves = read_key_curves(f)
    assert list(curves) == [7]  # the block after *END is ignored
    c = curves[7]
    assert (c.sfa, c.sfo, c.offa, c.offo) == (2.0, 3.0, -10.0, 1.0)
    np.testing.assert_allclose(c.x, 2.0 * (np.array([0, 10, 20]) - 10.0))
    np.testing.assert_allclose(c.y, 3.0 * (np.array([0, 2, 0]) + 1.0))


def test_free_format_title_and_real_parameter(tmp_path):
    f = _write(tmp_path, "free.k", FREE)
    curves = read_key_curves(f)
    assert curves[3].title == "my pulse" and curves[3].sfa == 0.001 and curves[3].sfo == 9.81
    p = read_key_pulse(f, time_unit="s", accel_unit="m/s^2", curve="my pulse", direction="-z")
    np.testing.assert_allclose(p.samples()["t"], [0.0, 0.005, 0.01])
    np.testing.assert_allclose(p.samples()["az"], [0.0, -9.81, 0.0])
    np.testing.assert_allclose(p.samples()["ax"], 0.0)
    assert curves[4].sfa == 1.0  # empty field -> default


def test_long_format(tmp_path):
    c = read_key_curves(_write(tmp_path, "long.key", LONG))[5]
    assert c.sfo == 2.0
    np.testing.assert_allclose(c.y, [0.0, 2.0])


@pytest.mark.parametrize(
    "text, match",
    [
        ("*DEFINE_CURVE\n1,0,&nope\n0,0\n1,1\n", r"line 2: SFA refers to &nope"),
        ("*DEFINE_CURVE\n1\n0,0\n1,x\n", r"line 4: ordinate: cannot read 'x'"),
        ("*DEFINE_CURVE\n1\n0,0\n", r"1 point\(s\)"),
        ("*DEFINE_CURVE\n1\n0,0\n1,1\n*DEFINE_CURVE\n1\n0,0\n1,1\n", "defined twice"),
        ("*DEFINE_CURVE\n1\n0,0\n1\n", "exactly two values"),
        ("*KEYWORD\n*NODE\n1,0,0,0\n*END\n", "no \\*DEFINE_CURVE"),
    ],
)
def test_malformed_keyword_files(tmp_path, text, match):
    f = _write(tmp_path, "bad.key", text)
    with pytest.raises(ValueError, match=match) as err:
        read_key_pulse(f, time_unit="ms", accel_unit="g")
    assert "bad.key" in str(err.value)


def test_decreasing_abscissa(tmp_path):
    f = _write(tmp_path, "dec.key", "*DEFINE_CURVE\n1\n0,0\n2,1\n1,0\n")
    with pytest.raises(ValueError, match="abscissa decreases"):
        read_key_pulse(f, time_unit="ms", accel_unit="g")


# ---- CSV ---------------------------------------------------------------------------------------
def test_csv_si_layout(tmp_path):
    f = _write(tmp_path, "p.csv", "t_s,ax_m_s2,az_m_s2,theta_t1_rad\n0,0,0,0\n0.001,-3,1,0.01\n0.002,0,0,0.02\n")
    p = read_pulse_csv(f)
    np.testing.assert_allclose(p.samples()["t"], [0, 0.001, 0.002])
    np.testing.assert_allclose(p.samples()["ax"], [0, -3, 0])
    np.testing.assert_allclose(p.samples()["az"], [0, 1, 0])
    np.testing.assert_allclose(p.samples()["theta"], [0, 0.01, 0.02])
    assert p.has_rotation and p.name == "p"


def test_csv_without_rotation(tmp_path):
    p = read_pulse_csv(_write(tmp_path, "p.csv", "t_s,ax_m_s2,az_m_s2\n0,0,0\n0.001,-3,1\n"))
    assert not p.has_rotation


def test_csv_other_units_and_comments(tmp_path):
    text = "# a comment\nt_ms,ax_g,theta_t1_deg\n0,0,0\n# inside\n1,-1,90\n2,0,180\n"
    p = read_pulse_csv(_write(tmp_path, "p.csv", text))
    np.testing.assert_allclose(p.samples()["t"], [0, 0.001, 0.002])
    np.testing.assert_allclose(p.samples()["ax"], [0, -G0, 0])
    np.testing.assert_allclose(p.samples()["az"], 0.0)
    np.testing.assert_allclose(p.samples()["theta"], [0, np.pi / 2, np.pi])


def test_csv_bracket_units(tmp_path):
    p = read_pulse_csv(_write(tmp_path, "p.csv", "t [ms],az [mm/ms^2]\n0,0\n1,1\n"))
    np.testing.assert_allclose(p.samples()["az"], [0, 1000.0])


@pytest.mark.parametrize(
    "text, match",
    [
        ("t,ax,az\n0,0,0\n1,1,1\n", r"column 't' has no unit"),
        ("t_s,ax_m_s2,ay_m_s2\n0,0,0\n1,1,1\n", r"unknown column 'ay_m_s2'"),
        ("t_s,ax_furlong\n0,0\n1,1\n", r"column 'ax_furlong'.*unknown acceleration unit"),
        ("t_s,ax_m_s2\n0,0\n0.002,1\n0.001,0\n", r"line 4, field 't_s': unsorted time"),
        ("t_s,ax_m_s2\n0,0\n0.001,1\n0.001,0\n", r"line 4, field 't_s': duplicate time"),
        ("t_s,ax_m_s2\n0,0\n0.001,nan\n", r"line 3, field 'ax_m_s2': NaN"),
        ("t_s,ax_m_s2\n0,0\n", r"1 data row\(s\)"),
        ("t_s,ax_m_s2\n0,0\n0.001,1.2.3\n", r"line 3, field 'ax_m_s2': malformed number '1.2.3'"),
        ("t_s,ax_m_s2\n0,0\n0.001\n", r"line 3: 1 fields"),
        ("ax_m_s2,az_g\n0,0\n1,1\n", r"no time column"),
        ("t_s,theta_t1_rad\n0,0\n1,1\n", r"no acceleration column"),
        ("", r"empty file"),
    ],
)
def test_csv_errors_name_file_and_field(tmp_path, text, match):
    f = _write(tmp_path, "bad.csv", text)
    with pytest.raises(ValueError, match=match) as err:
        read_pulse_csv(f)
    assert "bad.csv" in str(err.value)


def test_read_pulse_dispatch(tmp_path):
    from neckjax.io import read_pulse

    p = read_pulse(STEMPER_KEY, time_unit="ms", accel_unit="mm/ms^2")
    assert p.samples()["ax"].max() == pytest.approx(27.311)
    q = read_pulse(_write(tmp_path, "p.csv", "t_ms,ax_g\n0,0\n1,1\n"))
    assert q.samples()["ax"][1] == pytest.approx(G0)


@pytest.mark.parametrize("kind", ["uniform", "random", "clustered"])
def test_segment_lookup_equals_binary_search(kind):
    """The O(1) table lookup of the sample interval gives the binary search's answer on any grid,
    including sample times themselves and times outside the samples."""
    import jax
    import jax.numpy as jnp

    from neckjax.simulation.pulse import Pulse

    rng = np.random.default_rng(3)
    t = {"uniform": np.arange(0.0, 0.3, 1e-4),
         "random": np.cumsum(rng.uniform(1e-5, 3e-4, 2000)),
         "clustered": np.r_[1e-9 * np.arange(6), np.linspace(1e-3, 0.1, 100)]}[kind]  # fmt: skip
    pulse = Pulse.from_arrays(t, np.sin(30.0 * t))
    tp = np.asarray(pulse.t)
    tq = np.r_[t[0] - 1.0, tp, tp[:-1] + np.diff(tp) * rng.uniform(size=tp.size - 1), tp[-1] + 1.0]
    ref = np.clip(np.searchsorted(tp, tq, side="right") - 1, 0, tp.size - 2)
    got = np.asarray(jax.vmap(pulse._segment)(jnp.asarray(tq)))
    np.testing.assert_array_equal(got, ref)
    if kind == "clustered":  # 6 samples within 5 ns of each other: binary search, not the table
        assert pulse.lookup_steps == 0
    else:
        from neckjax.simulation.pulse import MAX_LOOKUP_STEPS

        assert 1 <= pulse.lookup_steps <= (1 if kind == "uniform" else MAX_LOOKUP_STEPS)


def test_stack_pulses_unifies_the_lookup():
    import jax.numpy as jnp

    from neckjax.simulation.pulse import Pulse, stack_pulses

    a = Pulse.from_arrays(np.linspace(0.0, 0.1, 200), np.ones(200))
    t = np.sort(np.r_[np.linspace(0.0, 0.1, 198), 0.05 + 1e-7, 0.05 + 2e-7])
    b = Pulse.from_arrays(t, np.ones(200))
    assert a.lookup_steps != b.lookup_steps
    s = stack_pulses([a, b])
    assert s.t.shape == (2, a.t.shape[0])
    assert s.lookup_steps == max(a.lookup_steps, b.lookup_steps)
    for i, p in enumerate((a, b)):
        tq = jnp.asarray([0.0, 0.05 + 1.5e-7, 0.0999, 0.2])
        ref = np.clip(np.searchsorted(np.asarray(p.t), np.asarray(tq), side="right") - 1, 0,
                      p.t.shape[0] - 2)
        import jax

        one = jax.tree_util.tree_map(lambda x: x[i], s)
        np.testing.assert_array_equal(np.asarray(jax.vmap(one._segment)(tq)), ref)
