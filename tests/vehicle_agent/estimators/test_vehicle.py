"""The vehicle's Kalman filter against the sim bridge's truth plant and sensors (issue 13)."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from scipy import stats

from cagetrack.errors import CagetrackError, NonFiniteInputError, OutOfRangeError
from cagetrack.vehicle import VehicleCoefficients, load_coefficients
from sim_bridge.plant import LinearPlant, bias_step
from sim_bridge.sensors import APPENDIX_A_NOISE, SensorModel
from vehicle_agent.estimators.vehicle import VehicleEstimator, observability_rank

DT = 0.125
ARIES = load_coefficients("aries")
SENSED = {k: APPENDIX_A_NOISE[k] for k in ("depth_m", "pitch_rad", "pitch_rate_rad_s")}
#: The filter's process model, stated here as the truth the Monte Carlo runs are drawn from.
PROCESS = dict(heave_force_sd_N=10.0, pitch_moment_sd_Nm=10.0, heave_force_walk_N_rt_s=0.2,
               pitch_moment_walk_Nm_rt_s=0.2, heave_sd0_m_s=0.1, heave_force_sd0_N=50.0, pitch_moment_sd0_Nm=20.0)
F_TRIAL_N = 24.5  # the sea trial's 0.25 m offset under the thesis controller (docs/at-sea.md)
MB_NM = -8.0


def _planes(t_s: float) -> float:
    """A known excitation within the planes' limit: two sines."""
    return 0.2 * math.sin(2 * math.pi * t_s / 15.0) + 0.1 * math.sin(2 * math.pi * t_s / 6.3)


def _fly(truth: VehicleCoefficients, design: VehicleCoefficients, duration_s: float, *, seed: int = 1,
         heave_force_bias_N: float = 0.0, pitch_moment_bias_Nm: float = 0.0, planes=_planes,
         truth_lag: float | None = None, design_lag: float | None = None):
    """Fly the truth plant with Appendix A sensors and the filter beside it; truth, estimates, biases per step."""
    plant = LinearPlant(truth, DT, depth_m=5.0, heave_force_bias_N=heave_force_bias_N,
                        pitch_moment_bias_Nm=pitch_moment_bias_Nm, planes_lag_tau=truth_lag)
    sensors = SensorModel(SENSED, seed=seed)
    est = VehicleEstimator(design, DT, planes_lag_tau=design_lag)
    r = sensors.read(plant)
    est.reset(r.depth_m, r.pitch_rad, r.pitch_rate_rad_s)
    truth_x, est_x, est_b = [], [], []
    for k in range(round(duration_s / DT)):
        u = planes(k * DT)
        plant.step(u)
        est.predict(u)
        r = sensors.read(plant)
        est.update(r.depth_m, r.pitch_rad, r.pitch_rate_rad_s)
        truth_x.append(plant.x.copy())
        est_x.append(est.x_hat)
        est_b.append(est.bias_hat)
    return np.array(truth_x), np.array(est_x), np.array(est_b), est


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def test_augmented_model_is_observable_from_depth_pitch_and_pitch_rate():
    """Both bias states and the unmeasured heave are observable: python-control's observability matrix has rank 6."""
    assert observability_rank(ARIES) == 6


