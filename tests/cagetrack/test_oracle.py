"""The oracle (cagetrack.oracle): the clipped preview LQ with perfect knowledge, judged on sim_bridge's plant."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from cagetrack.app.envelope import authority_bound_m
from cagetrack.cage import CageMotion, JonswapCage
from cagetrack.errors import NonFiniteInputError, OutOfRangeError
from cagetrack.oracle import MAX_PREVIEW_S, OracleRun, fly_constrained, fly_oracle, preview_lq_gains, truth_model
from cagetrack.scenario import Scenario
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant

ARIES = load_coefficients("aries")
DT = 0.125


def sine_mission(amplitude_m: float = 0.5, period_s: float = 20.0, duration_s: float = 150.0,
                 initial_depth_m: float = 3.0, **vehicle: float) -> Scenario:
    """ARIES tracking a sine cage about 3 m."""
    return Scenario(name="oracle-test", path=None, duration_s=duration_s, initial_depth_m=initial_depth_m,
                    cage=CageMotion(3.0, amplitude_m, period_s), **vehicle)  # type: ignore[arg-type]


def replayed_rms_m(sc: Scenario, run: OracleRun, window_s: float = 60.0) -> float:
    """RMS of (truth depth - cage) over the last ``window_s`` when the oracle's planes fly sim_bridge's plant."""
    plant = LinearPlant(load_coefficients(sc.truth), sc.dt_s, sc.initial_depth_m, sc.planes_lag_tau,
                        sc.heave_force_bias_N, sc.pitch_moment_bias_Nm)
    err = np.empty(sc.steps)
    for k in range(sc.steps):
        err[k] = plant.depth_m - sc.cage.depth_m(k * sc.dt_s)
        plant.step(float(run.planes_rad[k]))
    last = np.arange(sc.steps) * sc.dt_s >= (sc.steps - 1) * sc.dt_s - window_s + 1e-9
    return float(np.sqrt(np.mean(err[last] ** 2)))


@pytest.mark.parametrize("tau", [None, 0.5])
@pytest.mark.parametrize(("force_N", "moment_Nm"), [(0.0, 0.0), (30.0, -4.0)])
def test_oracle_plant_step_equals_the_sim_bridge_plant(tau: float | None, force_N: float, moment_Nm: float) -> None:
    """The oracle's own discretisation steps exactly as LinearPlant (off-design truth, lag, biases) to 1e-12."""
    truth = ARIES.replace(Zw=ARIES.Zw * 1.2, Mdpl=ARIES.Mdpl * 0.85, Mq=ARIES.Mq * 1.1)
    model = truth_model(truth, DT, tau)
    plant = LinearPlant(truth, DT, 2.5, tau, force_N, moment_Nm)
    bias = model.bias_step(force_N, moment_Nm)
    x = model.initial_state(2.5)
    rng = np.random.default_rng(3)
    for u in rng.uniform(-0.4, 0.4, 400):
        x = model.step(x, float(u), bias)
        plant.step(float(u))
        assert np.max(np.abs(x[:4] - plant.x)) < 1e-12
        if tau is not None:
            assert abs(x[4] - plant.applied_planes_rad) < 1e-12
    assert plant.steps == 400 and abs(plant.depth_m - 2.5) > 0.01  # it did move


@pytest.mark.parametrize(("force_N", "tau"), [(0.0, None), (30.0, None), (30.0, 0.5)])
def test_perfect_knowledge_tracks_a_sine_within_authority(force_N: float, tau: float | None) -> None:
    """A 0.5 m, 20 s sine (within authority), 3 s preview: below 1 mm RMS over the last 60 s, bias or not."""
    sc = sine_mission(heave_force_bias_N=force_N, planes_lag_tau=tau)  # type: ignore[arg-type]
    run = fly_oracle(sc, 3.0)
    assert 0.5 < authority_bound_m(20.0, planes_limit_rad=sc.planes_limit_rad)
    assert replayed_rms_m(sc, run) < 1e-3
    assert run.preview_s == pytest.approx(3.0) and run.t_s.shape == run.error_m.shape == (sc.steps,)


