"""What each mode reports: its telemetry fields, its events and its refusal reasons, checked against
Appendix E (the compensator's first step), eq 18 (the sliding surface) and the operator-facing contract
(event kinds and texts the ground station reads, refusal reasons it prints)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cagetrack.errors import ModeChangeRefused
from cagetrack.mission import MissionItem
from cagetrack.modes import Mode
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import SensorSample, VehicleContext
from vehicle_agent.core import VehicleCore
from vehicle_agent.modes.surface import SurfaceMode
from vehicle_agent.params import AT_SEA_SWITCHES
from vehicle_agent.params import default_params as _default_params

DT = 0.125
#: These tests read the thesis's laws (Appendix E, eq 18): the at-sea capabilities off, the product's options on.
AT_SEA_OFF = {name: 0 for name in AT_SEA_SWITCHES}


def default_params(**overrides: float):  # type: ignore[no-untyped-def]
    return _default_params(**{**AT_SEA_OFF, **overrides})


def sample(t: float, depth: float = 3.0, pitch: float = 0.0, rate: float = 0.0) -> SensorSample:
    return SensorSample(t_s=t, depth_m=depth, pitch_rad=pitch, pitch_rate_rad_s=rate)


def flag(value: object) -> bool:
    """A telemetry flag as a Python bool; None (a flag not filled in) fails."""
    assert isinstance(value, bool | np.bool_), value
    return bool(value)


# --- cage tracking ------------------------------------------------------------------------------

def test_cage_tracking_telemetry_is_appendix_e_first_step():
    """From a cold start the first step's fields are Appendix E's: command = cage depth, e = depth - command,
    ucomp = 0, ufb = -3.8847 q + 1.7725 theta - 0.5133 e = planes, xcom = (-0.0026 e, 0.0045 e) after it."""
    core = VehicleCore(params=default_params())
    q, th, depth, cage = 0.01, -0.02, 3.3, 3.0
    core.push_setpoint(CageSetpoint(cage, 0.0, 0.0))
    core.sense(sample(0.0, depth, th, q))
    core.set_mode(Mode.CAGE_TRACKING, "test")
    out = core.control().output
    e = depth - cage
    assert out.command_m == cage
    assert out.error_m == pytest.approx(e, abs=1e-12)
    assert out.ucomp_rad == 0.0
    assert out.ufb_rad == pytest.approx(-3.8847 * q + 1.7725 * th - 0.5133 * e, abs=1e-4)
    assert out.planes_rad == pytest.approx(out.ufb_rad, abs=1e-15)
    assert out.xcom1 == pytest.approx(-0.0026 * e, abs=5e-5 * e)
    assert out.xcom2 == pytest.approx(0.0045 * e, abs=5e-5 * e)
    assert flag(out.saturated) is False and out.gate_open is True
    assert out.sigma is None  # the sliding surface belongs to depth hold


def test_cage_tracking_reports_saturation_when_the_planes_hit_the_limit():
    """0.9 m below the cage (inside the 1 m gate) ufb = -0.5133 x 0.9 = -0.46 rad exceeds the 0.4 rad limit:
    planes = -0.4 and saturated is reported."""
    core = VehicleCore(params=default_params())
    core.push_setpoint(CageSetpoint(3.0, 0.0, 0.0))
    core.sense(sample(0.0, 3.9))
    core.set_mode(Mode.CAGE_TRACKING, "test")
    out = core.control().output
    assert out.planes_rad == pytest.approx(-0.4) and flag(out.saturated) is True and out.gate_open is True


def test_gate_events_say_open_or_closed_with_the_error_and_their_severity():
    """The gate closing (|e| > 1 m, section V.A) is a notice 'compensator gate closed (|e| = 1.50 m)'; opening
    again is info 'compensator gate open (|e| = 0.20 m)'."""
    core = VehicleCore(params=default_params())
    core.push_setpoint(CageSetpoint(3.0, 0.0, 0.0))
    core.sense(sample(0.0, 3.2))
    core.set_mode(Mode.CAGE_TRACKING, "test")
    first = [e for e in core.control().events if e.kind == "gate"]
    assert [(e.text, e.severity) for e in first] == [("compensator gate open (|e| = 0.20 m)", "info")]
    core.push_setpoint(CageSetpoint(3.0, 0.0, DT))
    core.sense(sample(DT, 4.5))
    closed = [e for e in core.control().events if e.kind == "gate"]
    assert [(e.text, e.severity) for e in closed] == [("compensator gate closed (|e| = 1.50 m)", "notice")]
    core.push_setpoint(CageSetpoint(3.0, 0.0, 2 * DT))
    core.sense(sample(2 * DT, 1.5))  # still closed on the other side: no event
    assert [e for e in core.control().events if e.kind == "gate"] == []


def test_bumpless_start_applies_at_exactly_the_gate_width():
    """|e| = 1 m exactly is inside the gate (|e| <= 1 m opens it), so a handover there is bumpless: the first
    tracking command equals the last applied planes."""
    core = VehicleCore(params=default_params())  # ES_BUMPLESS = 1 by default
    core.push_setpoint(CageSetpoint(3.0, 0.0, 0.0))
    core.sense(sample(0.0, 4.0))
    core.set_mode(Mode.DEPTH_HOLD, "test")
    applied = core.control().planes_rad
    core.sense(sample(DT, 4.0))
    core.set_mode(Mode.CAGE_TRACKING, "test")
    out = core.control().output
    assert out.gate_open is True
    assert out.planes_rad == pytest.approx(applied, abs=1e-12)
    assert out.ucomp_rad != 0.0


def test_cage_tracking_refusal_reason_is_exact():
    """Without a setpoint the operator reads 'mode cage_tracking refused: no cage-depth setpoint received yet'."""
    core = VehicleCore(params=default_params())
    core.sense(sample(0.0))
    with pytest.raises(ModeChangeRefused) as info:
        core.set_mode(Mode.CAGE_TRACKING, "test")
    assert str(info.value) == "mode cage_tracking refused: no cage-depth setpoint received yet"


def test_no_sensor_refusal_reason_is_exact():
    """Before any sample the reason is exactly 'no sensor data yet'."""
    core = VehicleCore(params=default_params())
    with pytest.raises(ModeChangeRefused) as info:
        core.set_mode(Mode.MANUAL, "test")
    assert str(info.value) == "mode manual refused: no sensor data yet"


# --- depth hold ---------------------------------------------------------------------------------

def test_depth_hold_telemetry_is_eq18_with_the_target_as_command():
    """Depth hold reports command = target, e = depth - target, sigma of eq 18 (s3 on the error in ft), and
    the saturation flag; the compensator fields stay empty."""
    core = VehicleCore(params=default_params())
    q, th, depth = 0.02, -0.05, 2.0
    core.sense(sample(0.0, depth, th, q))
    core.set_hold_depth(3.0)
    core.set_mode(Mode.DEPTH_HOLD, "test")
    out = core.control().output
    sigma = -0.7693 * (0 - q) - 0.6385 * (0 - th) + 0.0221 * (3.28 * (3.0 - depth))
    raw = 1.2801 * (-0.4105 * q + 0.1086 * th + math.tanh(sigma / 0.5))
    assert out.command_m == 3.0
    assert out.error_m == pytest.approx(depth - 3.0)
    assert out.sigma == pytest.approx(sigma)
    assert out.planes_rad == pytest.approx(raw) and abs(raw) < 0.4
    assert flag(out.saturated) is False
    assert out.ucomp_rad is None and out.xcom1 is None and out.gate_open is None
    core.sense(sample(DT, 12.0))  # 9 m too deep: tanh -> -1, 1.2801 beyond the 0.4 rad limit
    far = core.control().output
    assert far.planes_rad == pytest.approx(-0.4) and flag(far.saturated) is True


def test_depth_hold_uses_the_commanded_depth_over_the_parameter():
    """A commanded hold depth inside the limits is accepted even when HOLD_DEPTH_M is beyond them, and it is
    the target flown."""
    core = VehicleCore(params=default_params(DEPTH_MAX_M=60.0, HOLD_DEPTH_M=50.0))
    core.set_param("DEPTH_MAX_M", 20.0)  # the window may be tightened past the target (RULES)
    core.sense(sample(0.0))
    core.set_hold_depth(5.0)
    core.set_mode(Mode.DEPTH_HOLD, "test")
    assert core.control().output.command_m == 5.0


def test_depth_hold_refusal_names_the_hold_depth_and_the_limits():
    """With no commanded depth, HOLD_DEPTH_M = 50 m beyond DEPTH_MAX_M = 20 m is refused with exactly
    'hold depth 50 m outside the depth limits [0, 20] m'."""
    core = VehicleCore(params=default_params(DEPTH_MAX_M=60.0, HOLD_DEPTH_M=50.0))
    core.set_param("DEPTH_MAX_M", 20.0)  # the window may be tightened past the target (RULES)
    core.sense(sample(0.0))
    with pytest.raises(ModeChangeRefused) as info:
        core.set_mode(Mode.DEPTH_HOLD, "test")
    assert str(info.value) == "mode depth_hold refused: hold depth 50 m outside the depth limits [0, 20] m"


# --- manual -------------------------------------------------------------------------------------

def test_manual_starts_neutral_and_clamps_both_ways():
    """Entering manual resets the planes to 0 (no stale command); +-1 rad is clamped to +-0.4 rad."""
    core = VehicleCore(params=default_params())
    core.sense(sample(0.0))
    core.set_mode(Mode.MANUAL, "test")
    core.set_manual_planes(-1.0)
    out = core.control().output
    assert out.planes_rad == -0.4 and flag(out.saturated) is True
    core.set_manual_planes(0.3)
    core.sense(sample(DT))
    out = core.control().output
    assert out.planes_rad == 0.3 and flag(out.saturated) is False
    core.set_mode(Mode.SURFACE, "test")
    core.set_mode(Mode.MANUAL, "test")
    core.sense(sample(2 * DT))
    out = core.control().output
    assert out.planes_rad == 0.0 and flag(out.saturated) is False


# --- surface ------------------------------------------------------------------------------------

def test_surface_without_sensors_commands_neutral_planes():
    """The failsafe runs before any sample: planes 0, no target."""
    ctx = VehicleContext(VehicleCore(params=default_params()).ctx.coeffs, default_params())
    mode = SurfaceMode()
    assert mode.refusal(ctx) is None
    mode.enter(ctx, None)
    out = mode.run(ctx)
    assert out.planes_rad == 0.0 and out.command_m is None


def test_surfaced_is_announced_below_0_2_m_only_and_once():
    """At 0.20 m the vehicle is not yet surfaced (shallower than 0.2 m counts); at 0.15 m the event says
    'surfaced (depth 0.15 m)' once, and the target is the surface."""
    core = VehicleCore(params=default_params())
    core.sense(sample(0.0, 0.2))
    core.set_mode(Mode.SURFACE, "test")
    res = core.control()
    assert res.output.command_m == 0.0
    assert [e for e in res.events if e.kind == "surfaced"] == []
    core.sense(sample(DT, 0.15))
    assert [e.text for e in core.control().events if e.kind == "surfaced"] == ["surfaced (depth 0.15 m)"]
    core.sense(sample(2 * DT, 0.1))
    assert [e for e in core.control().events if e.kind == "surfaced"] == []


# --- mission ------------------------------------------------------------------------------------

def _mission_core(plan=None, t0: float = 0.0, cage: bool = True, **params: float) -> VehicleCore:
    core = VehicleCore(params=default_params(**params))
    if plan is not None:
        core.modes.mission.plan = plan
    if cage:
        core.push_setpoint(CageSetpoint(3.0, 0.0, t0))
    core.sense(sample(t0))
    core.set_mode(Mode.MISSION, "test")
    return core


def _fly(core: VehicleCore, t0: float, t1: float, cage: bool = True) -> list:
    """Steps from t0 (already sensed) to t1; every (t, result)."""
    out = []
    k = 0
    while True:
        t = t0 + k * DT
        if t > t1 + 1e-9:
            return out
        if k > 0:
            if cage:
                core.push_setpoint(CageSetpoint(3.0, 0.0, t))
            core.sense(sample(t))
        out.append((t, core.control()))
        k += 1


def test_mission_started_late_hands_off_after_handoff_s_with_the_elapsed_time_in_the_text():
    """A mission entered at t = 10 s with HANDOFF_S = 1 hands off at 11 s; the notice says
    't = 1.000 s into the mission' (the handoff text the ground station's run report reads)."""
    core = _mission_core(t0=10.0, HANDOFF_S=1.0)
    handoffs = [(t, e) for t, r in _fly(core, 10.0, 12.0) for e in r.events if e.kind == "handoff"]
    assert len(handoffs) == 1
    t, e = handoffs[0]
    assert t == 11.0 and e.t_s == 11.0 and e.severity == "notice"
    assert e.text == "handoff: depth hold -> cage tracking at t = 1.000 s into the mission"


def test_mission_items_are_announced_in_order_and_the_end_once():
    """hold 3 m (1 s), hold 4 m (1 s), surface (1 s): each item is announced with its index and depth, each
    flown with its own target, then 'mission complete; holding the last item' once; no handoff (no tracking)."""
    plan = (MissionItem("hold_depth", 1.0, 3.0), MissionItem("hold_depth", 1.0, 4.0), MissionItem("surface", 1.0))
    core = _mission_core(plan)
    flown = _fly(core, 0.0, 5.0)
    mission_events = [e for _, r in flown for e in r.events if e.kind == "mission"]
    assert [(e.t_s, e.text) for e in mission_events] == [
        (0.0, "mission item 0: hold_depth to 3 m"),
        (1.0, "mission item 1: hold_depth to 4 m"),
        (2.0, "mission item 2: surface"),
        (3.0, "mission complete; holding the last item"),
    ]
    assert not [e for _, r in flown for e in r.events if e.kind == "handoff"]
    command = {t: r.output.command_m for t, r in flown}
    assert (command[0.5], command[1.5], command[2.5], command[4.0]) == (3.0, 4.0, 0.0, 0.0)
    assert core.modes.mission.finished and core.modes.mission.index == 2


def test_mission_track_item_without_cage_holds_the_commanded_or_mission_depth():
    """A plan that reaches tracking before any cage setpoint holds MIS_DEPTH_M, or the commanded hold depth."""
    plan = (MissionItem("hold_depth", 1.0, 5.0), MissionItem("track_cage"))
    core = _mission_core(plan, cage=False, MIS_DEPTH_M=4.0)
    flown = _fly(core, 0.0, 2.0, cage=False)
    assert flown[-1][1].output.command_m == 4.0 and flown[-1][1].output.xcom1 is None
    core.set_hold_depth(6.0)
    core.sense(sample(2.0 + DT))
    assert core.control().output.command_m == 6.0


def test_mission_refuses_only_a_plan_that_starts_by_tracking_without_a_cage():
    """The thesis mission (hold first) is accepted without a setpoint; a plan starting by tracking is refused
    with exactly that reason."""
    core = _mission_core(cage=False)
    assert core.mode is Mode.MISSION
    core = VehicleCore(params=default_params())
    core.sense(sample(0.0))
    core.modes.mission.plan = (MissionItem("track_cage"),)
    with pytest.raises(ModeChangeRefused) as info:
        core.set_mode(Mode.MISSION, "test")
    assert str(info.value) == ("mode mission refused: mission starts by tracking the cage but no cage-depth "
                               "setpoint was received")
    core.push_setpoint(CageSetpoint(3.0, 0.0, 0.0))
    assert core.set_mode(Mode.MISSION, "test") is Mode.MISSION
