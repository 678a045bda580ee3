"""Mode manager, modes, handoff and parameters of the vehicle core."""

from __future__ import annotations

import math

import pytest

from cagetrack.errors import CagetrackError, ModeChangeRefused, NonFiniteInputError, OutOfRangeError
from cagetrack.mission import MissionItem
from cagetrack.modes import Mode
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import SensorSample
from vehicle_agent.core import VehicleCore
from vehicle_agent.params import THESIS_OVERRIDES, default_params


def sample(t: float, depth: float = 3.0) -> SensorSample:
    return SensorSample(t_s=t, depth_m=depth, pitch_rad=0.0, pitch_rate_rad_s=0.0)


def test_cage_tracking_refused_without_setpoint():
    """Cage tracking without any cage setpoint is refused with the reason and an event."""
    core = VehicleCore()
    core.sense(sample(0.0))
    with pytest.raises(ModeChangeRefused, match="no cage-depth setpoint"):
        core.set_mode(Mode.CAGE_TRACKING, "operator")
    assert core.mode is Mode.SURFACE
    res = core.control()
    assert any(e.kind == "mode_refused" and "setpoint" in e.text for e in res.events)


def test_modes_need_sensor_data_except_surface():
    """Before the first sample only surface may be entered."""
    core = VehicleCore(initial_mode=Mode.MANUAL)
    with pytest.raises(ModeChangeRefused, match="no sensor data"):
        core.set_mode(Mode.DEPTH_HOLD, "operator")
    assert core.set_mode(Mode.SURFACE, "failsafe") is Mode.SURFACE


def test_unknown_mode_refused():
    """A mode that does not exist is refused, listing the known modes."""
    core = VehicleCore()
    core.sense(sample(0.0))
    with pytest.raises(ModeChangeRefused, match="depth_hold"):
        core.set_mode(42, "operator")
    with pytest.raises(ModeChangeRefused, match="no such mode"):
        core.set_mode("hover", "operator")


def test_every_change_emits_an_event_with_reason():
    """Each accepted change emits a mode event naming old, new and the reason."""
    core = VehicleCore()
    core.sense(sample(0.0))
    core.set_mode("ALT_HOLD", "operator asked")
    assert core.mode is Mode.DEPTH_HOLD
    events = core.control().events
    assert any(e.kind == "mode" and "surface -> depth_hold (operator asked)" in e.text for e in events)


def test_mission_hands_off_at_40s():
    """The thesis mission switches from depth hold to cage tracking at 40.0 s, with an event."""
    core = VehicleCore(params=default_params(**THESIS_OVERRIDES))
    handoffs = []
    for k in range(int(45 / 0.125)):
        t = k * 0.125
        core.push_setpoint(CageSetpoint(3.0 + 0.5 * math.sin(2 * math.pi * t / 20), 0.0, t))
        core.sense(sample(t, 3.0))
        if k == 0:
            core.set_mode(Mode.MISSION, "test")
        res = core.control()
        handoffs += [e.t_s for e in res.events if e.kind == "handoff"]
        phase = "track" if res.output.xcom1 is not None else "hold"
        assert phase == ("track" if t >= 40.0 else "hold"), t
    assert handoffs == [40.0]


def test_handoff_time_is_a_parameter():
    """HANDOFF_S changes when the mission hands off."""
    core = VehicleCore(params=default_params(HANDOFF_S=10.0))
    times = []
    for k in range(int(15 / 0.125)):
        t = k * 0.125
        core.push_setpoint(CageSetpoint(3.0, 0.0, t))
        core.sense(sample(t))
        if k == 0:
            core.set_mode(Mode.MISSION, "test")
        times += [e.t_s for e in core.control().events if e.kind == "handoff"]
    assert times == [10.0]


def test_mission_with_depth_out_of_limits_refused():
    """A mission whose hold depth is below DEPTH_MAX_M is refused with the limit in the reason."""
    core = VehicleCore()
    core.sense(sample(0.0))
    core.modes.mission.plan = (MissionItem("hold_depth", 40.0, 500.0), MissionItem("track_cage"))
    with pytest.raises(ModeChangeRefused, match=r"500 m outside the depth limits \[0, 20\] m"):
        core.set_mode(Mode.MISSION, "test")
    assert core.mode is Mode.SURFACE


def test_setpoint_out_of_limits_or_nan_refused():
    """Setpoints above the surface, below the depth limit or NaN are refused; the last good stays."""
    core = VehicleCore()
    core.push_setpoint(CageSetpoint(3.0, 0.0, 0.0))
    with pytest.raises(OutOfRangeError):
        core.push_setpoint(CageSetpoint(-1.0, 0.0, 0.125))
    with pytest.raises(OutOfRangeError):
        core.push_setpoint(CageSetpoint(25.0, 0.0, 0.125))
    with pytest.raises(NonFiniteInputError):
        core.push_setpoint(CageSetpoint(math.nan, 0.0, 0.125))
    assert core.ctx.cage.latest == CageSetpoint(3.0, 0.0, 0.0)


