"""The failsafe rules (vehicle_agent.failsafe), fed times and samples, and the step taking their actions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cagetrack.errors import NonFiniteInputError
from cagetrack.modes import Mode
from cagetrack.vehicle import full_model, load_coefficients
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import SensorSample
from vehicle_agent.core import VehicleCore
from vehicle_agent.failsafe import (
    DepthLimitRule,
    GroundLinkRule,
    SensorLinkRule,
    SensorMonitor,
    SetpointLossRule,
    plan_blind_ascent,
)
from vehicle_agent.params import default_params
from vehicle_agent.step import StepRunner

DT = 0.125
P = default_params()
ARIES = load_coefficients("aries")


def _fired(rule_tick, times):
    """The times at which a tick-driven rule returned an action."""
    return [(t, a) for t in times if (a := rule_tick(t)) is not None]


def test_failsafe_params_refuse_nan_and_out_of_range():
    """Every FS_* parameter refuses NaN, and a timeout of 0 s or a never-heard time below 0 is refused."""
    for name in [n for n in P if n.startswith("FS_")]:
        with pytest.raises(NonFiniteInputError):
            default_params(**{name: math.nan})
    with pytest.raises(ValueError):
        default_params(FS_GCS_TIMEOUT=0.0)
    with pytest.raises(ValueError):
        default_params(FS_GCS_NEVER_S=-1.0)
    with pytest.raises(ValueError):
        default_params(FS_GCS_ENABLE=3)


def test_ground_rule_fires_once_after_the_timeout_and_clears_on_a_heartbeat():
    """Heartbeats stop at 10 s: the action fires once, just after 15 s, and the next heartbeat clears it."""
    rule = GroundLinkRule()
    rule.sample(0.0)
    rule.heartbeat(10.0)
    fired = _fired(lambda t: rule.tick(t, P), np.arange(10.0, 30.0, 0.05))
    assert len(fired) == 1
    t, a = fired[0]
    assert 15.0 < t <= 15.05 + 1e-9
    assert a.mode is Mode.SURFACE and a.severity == "critical"
    cleared = rule.heartbeat(31.0)
    assert cleared is not None and cleared.mode is None and "mode unchanged" in cleared.text
    assert rule.tick(35.9, P) is None and rule.tick(36.1, P) is not None  # armed again


@pytest.mark.parametrize(("choice", "mode"), [(0, None), (1, Mode.DEPTH_HOLD), (2, Mode.SURFACE)])
def test_ground_rule_action_is_the_declared_choice(choice, mode):
    """FS_GCS_ENABLE continue / depth_hold / surface gives a warning, DEPTH_HOLD or SURFACE."""
    p = default_params(FS_GCS_ENABLE=choice)
    rule = GroundLinkRule()
    rule.heartbeat(0.0)
    a = rule.tick(5.1, p)
    assert a is not None and a.mode is mode
    assert a.severity == ("warning" if mode is None else "critical")


def test_never_heard_ground_warns_and_acts_only_when_asked():
    """No heartbeat ever: a warning FS_GCS_TIMEOUT after the first sample; with FS_GCS_NEVER_S = 0 nothing more."""
    rule = GroundLinkRule()
    rule.sample(100.0)
    fired = _fired(lambda t: rule.tick(t, P), np.arange(100.0, 1000.0, 0.5))
    assert [(t, a.mode, a.severity) for t, a in fired] == [(105.5, None, "warning")]
    p = default_params(FS_GCS_NEVER_S=30.0)
    rule = GroundLinkRule()
    assert rule.tick(1000.0, p) is None  # no sensor step yet: not armed
    rule.sample(0.0)
    fired = _fired(lambda t: rule.tick(t, p), np.arange(0.0, 100.0, 0.5))
    assert [(t, a.mode) for t, a in fired] == [(5.5, None), (30.5, Mode.SURFACE)]


def test_sensor_link_rule_fires_once_and_clears_on_the_next_step():
    """No sensor step after 3 s: SURFACE just after 5 s (FS_SENS_TIMEOUT 2 s), once; the next step clears it."""
    rule = SensorLinkRule()
    assert rule.tick(100.0, P) is None  # not armed before the first step
    rule.sample(3.0)
    fired = _fired(lambda t: rule.tick(t, P), np.arange(3.0, 10.0, 0.05))
    assert len(fired) == 1 and 5.0 < fired[0][0] <= 5.05 + 1e-9 and fired[0][1].mode is Mode.SURFACE
    cleared = rule.sample(10.0)
    assert cleared is not None and cleared.mode is None


def _s(t, depth, rate=0.0, pitch=0.0, q=0.0):
    return SensorSample(t, depth, pitch, q, rate)


def test_monitor_refuses_nan_range_and_jumps_and_trusts_again_after_good_steps():
    """NaN, out-of-range and a 1 m jump in one step are each untrusted; FS_GOOD_N good steps trust it again."""
    m = SensorMonitor(ARIES)
    t = 0.0
    for bad in (math.nan, -500.0, 4.0):  # 4.0: 1 m from 3 m in one step, faster than 3 m/s
        for _ in range(3):
            assert m.check(_s(t, 3.0), 0.0, P) == (True, None)
            t += DT
        class R:
            t_s, depth_m, pitch_rad, pitch_rate_rad_s, depth_rate_m_s = t, bad, 0.0, 0.0, 0.0
        assert m.check(R(), 0.0, P) == (False, "lost")
        t += DT
        changes = []
        for _ in range(int(P["FS_GOOD_N"])):
            changes.append(m.check(_s(t, 3.0), 0.0, P))
            t += DT
        assert changes[:-1] == [(False, None)] * (int(P["FS_GOOD_N"]) - 1) and changes[-1] == (True, "back")


def test_monitor_catches_a_frozen_depth_on_the_measured_rate_within_fs_frozen_s():
    """Depth stuck while the depth rate reads 0.2 m/s: caught FS_FROZEN_S (2 s) after it froze, not before."""
    m = SensorMonitor(ARIES)
    verdicts = [m.check(_s(k * DT, 3.0 if k >= 8 else 2.0 + 0.125 * k, rate=0.2), 0.0, P) for k in range(80)]
    lost = [k for k, v in enumerate(verdicts) if v[1] == "lost"]
    assert lost == [8 + 16]  # froze at step 8; 2 s = 16 steps later


def test_monitor_does_not_flag_a_vehicle_at_rest_in_a_noise_free_sim():
    """Bit-identical depth at rest (zero rate, planes unchanged, even at a trim) for minutes is no fault."""
    m = SensorMonitor(ARIES)
    assert all(m.check(_s(k * DT, 3.0), 0.05, P)[0] for k in range(2000))


def test_monitor_catches_a_frozen_depth_when_the_planes_move_the_model():
    """Depth and its rate frozen at rest while the planes go to 0.2 rad: the design model says it moves: caught."""
    m = SensorMonitor(ARIES)
    verdicts = [m.check(_s(k * DT, 3.0), 0.0 if k < 10 else 0.2, P) for k in range(200)]
    lost = [k for k, v in enumerate(verdicts) if v[1] == "lost"]
    assert len(lost) == 1 and lost[0] * DT < 10 * DT + 10.0


def test_depth_limit_fires_beyond_the_margin_once_and_rearms_within_the_limit():
    """DEPTH_MAX_M 20 + 2 m margin: 21.9 m nothing, 22.1 m SURFACE once, 20 m clears."""
    r = DepthLimitRule()
    assert r.check(21.9, P) is None
    a = r.check(22.1, P)
    assert a is not None and a.mode is Mode.SURFACE and a.severity == "critical"
    assert r.check(25.0, P) is None
    c = r.check(20.0, P)
    assert c is not None and c.mode is None


def test_setpoint_loss_predicts_then_holds_the_mean_then_surfaces_and_clears_without_mode_change():
    """Tracking, setpoints stop: DEPTH_HOLD at the mean after FS_SP_PREDICT_S, SURFACE FS_SP_HOLD_S later."""
    r = SetpointLossRule()
    acts = []
    for k in range(int(100 / DT)):
        age = k * DT
        mode = Mode.CAGE_TRACKING if not acts else acts[-1][1].mode
        if (a := r.check(mode is Mode.CAGE_TRACKING, mode, age, lambda: 3.1, 1.0, P)) is not None:
            acts.append((age, a))
    assert [(round(t, 3), a.mode, a.hold_depth_m) for t, a in acts] == [
        (20.125, Mode.DEPTH_HOLD, 3.1), (80.125, Mode.SURFACE, None)]
    c = r.check(False, Mode.SURFACE, 0.5, lambda: 3.1, 1.0, P)
    assert c is not None and c.mode is None and "unchanged" in c.text
    assert r.check(False, Mode.DEPTH_HOLD, 30.0, lambda: 3.1, 1.0, P) is None  # not tracking: nothing to lose


def _climb(start_depth_m: float, plan, truth=ARIES, seconds=200.0):
    """Fly the blind ascent on the full (heave) plant: depths every step."""
    Ad, Bd = full_model(truth).discretize(DT)
    x = np.array([0.0, 0.0, 0.0, start_depth_m])
    zs = []
    for k in range(int(seconds / DT)):
        x = Ad @ x + Bd.ravel() * plan.planes_at(k * DT)
        zs.append(x[3])
    return np.array(zs)


@pytest.mark.parametrize("depth_m", [3.0, 10.0, 20.0])
def test_blind_ascent_rises_and_ends_near_the_surface_on_the_truth_plant(depth_m):
    """Planes up (negative: positive planes dive ARIES) for a finite time, then neutral; the heave plant rises
    and comes to rest within 15 % of the start depth of the surface, never 'flying' far above it."""
    plan = plan_blind_ascent(ARIES, 0.0, depth_m, 0.0, 0.0, 0.1, 0.4, 120.0)
    assert plan.planes_rad == -0.1 and 0 < plan.up_s < 120.0
    zs = _climb(depth_m, plan)
    assert zs[int(plan.up_s / DT)] < depth_m  # rising while the planes are up
    assert abs(zs[-1]) < 0.15 * depth_m
    assert zs.min() > -0.15 * depth_m


def test_blind_ascent_at_the_surface_keeps_the_planes_neutral():
    """From 0 m there is nothing to climb: the planes stay neutral."""
    plan = plan_blind_ascent(ARIES, 5.0, 0.0, 0.0, 0.0, 0.1, 0.4, 120.0)
    assert plan.up_s == 0.0 and plan.planes_at(5.0) == 0.0


def test_runner_answers_a_nan_step_with_blind_planes_and_surface():
    """In the step: NaN depth while holding 3 m -> SURFACE, planes up (negative), a critical failsafe event."""
    core = VehicleCore()
    runner = StepRunner(core, start_mode=Mode.DEPTH_HOLD)
    for k in range(8):
        runner.step(_s(k * DT, 3.0))
    class R:
        t_s, depth_m, pitch_rad, pitch_rate_rad_s, depth_rate_m_s = 8 * DT, math.nan, 0.0, 0.0, 0.0
    st = runner.step(R())
    assert core.mode is Mode.SURFACE and st.planes_rad < 0
    assert any(e.kind == "failsafe" and e.severity == "critical" for e in st.result.events)
    with pytest.raises(ValueError):
        core.set_mode(Mode.DEPTH_HOLD, "operator")  # no trusted depth: refused


def test_runner_setpoint_loss_holds_the_fitted_mean_in_process():
    """Tracking a 3 m +- 0.5 m cage, setpoints stop: DEPTH_HOLD at the fitted mean (3 m) 20 s later."""
    core = VehicleCore()
    runner = StepRunner(core, start_mode=Mode.CAGE_TRACKING)
    t_stop = 30.0
    for k in range(int(60 / DT)):
        t = k * DT
        sp = CageSetpoint(3.0 + 0.5 * math.sin(2 * math.pi * t / 20.0), 0.0, t) if t < t_stop else None
        runner.step(_s(t, 3.0 + 0.5 * math.sin(2 * math.pi * t / 20.0)), sp)
        if core.mode is Mode.DEPTH_HOLD:
            break
    assert core.mode is Mode.DEPTH_HOLD
    assert t - (t_stop - DT) == pytest.approx(20.0 + DT, abs=1e-6)
    assert core.ctx.hold_depth_m == pytest.approx(3.0, abs=0.02)