def test_a_known_bias_leaves_no_offset() -> None:
    """Against a 30 N heave bias the oracle holds a still cage's depth with no offset and planes at the trim angle."""
    sc = Scenario(name="oracle-bias", path=None, duration_s=120.0, initial_depth_m=3.0,
                  cage=CageMotion(3.0, 0.0, 20.0), heave_force_bias_N=30.0)
    run = fly_oracle(sc, 0.0, r_planes=1e-2)
    assert replayed_rms_m(sc, run, 40.0) < 1e-6
    # the trim: in steady state Zw w + Zdpl u + F = 0 and Mw w + Mtheta theta + Mdpl u = 0, w = U theta
    c = ARIES
    theta, u = np.linalg.solve([[c.Zw * c.U, c.Zdpl], [c.Mw * c.U + c.Mtheta, c.Mdpl]], [-30.0, 0.0])
    assert run.planes_rad[-1] == pytest.approx(u, abs=1e-6)


def test_the_oracle_reaches_a_cage_far_below_its_start() -> None:
    """From the surface, 3 m above the cage, the oracle arrives and then tracks a 0.5 m, 20 s sine to 1 mm."""
    sc = sine_mission(initial_depth_m=0.0, duration_s=180.0)
    run = fly_oracle(sc, 3.0)
    assert replayed_rms_m(sc, run) < 1e-3
    assert run.saturated[:40].any()  # the 3 m approach did saturate


@pytest.mark.parametrize("tau", [None, 0.5])
def test_preview_gains_decay_and_the_closed_loop_is_stable(tau: float | None) -> None:
    """The preview gains fade with the step ahead (as the closed-loop poles), A - BK is stable, one DARE agrees."""
    g = preview_lq_gains(ARIES, DT, 80, 1.0, 1e-3, tau)
    assert np.all(np.abs(g.closed_loop_eigenvalues()) < 1.0)
    per_second = np.abs(g.increment_gain).reshape(10, 8).max(axis=1)
    assert np.all(np.diff(per_second) < 0)  # each second ahead matters less than the one before
    assert per_second[5:].max() < 0.01 * per_second[0]
    # bounded by the slowest closed-loop pole of the plant's own LQ
    rho = float(np.max(np.abs(np.linalg.eigvals(g.model.A - np.outer(g.model.B, g.state_gain)))))
    j = np.arange(80)
    assert np.all(np.abs(g.increment_gain) <= 50.0 * abs(g.increment_gain[0]) * rho**j)
    # the closed-form preview gains are the augmented DARE's
    Q = np.zeros_like(g.A_aug)
    Q[3, 3] = 1.0
    K, _, _ = ct.dlqr(g.A_aug, g.B_aug.reshape(-1, 1), Q, np.array([[1e-3]]))
    assert np.max(np.abs(np.asarray(K).ravel() - g.K)) < 1e-8 * np.max(np.abs(g.K))
    # a still cage is tracked exactly: the reference gains pay back the depth gain
    assert g.ref_gain.sum() == pytest.approx(g.state_gain[3], rel=1e-12)


def test_gains_are_cached() -> None:
    """The same design inputs return the same (read-only) gains object."""
    a = preview_lq_gains(ARIES, DT, 24, 1.0, 1e-3)
    assert preview_lq_gains(ARIES, DT, 24, 1.0, 1e-3) is a
    with pytest.raises(ValueError):
        a.ref_gain[0] = 1.0


def test_preview_helps_on_an_irregular_cage() -> None:
    """On a JONSWAP cage (Tp 15 s, Hs 0.5 m, seed 1) 3 s of preview tracks better than none."""
    sc = Scenario(name="oracle-jonswap", path=None, duration_s=180.0, initial_depth_m=3.0,
                  cage=JonswapCage(3.0, 0.5, 15.0, seed=1))
    with_preview = replayed_rms_m(sc, fly_oracle(sc, 3.0))
    without = replayed_rms_m(sc, fly_oracle(sc, 0.0))
    assert with_preview < 0.5 * without


def test_beyond_the_planes_authority_the_oracle_cannot_track() -> None:
    """A 12 s sine twice the authority bound saturates: no bounded planes can give more than 4/pi of the bound."""
    period = 12.0
    bound = authority_bound_m(period, planes_limit_rad=0.4)
    amplitude = 2.0 * bound
    sc = sine_mission(amplitude_m=amplitude, period_s=period, duration_s=180.0)
    run = fly_oracle(sc, 3.0)
    # the depth's fundamental is G(jw) times the planes' fundamental, at most 4/pi * limit
    floor = (amplitude - 4.0 / math.pi * bound) / math.sqrt(2.0)
    assert replayed_rms_m(sc, run) > 0.95 * floor
    assert run.saturated[-480:].mean() > 0.25  # the planes bang against their limit