def test_error_covariance_matches_the_monte_carlo_spread():
    """Over 300 seeded runs drawn from the filter's own model, each state's error variance is its P diagonal."""
    runs, duration_s = 300, 40.0
    rng = np.random.default_rng(13)
    plant = LinearPlant(ARIES, DT)
    Ad, Bd = plant.Ad, plant.Bd.ravel()
    # the truth's own ZOH of a unit heave force and pitch moment (linear in the bias)
    G = np.column_stack([bias_step(ARIES, DT, 1.0, 0.0), bias_step(ARIES, DT, 0.0, 1.0)])
    sd_f = np.array([PROCESS["heave_force_sd_N"], PROCESS["pitch_moment_sd_Nm"]])
    sd_walk = np.array([PROCESS["heave_force_walk_N_rt_s"], PROCESS["pitch_moment_walk_Nm_rt_s"]]) * math.sqrt(DT)
    sd_y = np.array([SENSED["depth_m"], SENSED["pitch_rad"], SENSED["pitch_rate_rad_s"]])
    x = np.zeros((runs, 4))
    x[:, 3] = 5.0
    x[:, 0] = rng.normal(0.0, PROCESS["heave_sd0_m_s"], runs)  # the truth drawn from the filter's prior
    b = rng.normal(0.0, 1.0, (runs, 2)) * [PROCESS["heave_force_sd0_N"], PROCESS["pitch_moment_sd0_Nm"]]
    ests = [VehicleEstimator(ARIES, DT, **PROCESS) for _ in range(runs)]  # type: ignore[arg-type]
    y = x[:, [3, 2, 1]] + rng.normal(0.0, 1.0, (runs, 3)) * sd_y
    for est, yj in zip(ests, y.tolist(), strict=True):
        est.reset(*yj)
    check_steps = {round(t / DT) for t in (30.0, 32.0, 34.0, 36.0, 38.0, 40.0)}
    ratios, nees = [], []
    for k in range(1, round(duration_s / DT) + 1):
        u = _planes((k - 1) * DT)
        x = x @ Ad.T + Bd * u + (b + rng.normal(0.0, 1.0, (runs, 2)) * sd_f) @ G.T
        b = b + rng.normal(0.0, 1.0, (runs, 2)) * sd_walk
        y = x[:, [3, 2, 1]] + rng.normal(0.0, 1.0, (runs, 3)) * sd_y
        for est, yj in zip(ests, y.tolist(), strict=True):
            est.predict(u)
            est.update(*yj)
        if k in check_steps:
            err = np.array([np.concatenate([e.x_hat, e.bias_hat]) for e in ests]) - np.hstack([x, b])
            P = ests[0].covariance  # the same for every run: the model is linear
            ratios.append(np.mean(err**2, axis=0) / np.diag(P))
            nees.append(np.einsum("ri,ij,rj->r", err, np.linalg.inv(P), err))
    ratio = np.mean(ratios, axis=0)
    # Every state (w, q, theta, z, F, Mb): the error's second moment over runs and instants is its P_ii.
    # Sampling spread of one instant is sqrt(2/300) = 8 %; pooling six instants narrows it for the fast states.
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    # The normalised error e' P^-1 e at the last instant: chi-square with 6 x 300 degrees of freedom (99.9 %).
    total = float(np.sum(nees[-1]))
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 6 * runs)
    assert lo < total < hi, (total / runs, lo / runs, hi / runs)


def test_heave_rate_is_estimated_from_depth_and_pitch():
    """Heave velocity is not measured, yet over four seeds its RMS error is under 30 % of the true heave's RMS."""
    def planes(t_s: float) -> float:  # 0.3 rad square wave, 10 s period: heave of 1.7 cm/s RMS
        return 0.3 if math.sin(2 * math.pi * t_s / 10.0) >= 0.0 else -0.3

    settled = slice(round(20.0 / DT), None)
    errors, heaves = [], []
    for seed in range(1, 5):
        truth, est, _, _ = _fly(ARIES, ARIES, 90.0, seed=seed, planes=planes)
        errors.append(est[settled, 0] - truth[settled, 0])
        heaves.append(truth[settled, 0])
    # The error follows the heave-force estimate's (a newton is 1/|Zw| = 1.3 mm/s of steady heave): pooled,
    # not per seed. Differencing the depth sensor instead would be 0.52 m/s of noise (sqrt(2) sd / dt).
    assert _rms(np.concatenate(errors)) < 0.3 * _rms(np.concatenate(heaves))


