"""SAE J211-1 CFC filters: frequency response, phase, input checks."""

import numpy as np
import pytest

from neckjax.experiments.signal import CFC_CLASSES, cfc_filter, cfc_gain, j211_coefficients, sample_period


def _steady_gain(f, cfc, dt, n_periods=40):
    t = np.arange(0.0, n_periods / f, dt)
    x = np.sin(2 * np.pi * f * t)
    y = cfc_filter(x, cfc, dt=dt)
    m = slice(len(t) // 4, 3 * len(t) // 4)  # away from the ends
    return np.sqrt(np.mean(y[m] ** 2) / np.mean(x[m] ** 2)), t, x, y, m


@pytest.mark.parametrize("cfc", [60, 180, 600, 1000])
def test_minus_3db_at_standard_corner(cfc):
    # J211-1: the -3 dB frequency F_N of each class (100, 300, 1000, 1650 Hz; nominal values, the
    # exact -3 dB point of the 2.0775 design is 1.667 CFC, hence 0.15 dB for CFC 1000).
    dt = 1.0 / (20 * 2.0775 * cfc)  # well above Nyquist for the design frequency
    g, *_ = _steady_gain(CFC_CLASSES[cfc], cfc, dt)
    assert 20 * np.log10(g) == pytest.approx(-3.0, abs=0.15)


@pytest.mark.parametrize("cfc", [60, 180, 600, 1000])
def test_passband_inside_j211_corridor(cfc):
    # J211-1 Fig. 1: from 0.1 F_H up to F_H = CFC the gain lies within +0.5/-1 dB.
    dt = 1.0 / (20 * 2.0775 * cfc)
    for frac in (0.1, 0.5, 1.0):
        g, *_ = _steady_gain(frac * cfc, cfc, dt)
        db = 20 * np.log10(g)
        assert -1.0 <= db <= 0.5, (frac, db)
        assert g == pytest.approx(cfc_gain(frac * cfc, cfc, dt), rel=1e-6)


def test_stopband_attenuation():
    # 4-pole roll-off: at 10 x CFC the gain is far below the J211 -40 dB/decade bound at that point.
    dt = 1e-5
    g, *_ = _steady_gain(600.0, 60, dt)
    assert 20 * np.log10(g) < -40


def test_phaseless():
    # Forward + backward: no lag. The filtered sine peaks where the input does.
    dt = 1e-4
    g, t, x, y, m = _steady_gain(40.0, 60, dt)
    xc = np.correlate(y[m], x[m], mode="full")
    lag = np.argmax(xc) - (len(x[m]) - 1)
    assert lag == 0
    # and y is in phase with x: y = g x within round-off in the interior
    np.testing.assert_allclose(y[m], g * x[m], atol=1e-9)


def test_symmetric_pulse_stays_symmetric():
    dt = 1e-4
    t = np.arange(3001) * dt  # symmetric about 0.15 s
    x = np.exp(-(((t - 0.15) / 0.01) ** 2))
    y = cfc_filter(x, 60, t=t)
    np.testing.assert_allclose(y, y[::-1], atol=1e-12)
    assert t[np.argmax(y)] == pytest.approx(0.15, abs=dt)


def test_constant_and_ramp_pass_unchanged():
    t = np.arange(0, 0.1, 1e-4)
    np.testing.assert_allclose(cfc_filter(np.full_like(t, 3.0), 180, t=t), 3.0, atol=1e-12)
    np.testing.assert_allclose(cfc_filter(2 * t - 1, 180, t=t), 2 * t - 1, atol=1e-9)


def test_coefficients_match_j211_formulas():
    # CFC 60 at 10 kHz, computed by hand from the J211-1 Appendix C formulas.
    b, a = j211_coefficients(60, 1e-4)
    wd = 2 * np.pi * 60 * 2.0775
    wa = np.tan(wd * 1e-4 / 2)
    a0 = wa**2 / (1 + np.sqrt(2) * wa + wa**2)
    np.testing.assert_allclose(b, [a0, 2 * a0, a0])
    assert b.sum() / a.sum() == pytest.approx(1.0)  # unit DC gain


def test_multichannel_axis():
    t = np.arange(0, 0.1, 1e-4)
    x = np.stack([np.sin(2 * np.pi * 30 * t), np.cos(2 * np.pi * 90 * t)])
    y = cfc_filter(x, 60, t=t, axis=1)
    np.testing.assert_allclose(y[1], cfc_filter(x[1], 60, t=t))


def test_input_checks():
    t = np.arange(0, 0.01, 1e-4)
    with pytest.raises(ValueError, match="uniformly sampled"):
        tt = t.copy()
        tt[50] += 3e-5
        cfc_filter(np.sin(t), 60, t=tt)
    with pytest.raises(ValueError, match="at least"):
        cfc_filter(np.zeros(5), 60, dt=1e-4)
    with pytest.raises(ValueError, match="sampling rate"):
        cfc_filter(np.zeros(100), 1000, dt=1e-3)  # 1 kHz cannot carry CFC 1000
    with pytest.raises(ValueError, match="NaN"):
        x = np.zeros(100)
        x[3] = np.nan
        cfc_filter(x, 60, dt=1e-4)
    with pytest.raises(ValueError, match="exactly one"):
        cfc_filter(np.zeros(100), 60)
    with pytest.raises(ValueError, match="strictly increasing"):
        sample_period(-t)