def test_manual_planes_clamped_and_nan_refused():
    """Manual planes are clamped to the limit; a NaN command is refused."""
    core = VehicleCore()
    core.sense(sample(0.0))
    core.set_mode(Mode.MANUAL, "operator")
    core.set_manual_planes(1.0)
    res = core.control()
    assert res.planes_rad == pytest.approx(0.4) and res.output.saturated
    with pytest.raises(NonFiniteInputError):
        core.set_manual_planes(math.nan)


def test_param_refusal_keeps_old_value():
    """Non-finite, out-of-range or undesignable parameters are refused and the old value kept."""
    core = VehicleCore()
    with pytest.raises(NonFiniteInputError):
        core.set_param("CAGE_PERIOD_S", math.nan)
    with pytest.raises(OutOfRangeError):
        core.set_param("PLANES_LIM_RAD", 2.0)
    with pytest.raises(CagetrackError, match="unknown parameter"):
        core.set_param("NOPE", 1.0)
    assert core.ctx.params["CAGE_PERIOD_S"] == 20.0
    assert core.ctx.params["PLANES_LIM_RAD"] == 0.4
    # custom poles with an unpaired complex pole: the store accepts the number, the design refuses
    core.set_param("ES_P2_IM", 0.2)
    gains_before = core.ctx.es.design.K.copy()
    with pytest.raises(CagetrackError, match="conjugate"):
        core.set_param("ES_POLE_SET", 2)
    assert core.ctx.params["ES_POLE_SET"] == 0
    assert (core.ctx.es.design.K == gains_before).all()


def test_param_change_redesigns():
    """Setting CAGE_PERIOD_S redesigns the compensator for the new frequency."""
    core = VehicleCore()
    core.set_param("CAGE_PERIOD_S", 30.0)
    assert core.ctx.es.design.omega_rad_s == pytest.approx(2 * math.pi / 30.0)


def test_surface_mode_announces_surfacing():
    """Surface drives the vehicle up from 5 m on the eq 51 plant and reports once when it is at the top."""
    from cagetrack.vehicle import load_coefficients
    from sim_bridge.plant import LinearPlant

    plant = LinearPlant(load_coefficients("aries"), 0.125, 5.0)
    core = VehicleCore()
    core.sense(sample(0.0, plant.depth_m))
    core.set_mode(Mode.SURFACE, "operator")
    surfaced, depths = [], []
    for k in range(int(120 / 0.125)):
        t = (k + 1) * 0.125
        core.sense(SensorSample(t, plant.depth_m, plant.x[2], plant.x[1], plant.depth_rate_m_s))
        res = core.control()
        assert res.output.command_m in (None, 0.0)  # the target is the surface
        surfaced += [(t, plant.depth_m) for e in res.events if e.kind == "surfaced"]
        depths.append(plant.depth_m)
        plant.step(res.planes_rad)
    assert len(surfaced) == 1 and surfaced[0][1] < 0.2
    assert max(depths) <= 5.0 + 0.05 and depths[-1] < 0.2


@pytest.mark.parametrize("field,value,error", [
    ("t_s", math.nan, NonFiniteInputError), ("depth_m", math.inf, NonFiniteInputError),
    ("pitch_rad", math.nan, NonFiniteInputError), ("depth_rate_m_s", -math.inf, NonFiniteInputError),
    ("depth_m", 11_000.5, OutOfRangeError), ("pitch_rad", -3.2, OutOfRangeError),
    ("pitch_rate_rad_s", 10.01, OutOfRangeError), ("depth_rate_m_s", 20.5, OutOfRangeError),
    ("depth_m", "3", NonFiniteInputError),
])
def test_sensor_sample_refuses_what_no_vehicle_reads(field: str, value: object, error: type) -> None:
    """A sensor sample with a non-finite, non-numeric or physically impossible value is refused, naming it."""
    values: dict[str, object] = {"t_s": 1.0, "depth_m": 3.0, "pitch_rad": 0.1, "pitch_rate_rad_s": 0.0,
                                 "depth_rate_m_s": 0.0}
    SensorSample(**values)  # type: ignore[arg-type]
    SensorSample(1.0, 11_000.0, math.pi, -10.0, 20.0)  # the edges are readings
    values[field] = value
    with pytest.raises(error, match=field):
        SensorSample(**values)  # type: ignore[arg-type]