def test_depth_rate_estimate_follows_the_truth_plants():
    """The estimated depth rate w - U theta is within 1 cm/s RMS of the truth's (10 cm/s RMS) on an excited run."""
    plant = LinearPlant(ARIES, DT, depth_m=5.0)
    sensors = SensorModel(SENSED, seed=3)
    est = VehicleEstimator(ARIES, DT)
    r = sensors.read(plant)
    est.reset(r.depth_m, r.pitch_rad, r.pitch_rate_rad_s)
    errors, rates = [], []
    for k in range(round(90.0 / DT)):
        plant.step(_planes(k * DT))
        est.predict(_planes(k * DT))
        r = sensors.read(plant)
        est.update(r.depth_m, r.pitch_rad, r.pitch_rate_rad_s)
        if k * DT >= 20.0:
            errors.append(est.depth_rate_m_s - plant.depth_rate_m_s)
            rates.append(plant.depth_rate_m_s)
    assert _rms(np.array(errors)) < 0.01  # 7 seeds: 3.2 to 4.3 mm/s
    assert _rms(np.array(rates)) > 0.05  # the run moves the vehicle


def test_estimated_depth_is_well_below_the_sensor_noise():
    """The estimated depth's error RMS is under 40 % of the depth sensor's noise sd."""
    truth, est, _, _ = _fly(ARIES, ARIES, 90.0, heave_force_bias_N=F_TRIAL_N, pitch_moment_bias_Nm=MB_NM)
    settled = slice(round(20.0 / DT), None)
    assert _rms(est[settled, 3] - truth[settled, 3]) < 0.4 * SENSED["depth_m"]


def test_bias_estimate_converges_to_the_truth_plants_bias():
    """The sea trial's 24.5 N heavy bias and a -8 N m moment are within 10 N and 1.5 N m of the truth from 30 s on."""
    _, _, bias, _ = _fly(ARIES, ARIES, 120.0, heave_force_bias_N=F_TRIAL_N, pitch_moment_bias_Nm=MB_NM)
    after = bias[round(30.0 / DT):]
    # Over 20 seeds the worst were 8.0 N and 0.9 N m (the filter's own steady sd: 1.8 N, 0.9 N m) ...
    assert np.max(np.abs(after[:, 0] - F_TRIAL_N)) < 10.0
    assert np.max(np.abs(after[:, 1] - MB_NM)) < 1.5
    # ... and 3.1 N and 0.12 N m in the 30-120 s mean: no steady offset
    assert abs(np.mean(after[:, 0]) - F_TRIAL_N) < 4.0
    assert abs(np.mean(after[:, 1]) - MB_NM) < 0.5


def test_trim_planes_hold_the_truth_plants_depth():
    """With the estimated trim planes the biased truth plant settles at under 10 % of its untrimmed depth rate."""
    _, _, _, est = _fly(ARIES, ARIES, 90.0, heave_force_bias_N=F_TRIAL_N, pitch_moment_bias_Nm=MB_NM)

    def settle(planes_rad: float) -> LinearPlant:
        plant = LinearPlant(ARIES, DT, depth_m=5.0, heave_force_bias_N=F_TRIAL_N, pitch_moment_bias_Nm=MB_NM)
        for _ in range(round(600.0 / DT)):  # the slowest mode is about 50 s
            plant.step(planes_rad)
        return plant

    held, untrimmed = settle(est.trim_planes_rad()), settle(0.0)
    assert abs(untrimmed.depth_rate_m_s) > 0.2  # the bias alone pitches the vehicle into a 0.36 m/s dive or climb
    assert abs(held.depth_rate_m_s) < 0.1 * abs(untrimmed.depth_rate_m_s)  # 20 seeds: at most 4.4 %
    # the truth's own balance (docs/at-sea.md) with its true bias: the estimate's trim is within the bias error's reach
    c = ARIES
    theta, delta = np.linalg.solve([[c.Zw * c.U, c.Zdpl], [c.Mw * c.U + c.Mtheta, c.Mdpl]], [-F_TRIAL_N, -MB_NM])
    assert est.trim_planes_rad() == pytest.approx(delta, abs=2.5e-3)  # 20 seeds: at most 1.3e-3 rad
    assert est.trim_pitch_rad() == pytest.approx(theta, abs=5e-3)  # 20 seeds: at most 2.6e-3 rad