@pytest.mark.parametrize(("kwargs", "exc"), [
    ({"q_depth": math.nan}, NonFiniteInputError),
    ({"r_planes": math.inf}, NonFiniteInputError),
    ({"r_planes": -1e-3}, OutOfRangeError),
    ({"q_depth": 0.0}, OutOfRangeError),
    ({"preview_steps": -1}, OutOfRangeError),
    ({"preview_steps": 2.5}, OutOfRangeError),
    ({"preview_steps": int(MAX_PREVIEW_S / DT) + 1}, OutOfRangeError),
    ({"dt_s": 0.0}, OutOfRangeError),
    ({"dt_s": math.nan}, NonFiniteInputError),
    ({"planes_lag_tau": 1.5}, OutOfRangeError),
])
def test_gains_refuse_bad_inputs(kwargs: dict[str, float], exc: type[Exception]) -> None:
    """Non-finite or out-of-range design inputs are refused with a domain error."""
    args = {"dt_s": DT, "preview_steps": 24, "q_depth": 1.0, "r_planes": 1e-3, "planes_lag_tau": None, **kwargs}
    with pytest.raises(exc):
        preview_lq_gains(ARIES, **args)  # type: ignore[arg-type]


@pytest.mark.parametrize(("kwargs", "exc"), [
    ({"preview_s": -1.0}, OutOfRangeError),
    ({"preview_s": math.nan}, NonFiniteInputError),
    ({"preview_s": MAX_PREVIEW_S + 1.0}, OutOfRangeError),
    ({"r_planes": math.nan}, NonFiniteInputError),
    ({"q_depth": -1.0}, OutOfRangeError),
    ({"window_s": 0.0}, OutOfRangeError),
])
def test_fly_oracle_refuses_bad_inputs(kwargs: dict[str, float], exc: type[Exception]) -> None:
    """A negative or non-finite preview, weight or window is refused before flying."""
    with pytest.raises(exc):
        fly_oracle(sine_mission(duration_s=10.0), **kwargs)


def test_the_constrained_check_equals_the_preview_lq_where_nothing_saturates() -> None:
    """Unsaturated, the box-constrained QP (horizon >= preview, terminal P) gives the preview LQ's planes."""
    sc = sine_mission(amplitude_m=0.1, duration_s=30.0)
    lq = fly_oracle(sc, 3.0, r_planes=1e-2)
    qp = fly_constrained(sc, 3.0, horizon_s=4.0, r_planes=1e-2)
    assert not lq.saturated.any()
    assert np.max(np.abs(qp.planes_rad - lq.planes_rad)) < 1e-8
    assert replayed_rms_m(sc, qp, 10.0) < 5e-3  # 5 % of the amplitude, 30 s from rest


def test_the_constrained_check_keeps_the_planes_within_their_limit() -> None:
    """Beyond the authority the QP's planes stay within the limit and it cannot track either."""
    bound = authority_bound_m(12.0, planes_limit_rad=0.4)
    sc = sine_mission(amplitude_m=2.0 * bound, period_s=12.0, duration_s=60.0)
    qp = fly_constrained(sc, 3.0, horizon_s=4.0, r_planes=1e-2)
    assert np.max(np.abs(qp.planes_rad)) <= 0.4 + 1e-12
    assert replayed_rms_m(sc, qp, 24.0) > 0.95 * (2.0 - 4.0 / math.pi) * bound / math.sqrt(2.0)


def test_the_oracle_trace_is_what_sim_bridges_plant_flies() -> None:
    """The oracle's depth and error are the sim bridge's plant flown with its planes (lag, biases, JONSWAP)."""
    sc = Scenario(name="oracle-replay", path=None, duration_s=60.0, initial_depth_m=1.0,
                  cage=JonswapCage(3.0, 0.5, 15.0, seed=2), planes_lag_tau=0.5, heave_force_bias_N=-20.0,
                  pitch_moment_bias_Nm=3.0)
    run = fly_oracle(sc, 2.0)
    plant = LinearPlant(ARIES, sc.dt_s, sc.initial_depth_m, sc.planes_lag_tau, sc.heave_force_bias_N,
                        sc.pitch_moment_bias_Nm)
    for k in range(sc.steps):
        assert abs(run.depth_m[k] - plant.depth_m) < 1e-9
        assert abs(run.error_m[k] - (plant.depth_m - sc.cage.depth_m(k * sc.dt_s))) < 1e-9
        plant.step(float(run.planes_rad[k]))
    assert np.max(np.abs(run.planes_rad)) <= sc.planes_limit_rad
