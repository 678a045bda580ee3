"""The cage truth models: the thesis's sine unchanged, a drifting period, a JONSWAP sea of the stated Hs and Tp."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from cagetrack.cage import JONSWAP_BAND, CageMotion, JonswapCage, jonswap_harmonics, jonswap_spectrum
from cagetrack.errors import OutOfRangeError

DT_S = 0.125


def test_sine_without_drift_is_the_thesis_formula_to_the_bit():
    """With no drift, depth and rate are mean + A sin(2 pi t / T + phase) and its derivative, bit for bit."""
    c = CageMotion(3.0, 0.5, 20.0, 0.3)
    for t in np.arange(0.0, 200.0, 0.125):
        w = 2.0 * math.pi / 20.0
        assert c.depth_m(t) == 3.0 + 0.5 * math.sin(w * t + 0.3)
        assert c.rate_m_s(t) == 0.5 * w * math.cos(w * t + 0.3)


def _upward_crossings(t: np.ndarray, z: np.ndarray) -> np.ndarray:
    i = np.nonzero((z[:-1] < 0) & (z[1:] >= 0))[0]
    return t[i] - z[i] * (t[i + 1] - t[i]) / (z[i + 1] - z[i])  # linear interpolation


@pytest.mark.parametrize("drift", [2.0, -1.5])
def test_drifting_period_sets_the_time_between_crossings(drift):
    """Each cycle lasts the drifted period T(t) = T0 + d t / 60 at its middle (to second order), depth is continuous."""
    c = CageMotion(0.0, 1.0, 15.0, 0.0, drift)
    t = np.arange(0.0, 300.0, 0.01)
    z = np.array([c.depth_m(x) for x in t])
    shortest = min(15.0, 15.0 + drift * 300.0 / 60.0)
    assert np.max(np.abs(np.diff(z))) <= 2 * math.pi / shortest * 0.01 * 1.001  # |dz/dt| <= A w_max: no jump
    up = _upward_crossings(t, z)
    periods, mids = np.diff(up), (up[1:] + up[:-1]) / 2
    # a cycle lasts int dt over one phase turn: T(mid) up to (a T)^2 / 12 relative, a = d / 60
    a = drift / 60.0
    np.testing.assert_allclose(periods, 15.0 + a * mids, rtol=(a * 20.0) ** 2 / 12 + 1e-4)


def test_drifting_rate_is_the_derivative_of_depth():
    """rate_m_s is the time derivative of depth_m (central differences), with and without drift."""
    for c in (CageMotion(3.0, 0.5, 20.0, 0.2), CageMotion(3.0, 0.5, 12.0, 1.0, 3.0),
              JonswapCage(3.0, 0.6, 12.0, seed=4)):
        for t in (0.0, 17.3, 99.9, 140.0):
            h = 1e-4
            fd = (c.depth_m(t + h) - c.depth_m(t - h)) / (2 * h)
            assert c.rate_m_s(t) == pytest.approx(fd, abs=1e-6)


def test_drift_to_a_zero_period_is_refused():
    """A drift that takes the period to zero makes the depth undefined there: refused, not extrapolated."""
    c = CageMotion(3.0, 0.5, 10.0, 0.0, -6.0)  # T = 10 - t / 10: zero at 100 s
    c.depth_m(50.0)
    with pytest.raises(OutOfRangeError):
        c.depth_m(100.0)


@pytest.mark.parametrize("hs, tp, gamma", [(0.5, 20.0, 3.3), (0.3, 12.0, 3.3), (0.6, 15.0, 1.0), (0.6, 8.0, 7.0)])
def test_jonswap_series_has_the_seas_standard_deviation(hs, tp, gamma):
    """Over one repeat, the heave's standard deviation is Hs / 4 within DNV's A_gamma normalisation (a few %) and
    sqrt(m0) of the spectrum's own integral within the band truncation (< 0.5 % of the energy above 4 wp)."""
    c = JonswapCage(3.0, hs, tp, gamma, seed=11)
    t = np.arange(0.0, c.repeat_s, DT_S)
    z = np.array([c.depth_m(x) for x in t]) - 3.0
    m0, _ = integrate.quad(lambda w: float(jonswap_spectrum(np.array([w]), hs, tp, gamma)[0]), 0.05, 60.0,
                           limit=400, points=[2 * math.pi / tp])
    assert abs(np.mean(z)) < 0.01 * hs  # cross terms vanish over the repeat: the mean is the set mean
    assert np.std(z) == pytest.approx(math.sqrt(m0), rel=0.01)
    assert np.std(z) == pytest.approx(hs / 4.0, rel=0.05)


@pytest.mark.parametrize("tp", [8.0, 12.0, 20.0])
def test_jonswap_series_peaks_at_the_peak_period(tp):
    """The periodogram over one repeat peaks at 2 pi / Tp, within one harmonic spacing (band / harmonics)."""
    c = JonswapCage(0.0, 0.5, tp, seed=3, harmonics=128)
    n = int(round(c.repeat_s / DT_S))
    z = np.array([c.depth_m(k * DT_S) for k in range(n)])
    power = np.abs(np.fft.rfft(z)) ** 2
    w = 2 * math.pi * np.fft.rfftfreq(n, DT_S)
    dw = (JONSWAP_BAND[1] - JONSWAP_BAND[0]) * (2 * math.pi / tp) / 128
    assert abs(w[np.argmax(power[1:]) + 1] - 2 * math.pi / tp) <= dw


def test_jonswap_is_reproducible_from_its_seed():
    """The same seed gives the same sea; another seed another sea of the same spectrum."""
    a, b, other = JonswapCage(3.0, 0.5, 15.0, seed=5), JonswapCage(3.0, 0.5, 15.0, seed=5), JonswapCage(3.0, 0.5, 15.0,
                                                                                                       seed=6)
    ts = np.arange(0.0, 150.0, 1.0)
    za, zb, zo = ([c.depth_m(t) for t in ts] for c in (a, b, other))
    assert za == zb
    assert np.max(np.abs(np.subtract(za, zo))) > 0.05
    np.testing.assert_array_equal(a.harmonic_amplitudes_m, other.harmonic_amplitudes_m)


def test_jonswap_amplitude_bounds_the_heave():
    """amplitude_m (the reports' deepest cage) is never exceeded by |depth - mean|."""
    c = JonswapCage(3.0, 0.6, 12.0, seed=2)
    z = np.array([c.depth_m(t) for t in np.arange(0.0, 600.0, DT_S)])
    assert np.max(np.abs(z - 3.0)) <= c.amplitude_m


def test_jonswap_harmonics_of_many_seas_are_each_seas_own_series():
    """jonswap_harmonics for m seas at once gives each sea's frequencies and amplitudes as its own JonswapCage
    has them (frequencies to the bit; amplitudes to 1e-15 relative, numpy's array log beside math.log)."""
    rng = np.random.default_rng(2)
    hs, tp, gamma = rng.uniform(0.1, 1.0, 40), rng.uniform(10.0, 25.0, 40), rng.uniform(1.0, 5.0, 40)
    w, a = jonswap_harmonics(hs, tp, gamma, 200)
    assert w.shape == a.shape == (40, 200)
    for i in range(40):
        sea = JonswapCage(hs_m=float(hs[i]), tp_s=float(tp[i]), gamma=float(gamma[i]), harmonics=200)
        np.testing.assert_array_equal(w[i], sea.omega_rad_s)
        np.testing.assert_allclose(a[i], sea.harmonic_amplitudes_m, rtol=1e-15, atol=0)