def test_trim_solves_the_documented_balance():
    """trim_planes_rad and trim_pitch_rad solve docs/at-sea.md's heave and pitch balance for the estimated bias."""
    _, _, _, est = _fly(ARIES, ARIES, 30.0, heave_force_bias_N=F_TRIAL_N, pitch_moment_bias_Nm=MB_NM)
    c = ARIES
    F, Mb = est.bias_hat
    # Zw U theta + Zdpl delta + F = 0 ; (Mw U + Mtheta) theta + Mdpl delta + Mb = 0
    theta, delta = np.linalg.solve([[c.Zw * c.U, c.Zdpl], [c.Mw * c.U + c.Mtheta, c.Mdpl]], [-F, -Mb])
    assert est.trim_planes_rad() == pytest.approx(delta, rel=1e-9)
    assert est.trim_pitch_rad() == pytest.approx(theta, rel=1e-9)


@pytest.mark.parametrize(("name", "factor"), [("Mdpl", 1.2), ("Mq", 0.8), ("Zw", 0.8), ("Mtheta", 1.2)])
def test_design_coefficient_20_percent_off_stays_bounded(name: str, factor: float):
    """With one truth coefficient 20 % off the design, the depth estimate stays within 8 cm and 3 cm RMS."""
    truth = ARIES.replace(**{name: getattr(ARIES, name) * factor})
    steady = 0.1  # a steady planes angle: its mismatch is a steady force the bias states must take up
    t, e, bias, _ = _fly(truth, ARIES, 200.0, planes=lambda t_s: steady + _planes(t_s))
    later = slice(round(50.0 / DT), None)
    depth_err = e[later, 3] - t[later, 3]
    assert np.max(np.abs(depth_err)) < 0.08
    assert _rms(depth_err) < 0.03  # 5 seeds: at most 6.9 cm and 2.3 cm (Mq), against 1.1 cm matched
    if name == "Mdpl":  # the planes' missing moment is read as a pitch moment bias
        missing_Nm = (truth.Mdpl - ARIES.Mdpl) * steady
        assert np.mean(bias[later, 1]) == pytest.approx(missing_Nm, abs=1.0)


def test_a_known_planes_lag_is_flown_as_the_truth_flies_it():
    """With the truth's Appendix C lag (tau 0.5) declared, the heave and depth errors are as small as without a lag."""
    settled = slice(round(20.0 / DT), None)
    truth, est, _, _ = _fly(ARIES, ARIES, 90.0, truth_lag=0.5, design_lag=0.5)
    plain_truth, plain_est, _, _ = _fly(ARIES, ARIES, 90.0)
    for state in (0, 3):
        lagged = _rms(est[settled, state] - truth[settled, state])
        assert lagged < 1.2 * _rms(plain_est[settled, state] - plain_truth[settled, state])


def test_steady_covariance_is_the_riccati_solution():
    """Once frozen, the predicted covariance is python-control's steady Kalman filter (dlqe) on the truth's matrices."""
    est = VehicleEstimator(ARIES, DT, **PROCESS)  # type: ignore[arg-type]
    est.reset(5.0, 0.0, 0.0)
    for _ in range(round(900.0 / DT)):
        est.predict(0.0)
        if est.steady:
            break
        est.update(5.0, 0.0, 0.0)
    assert est.steady
    plant = LinearPlant(ARIES, DT)
    G4 = np.column_stack([bias_step(ARIES, DT, 1.0, 0.0), bias_step(ARIES, DT, 0.0, 1.0)])
    A = np.block([[plant.Ad, G4], [np.zeros((2, 4)), np.eye(2)]])
    G = np.block([[G4, np.zeros((4, 2))], [np.zeros((2, 2)), np.eye(2)]])
    Qn = np.diag([PROCESS["heave_force_sd_N"] ** 2, PROCESS["pitch_moment_sd_Nm"] ** 2,
                  PROCESS["heave_force_walk_N_rt_s"] ** 2 * DT, PROCESS["pitch_moment_walk_Nm_rt_s"] ** 2 * DT])
    C = np.zeros((3, 6))
    C[0, 3] = C[1, 2] = C[2, 1] = 1.0
    Rn = np.diag([SENSED["depth_m"] ** 2, SENSED["pitch_rad"] ** 2, SENSED["pitch_rate_rad_s"] ** 2])
    _, P, _ = ct.dlqe(A, G, C, Qn, Rn)
    np.testing.assert_allclose(est.covariance, P, rtol=1e-4, atol=1e-12)


