"""The cage estimator and period identification, against the cage's true motion (cagetrack.cage)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from cagetrack.cage import CageMotion, JonswapCage
from cagetrack.errors import NonFiniteInputError, OutOfRangeError
from vehicle_agent.estimators.cage import (
    CageEstimator,
    CageIdentifier,
    convergence_time_s,
    exosystem,
    identify_periods,
    transition,
)

DT_S = 0.125  # 8 Hz readings
PERIODS_S = (8.0, 12.0, 20.0, 30.0, 45.0, 60.0)


def sine_cage(period_s: float, seed: int) -> CageMotion:
    """A 0.5 m cage at 3 m, started at a random phase."""
    phase = float(np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi))
    return CageMotion(mean_m=3.0, amplitude_m=0.5, period_s=period_s, phase_rad=phase)


def converged_from_s(cage: CageMotion, seed: int, noise_m: float, loss: float, tol: float, end_s: float) -> float:
    """Feed an identifier the cage at 8 Hz until ``end_s``; the time from which its period stays within ``tol``."""
    rng = np.random.default_rng(seed)
    ident = CageIdentifier()
    last_bad = 0.0
    for k in range(int(end_s / DT_S) + 1):
        t = k * DT_S
        if rng.random() >= loss:
            ident.add(cage.depth_m(t) + noise_m * rng.standard_normal(), t)
        ident.poll(t)
        if ident.periods_s is None or abs(ident.periods_s[0] - cage.period_s) > tol * cage.period_s:
            last_bad = t + DT_S
    return last_bad


def fly_estimator(est: CageEstimator, depth, end_s: float, delay_s: float = 0.0, loss: float = 0.0,
                  noise_m: float = 0.0, seed: int = 0, start_s: float = 0.0, each=None) -> None:
    """Predict the estimator to each 8 Hz step and give it the reading stamped ``delay_s`` before (lost at ``loss``)."""
    rng = np.random.default_rng(seed)
    for k in range(int(round(start_s / DT_S)), int(round(end_s / DT_S)) + 1):
        t = k * DT_S
        est.predict_to(t)
        stamp = t - delay_s
        if stamp >= 0 and rng.random() >= loss:
            est.update(depth(stamp) + noise_m * rng.standard_normal(), stamp)
        if each is not None:
            each(t, stamp)


# -- exosystem ----------------------------------------------------------------------------------
def test_transition_is_the_exponential_of_the_exosystem():
    """transition(w, tau) equals expm(S tau) for forward and backward tau, and Q reads mean plus the cosines."""
    omegas = [0.3, 0.71, 1.2]
    S, Q = exosystem(omegas)
    assert S.shape == (7, 7) and Q.shape == (1, 7)
    np.testing.assert_array_equal(Q, [[1, 1, 0, 1, 0, 1, 0]])
    for tau in (0.7, -2.3, 13.0):
        np.testing.assert_allclose(transition(omegas, tau), expm(S * tau), atol=1e-12)
    # A state at t = 0 built from amplitudes and phases reads the sum of cosines at t.
    amps, phases = np.array([0.4, 0.2, 0.1]), np.array([0.3, 2.0, -1.0])
    w0 = np.r_[3.0, np.ravel(np.column_stack([amps * np.cos(phases), amps * np.sin(phases)]))]
    t = 4.2
    truth = 3.0 + np.sum(amps * np.cos(np.array(omegas) * t + phases))
    assert (Q @ transition(omegas, t) @ w0).item() == pytest.approx(truth, abs=1e-12)


# -- period identification ----------------------------------------------------------------------
@pytest.mark.parametrize("period_s", PERIODS_S)
def test_period_converges_on_a_clean_sine_within_the_documented_time(period_s):
    """On a clean sine at 8 Hz from a random phase, the identified period is within 1 % from 1.1 T + 6 s on for good."""
    bound = convergence_time_s(period_s)
    settled = converged_from_s(sine_cage(period_s, seed=7), 7, 0.0, 0.0, 0.01, end_s=bound + 2 * period_s + 20)
    assert settled <= bound


@pytest.mark.parametrize("period_s", PERIODS_S)
def test_period_converges_within_2_percent_with_reading_noise_and_loss(period_s):
    """With 0.046 m reading noise and 30 % of readings lost, the period is within 2 % from the same time on."""
    bound = convergence_time_s(period_s)
    settled = converged_from_s(sine_cage(period_s, seed=11), 11, 0.046, 0.3, 0.02, end_s=bound + 2 * period_s + 20)
    assert settled <= bound


@pytest.mark.parametrize("tp_s", [12.0, 20.0])
def test_jonswap_record_top_peak_is_near_tp(tp_s):
    """Over 20 seas of 200 s the top of 3 identified peaks is within 10 % of Tp in at least 70 % of them, the median
    within 7.5 %.

    Not in all: a 200 s record resolves 2 pi / 200 s, 10 % of the peak frequency at Tp 20 s,
    and a finite record's own spectral peak wanders about the spectrum's (measured: 75 % of
    the seas within 10 % at Tp 20 s, 95 % at Tp 12 s).
    """
    t = np.arange(0.0, 200.0, DT_S)
    errors = []
    for seed in range(20):
        sea = JonswapCage(hs_m=0.5, tp_s=tp_s, seed=seed)
        y = np.array([sea.depth_m(x) for x in t])
        est = identify_periods(t, y, n_peaks=3)
        assert est is not None
        errors.append(est.periods_s[0] / tp_s - 1.0)
    errors_arr = np.abs(np.array(errors))
    assert np.mean(errors_arr <= 0.10) >= 0.70
    assert np.median(errors_arr) <= 0.075


def test_identify_periods_finds_three_sinusoids_in_irregular_readings():
    """Three sinusoids of 9, 17 and 41 s, sampled irregularly (random stamps), are identified to 0.5 % with their
    amplitudes."""
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 180.0, 900))
    periods, amps = np.array([17.0, 41.0, 9.0]), np.array([0.5, 0.3, 0.2])
    y = 2.0 + sum(a * np.sin(2 * np.pi * t / p + i) for i, (p, a) in enumerate(zip(periods, amps, strict=True)))
    est = identify_periods(t, y, n_peaks=3)
    assert est is not None
    np.testing.assert_allclose(est.periods_s, periods, rtol=0.005)
    np.testing.assert_allclose(est.amplitudes_m, amps, atol=0.01)
    np.testing.assert_allclose(est.omegas_rad_s, 2 * np.pi / periods, rtol=0.005)
    assert est.fit_ratio < 0.01 and est.mean_m == pytest.approx(2.0, abs=0.01)


def test_identify_periods_refuses_records_too_short_for_the_band():
    """A record shorter than one shortest period, or with too few readings, gives None; one shorter than the longest
    period reports no period beyond its span."""
    t = np.arange(0.0, 7.9, DT_S)
    assert identify_periods(t, np.sin(t)) is None
    assert identify_periods(np.linspace(0, 100, 15), np.sin(np.linspace(0, 100, 15))) is None
    assert identify_periods(np.arange(0.0, 100.0, DT_S), np.full(800, 3.0)) is None  # a still cage
    # 30 s of a 50 s sine: the period cannot be told yet.
    t = np.arange(0.0, 30.0, DT_S)
    est = identify_periods(t, np.sin(2 * np.pi * t / 50.0))
    assert est is None or max(est.periods_s) <= 30.0


def test_identify_periods_refuses_bad_input():
    """NaN, empty, mismatched or duplicate-stamp records and a bad band or peak count are refused (domain errors)."""
    t = np.arange(0.0, 60.0, DT_S)
    y = np.sin(t)
    with pytest.raises(NonFiniteInputError):
        identify_periods(t, np.where(t > 30, np.nan, y))
    with pytest.raises(NonFiniteInputError):
        identify_periods(np.where(t > 30, np.inf, t), y)
    with pytest.raises(OutOfRangeError):
        identify_periods(np.array([]), np.array([]))
    with pytest.raises(OutOfRangeError):
        identify_periods(t, y[:-1])
    with pytest.raises(OutOfRangeError):
        identify_periods(np.r_[t, t[-1]], np.r_[y, 0.0])
    with pytest.raises(OutOfRangeError):
        identify_periods(t, y, min_period_s=30.0, max_period_s=20.0)
    with pytest.raises(OutOfRangeError):
        identify_periods(t, y, n_peaks=0)
    with pytest.raises(NonFiniteInputError):
        identify_periods(t, y, max_period_s=math.nan)


def test_identifier_holds_its_period_through_noise_without_chattering():
    """Ten minutes of a noisy 20 s sine: the period is accepted once or twice, then held (hysteresis), within 0.5 %."""
    cage = sine_cage(20.0, seed=5)
    rng = np.random.default_rng(5)
    ident = CageIdentifier()
    for k in range(int(600 / DT_S)):
        t = k * DT_S
        ident.add(cage.depth_m(t) + 0.046 * rng.standard_normal(), t)
        ident.poll(t)
    assert ident.periods_s is not None and ident.periods_s[0] == pytest.approx(20.0, rel=0.005)
    assert ident.identifications >= 290
    assert ident.acceptances <= 3


def test_identifier_accepts_no_period_from_noise_alone():
    """Readings of a still cage with sensor noise never produce a period (the fit explains nothing)."""
    rng = np.random.default_rng(2)
    ident = CageIdentifier()
    for k in range(int(240 / DT_S)):
        t = k * DT_S
        ident.add(3.0 + 0.046 * rng.standard_normal(), t)
        ident.poll(t)
    assert ident.periods_s is None and ident.omegas_rad_s is None
    assert ident.identifications > 100


def test_identifier_memory_is_bounded_and_spans_the_window_at_any_rate():
    """At 100 Hz for 20 minutes the identifier keeps at most its capacity, spanning the whole window, and still finds
    the period."""
    ident = CageIdentifier(capacity=2048)
    for k in range(100 * 1200):
        t = k / 100.0
        ident.add(3.0 + 0.5 * math.sin(2 * math.pi * t / 25.0), t)
    assert ident.readings <= 2048
    t, _ = ident.window(1200.0)
    assert t[-1] - t[0] >= 0.97 * ident.window_s
    assert ident.identify(1200.0) and ident.periods_s[0] == pytest.approx(25.0, rel=1e-3)
    assert ident.readings_skipped > 0


def test_identifier_follows_a_changed_period():
    """When the cage's period changes from 20 to 30 s, the identifier moves to 30 s (within 1 %) within a window and a
    half."""
    rng = np.random.default_rng(4)
    ident = CageIdentifier()
    phase_at_switch = 2 * math.pi * 300.0 / 20.0
    for k in range(int(600 / DT_S)):
        t = k * DT_S
        y = 0.5 * math.sin(2 * math.pi * t / 20.0) if t < 300 else 0.5 * math.sin(
            phase_at_switch + 2 * math.pi * (t - 300.0) / 30.0)
        ident.add(3.0 + y + 0.046 * rng.standard_normal(), t)
        ident.poll(t)
    assert ident.periods_s is not None and ident.periods_s[0] == pytest.approx(30.0, rel=0.01)


# -- the Kalman filter --------------------------------------------------------------------------
def _model_truth_runs(runs: int, delay_s: float, loss: float, process: bool) -> np.ndarray:
    """Normalised squared errors of depth_at(now) at 25, 30, 35 and 40 s over ``runs`` seeded missions, shape (runs, 4).

    The truth is the filter's own model: a 20 s sinusoid whose mean and components random-walk
    at the filter's intensities (``process``; else a pure sine), read at 8 Hz with 0.05 m noise.
    """
    omegas = [2 * math.pi / 20.0]
    step = transition(omegas, DT_S)
    lag = int(round(delay_s / DT_S))
    out = np.empty((runs, 4))
    for run in range(runs):
        rng = np.random.default_rng(run)
        est = CageEstimator(omegas)
        q = np.array([est.mean_q_m2_s, est.harmonic_q_m2_s, est.harmonic_q_m2_s])
        a = rng.uniform(0.0, 2.0 * math.pi)
        x = np.array([3.0, 0.5 * math.cos(a), 0.5 * math.sin(a)])
        truth = []
        col = 0
        for k in range(int(40.0 / DT_S) + 1):
            t = k * DT_S
            truth.append(x[0] + x[1])
            est.predict_to(t)
            if k >= lag and rng.random() >= loss:
                est.update(truth[k - lag] + 0.05 * rng.standard_normal(), (k - lag) * DT_S)
            if t >= 25.0 and k % 40 == 0:
                out[run, col] = (est.depth_at(t) - truth[k]) ** 2 / est.depth_sd_at(t) ** 2
                col += 1
            if process:
                x = step @ x + np.sqrt(q * DT_S) * rng.standard_normal(3)
            else:
                x = step @ x
    return out


def test_covariance_matches_the_monte_carlo_spread():
    """On 300 seeded missions of the filter's own model (0.7 s delay, 30 % loss), the squared error of the predicted
    depth averages its variance Q P Q^T within 20 %."""
    nees = _model_truth_runs(300, delay_s=0.7, loss=0.3, process=True)
    assert abs(float(np.mean(nees)) - 1.0) <= 0.2
    # Each instant alone too (less averaging: 25 %).
    assert np.all(np.abs(np.mean(nees, axis=0) - 1.0) <= 0.25)


def test_covariance_is_conservative_on_a_pure_sine():
    """On a pure sine (no process noise in truth) the filter never claims less error than it makes: the mean normalised
    error is below 1."""
    nees = _model_truth_runs(100, delay_s=0.7, loss=0.3, process=False)
    assert float(np.mean(nees)) < 1.0


def test_latency_compensation_predicts_the_cage_now_from_readings_0_7_s_old():
    """Readings 0.7 s old with 30 % loss: depth_at(now) is within 1 cm of the true cage, while the newest reading is
    ~0.1 m off."""
    cage = sine_cage(20.0, seed=3)
    est = CageEstimator([cage.omega_rad_s])
    errors, stale = [], []
    newest = {"depth": math.nan}

    def each(t, stamp):
        if stamp >= 0:
            newest["depth"] = cage.depth_m(stamp)
        if t >= 60.0:
            errors.append(abs(est.depth_at(t) - cage.depth_m(t)))
            stale.append(abs(newest["depth"] - cage.depth_m(t)))

    fly_estimator(est, cage.depth_m, 100.0, delay_s=0.7, loss=0.3, seed=3, each=each)
    assert max(errors) < 0.01
    assert max(stale) > 0.09  # 0.7 s at the cage's peak rate 0.157 m/s: 0.11 m
    # The rate too is the cage's.
    assert est.rate_at(100.0) == pytest.approx(cage.rate_m_s(100.0), abs=0.005)


def test_one_garbage_reading_does_not_move_the_estimate():
    """A 100 m reading in a converged track is refused, counted, and moves the predicted depth by less than 1 cm."""
    cage = sine_cage(20.0, seed=1)
    est = CageEstimator([cage.omega_rad_s])
    fly_estimator(est, cage.depth_m, 60.0, noise_m=0.046, seed=1)
    before = est.depth_at(61.0)
    assert est.update(100.0, 60.0) is False
    assert est.readings_refused == 1
    assert abs(est.depth_at(61.0) - before) < 0.01


def test_a_real_mean_step_is_followed_within_1_second():
    """When the ship moves the cage's mean 2 m deeper, the predicted depth is back to its pre-step accuracy 1 s after
    (5 refusals, then the mean re-learnt)."""
    cage = sine_cage(20.0, seed=2)

    def depth(t):
        return cage.depth_m(t) + (2.0 if t >= 60.0 else 0.0)

    est = CageEstimator([cage.omega_rad_s])
    before, after = [], []

    def each(t, stamp):
        err = est.depth_at(t) - depth(t)
        if 30.0 <= t < 60.0:
            before.append(err)
        elif t >= 61.0:
            after.append(err)

    fly_estimator(est, depth, 120.0, noise_m=0.046, seed=2, each=each)
    assert est.reinitialisations == 1 and est.readings_refused == 4
    rms_before, rms_after = np.sqrt(np.mean(np.square(before))), np.sqrt(np.mean(np.square(after)))
    assert rms_after <= 1.5 * rms_before
    assert abs(np.mean(after)) < 0.01  # no offset left from the step


def test_set_omegas_is_bumpless():
    """Switching the model's frequencies keeps the predicted depth and rate at t_s exactly and the next second within 5
    mm; the new model then tracks better.

    (Not closer: a 20 s and a 23 s sinusoid through the same depth and rate part in their
    curvature, ~6 mm after 1 s for this 0.5 m cage.)
    """
    cage = sine_cage(23.0, seed=9)  # the model was designed for 20 s
    est = CageEstimator([2 * math.pi / 20.0])
    fly_estimator(est, cage.depth_m, 60.0, noise_m=0.02, seed=9)
    t0 = est.t_s
    ahead = np.linspace(t0, t0 + 1.0, 9)
    old = [est.depth_at(t) for t in ahead]
    rate = est.rate_at(t0)
    for new in ([cage.omega_rad_s], [cage.omega_rad_s, 2 * cage.omega_rad_s, 0.5 * cage.omega_rad_s]):
        switched = CageEstimator([2 * math.pi / 20.0])
        fly_estimator(switched, cage.depth_m, 60.0, noise_m=0.02, seed=9)
        switched.set_omegas(new)
        assert switched.omegas_rad_s.size == len(new) and switched.state.shape == (1 + 2 * len(new),)
        assert switched.depth_at(t0) == pytest.approx(old[0], abs=1e-9)
        assert switched.rate_at(t0) == pytest.approx(rate, abs=1e-9)
        np.testing.assert_allclose([switched.depth_at(t) for t in ahead], old, atol=0.005)
        cov = switched.covariance
        assert np.allclose(cov, cov.T) and np.min(np.linalg.eigvalsh(cov)) >= -1e-12
    # With the right frequency, the track of the 23 s cage gets better than the 20 s model's.
    wrong = CageEstimator([2 * math.pi / 20.0])
    right = CageEstimator([2 * math.pi / 20.0])
    errs = {"wrong": [], "right": []}
    fly_estimator(wrong, cage.depth_m, 60.0, delay_s=0.7, seed=9)
    fly_estimator(right, cage.depth_m, 60.0, delay_s=0.7, seed=9)
    right.set_omegas([cage.omega_rad_s])
    for name, est_ in (("wrong", wrong), ("right", right)):
        fly_estimator(est_, cage.depth_m, 120.0, delay_s=0.7, seed=9, start_s=60.125,
                      each=lambda t, s, e=est_, n=name: errs[n].append(abs(e.depth_at(t) - cage.depth_m(t))))
    assert max(errs["right"][-160:]) < 0.5 * max(errs["wrong"][-160:])


def test_estimator_refuses_bad_input():
    """NaN readings and stamps, a backward prediction, bad frequencies and non-positive tunables are refused with a
    domain error."""
    est = CageEstimator([0.3])
    with pytest.raises(OutOfRangeError):
        est.depth_at(0.0)  # no reading yet
    est.predict_to(10.0)
    assert est.update(3.0, 9.5)
    with pytest.raises(NonFiniteInputError):
        est.update(math.nan, 9.6)
    with pytest.raises(NonFiniteInputError):
        est.update(3.0, math.inf)
    with pytest.raises(OutOfRangeError, match="forward only"):
        est.predict_to(9.0)
    with pytest.raises(NonFiniteInputError):
        est.predict_to(math.nan)
    for bad in ([], [0.0], [-0.3], [0.3, 0.3], [math.nan]):
        with pytest.raises((OutOfRangeError, NonFiniteInputError)):
            est.set_omegas(bad)
        with pytest.raises((OutOfRangeError, NonFiniteInputError)):
            CageEstimator(bad)
    for kwargs in ({"reading_sd_m": 0.0}, {"mean_q_m2_s": -1.0}, {"harmonic_q_m2_s": math.nan},
                   {"gate_sigma": 0.0}, {"reinit_after": 0}):
        with pytest.raises((OutOfRangeError, NonFiniteInputError)):
            CageEstimator([0.3], **kwargs)
    assert est.t_s == 10.0 and est.initialised and est.readings_used == 1


def test_identifier_refuses_bad_input():
    """A NaN reading or stamp and non-positive or inverted settings are refused with a domain error."""
    ident = CageIdentifier()
    with pytest.raises(NonFiniteInputError):
        ident.add(math.nan, 1.0)
    with pytest.raises(NonFiniteInputError):
        ident.add(3.0, math.nan)
    with pytest.raises(NonFiniteInputError):
        ident.due(math.inf)
    for kwargs in ({"every_s": 0.0}, {"window_s": -1.0}, {"rel_tol": math.nan}, {"n_peaks": 0},
                   {"min_period_s": 60.0, "max_period_s": 8.0}, {"capacity": 4}):
        with pytest.raises((OutOfRangeError, NonFiniteInputError)):
            CageIdentifier(**kwargs)
    assert ident.readings == 0 and not ident.due(100.0) and ident.periods_s is None


def test_identifier_does_not_chatter_on_an_irregular_sea():
    """On five minutes of a JONSWAP sea the fit hysteresis accepts a new period at most every 20 s, under half as
    often as the period tolerance alone."""
    sea = JonswapCage(hs_m=0.5, tp_s=12.0, seed=1)
    rng = np.random.default_rng(0)
    held, jumpy = CageIdentifier(), CageIdentifier(fit_margin=0.0)
    for k in range(int(300 / DT_S)):
        t = k * DT_S
        y = sea.depth_m(t) + 0.046 * rng.standard_normal()
        for ident in (held, jumpy):
            ident.add(y, t)
            ident.poll(t)
    assert held.periods_s is not None and held.acceptances <= 300 / 20
    assert held.acceptances < 0.5 * jumpy.acceptances


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_periodogram_is_scipys_lomb_scargle(seed: int) -> None:
    """The identification's periodogram equals scipy's floating-mean Lomb-Scargle on irregular noisy stamps."""
    from scipy.signal import lombscargle

    from vehicle_agent.estimators.cage import _periodogram

    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 150.0, 300))
    t -= 0.5 * (t[0] + t[-1])
    y = (0.5 * np.sin(2 * math.pi / 17.0 * t + 1.0) + 0.2 * np.cos(2 * math.pi / 9.0 * t)
         + 0.05 * rng.standard_normal(t.size))
    y -= y.mean()
    start, step, n = 0.05, 2 * math.pi / 150.0 / 8, 157  # not a multiple of the block: the last block is cut
    grid = start + step * np.arange(n)
    truth = lombscargle(t, y, grid, floating_mean=True)
    mine = _periodogram(t, y, start, step, n)
    assert mine.shape == (n,)
    np.testing.assert_allclose(mine, truth, rtol=0, atol=1e-12 * truth.max())
    assert int(np.argmax(mine)) == int(np.argmax(truth))


def test_state_at_is_the_transition_of_the_state() -> None:
    """state_at carries the state by the exact transition, at the estimate's time it is the state itself."""
    est = CageEstimator((2 * math.pi / 20.0,))
    with pytest.raises(OutOfRangeError):
        est.state_at(0.0)
    for k in range(40):
        est.predict_to(k * DT_S)
        est.update(3.0 + 0.5 * math.sin(2 * math.pi / 20.0 * k * DT_S), k * DT_S)
    assert est.t_s is not None
    np.testing.assert_array_equal(est.state_at(est.t_s), est.state)
    for tau in (0.7, -1.3):
        at = est.t_s + tau
        np.testing.assert_array_equal(est.state_at(at), transition(est.omegas_rad_s, at - est.t_s) @ est.state)
    with pytest.raises(NonFiniteInputError):
        est.state_at(math.nan)