def test_predict_without_update_grows_the_covariance_and_leaves_the_steady_state():
    """Steps without trusted sensors widen the depth variance; updates afterwards bring it back."""
    est = VehicleEstimator(ARIES, DT)
    est.reset(5.0, 0.0, 0.0)
    for _ in range(round(900.0 / DT)):
        est.predict(0.0)
        est.update(5.0, 0.0, 0.0)
        if est.steady:
            break
    assert est.steady
    settled = est.covariance[3, 3]
    for _ in range(40):  # 5 s blind
        est.predict(0.0)
    assert not est.steady
    assert est.covariance[3, 3] > 4 * settled
    for _ in range(400):
        est.predict(0.0)
        est.update(5.0, 0.0, 0.0)
    assert est.covariance[3, 3] == pytest.approx(settled, rel=1e-3)


def test_reset_can_keep_the_bias_estimate():
    """A reset keeps the learnt bias when asked, and otherwise starts it from zero."""
    _, _, _, est = _fly(ARIES, ARIES, 40.0, heave_force_bias_N=F_TRIAL_N)
    learnt = est.bias_hat
    est.reset(5.0, 0.0, 0.0, keep_bias=True)
    np.testing.assert_array_equal(est.bias_hat, learnt)
    np.testing.assert_array_equal(est.x_hat, [0.0, 0.0, 0.0, 5.0])
    est.reset(5.0, 0.0, 0.0)
    np.testing.assert_array_equal(est.bias_hat, [0.0, 0.0])


def test_without_bias_states_the_filter_has_four_and_no_trim():
    """bias=False: a 4-state filter, zero bias estimate and zero trim."""
    est = VehicleEstimator(ARIES, DT, bias=False)
    est.reset(5.0, 0.0, 0.0)
    est.predict(0.1)
    est.update(5.0, 0.0, 0.0)
    assert est.covariance.shape == (4, 4)
    np.testing.assert_array_equal(est.bias_hat, [0.0, 0.0])
    assert est.trim_planes_rad() == 0.0 and est.trim_pitch_rad() == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_input_is_refused(bad: float):
    """NaN or inf in reset, predict or update is refused and changes nothing."""
    est = VehicleEstimator(ARIES, DT)
    with pytest.raises(NonFiniteInputError):
        est.reset(bad, 0.0, 0.0)
    assert not est.initialised
    est.reset(5.0, 0.0, 0.0)
    before = est.x_hat
    with pytest.raises(NonFiniteInputError):
        est.predict(bad)
    with pytest.raises(NonFiniteInputError):
        est.update(5.0, bad, 0.0)
    np.testing.assert_array_equal(est.x_hat, before)


@pytest.mark.parametrize("dt_s", [0.0, -0.125, math.nan])
def test_bad_step_is_refused(dt_s: float):
    """A zero, negative or non-finite step length is refused."""
    with pytest.raises(CagetrackError):
        VehicleEstimator(ARIES, dt_s)


@pytest.mark.parametrize("kwargs", [{"planes_lag_tau": 0.0}, {"planes_lag_tau": 1.5}, {"depth_sd_m": -0.01},
                                    {"depth_sd_m": 0.0}, {"pitch_rate_sd_rad_s": -1.0},
                                    {"heave_force_sd_N": -1.0}, {"pitch_moment_walk_Nm_rt_s": -0.1},
                                    {"heave_force_sd0_N": 0.0}])
def test_bad_noise_size_is_refused(kwargs: dict[str, float]):
    """A negative noise sd (or a zero one where a variance must be positive) or a lag outside (0, 1] is refused."""
    with pytest.raises(OutOfRangeError):
        VehicleEstimator(ARIES, DT, **kwargs)  # type: ignore[arg-type]


def test_steps_before_a_first_sample_are_refused():
    """predict and update need reset first."""
    est = VehicleEstimator(ARIES, DT)
    with pytest.raises(CagetrackError, match="reset"):
        est.predict(0.0)
    with pytest.raises(CagetrackError, match="reset"):
        est.update(5.0, 0.0, 0.0)
