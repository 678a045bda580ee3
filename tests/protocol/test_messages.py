"""The message mapping: round trips, units, and what float32 on the wire costs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cagetrack import messages as mm
from cagetrack.app.simulate import run_scenario
from cagetrack.errors import CagetrackError, NonFiniteInputError
from cagetrack.scenario import load_scenario
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import SensorSample
from vehicle_agent.step import core_for as make_core


def _wire(msgs):
    """Pack and parse again, as a peer would see the frames."""
    tx, rx = mm.new_mav(1, 1), mm.new_mav(2, 2)
    out = []
    for m in msgs:
        out.extend(rx.parse_buffer(m.pack(tx)) or [])
    return out


def test_hil_round_trip_keeps_depth_pitch_and_rate():
    """A sensor step survives the wire to float32 precision (depth rate too), joined by time_usec."""
    asm = mm.HilAssembler()
    msgs = _wire(mm.hil_sensor_msgs(40.125, 3.2345678, -0.0123, 0.0456, 0.2034567))
    assert [m.get_type() for m in msgs] == list(mm.HIL_STEP_MESSAGES)
    got = [asm.add(m) for m in msgs]
    assert got[:2] == [None, None]
    s = got[2]
    assert s.t_s == 40.125
    assert s.depth_m == pytest.approx(3.2345678, abs=3e-7)
    assert s.pitch_rad == pytest.approx(-0.0123, abs=1e-8)
    assert s.pitch_rate_rad_s == pytest.approx(0.0456, rel=1e-7)
    # float32 in VISION_SPEED_ESTIMATE, not HIL_STATE_QUATERNION's cm/s
    assert s.depth_rate_m_s == pytest.approx(0.2034567, rel=1e-7)


def test_hil_step_waits_for_every_frame_of_its_own_stamp():
    """Frames of two steps interleaved join by time_usec; a step yields only once its last frame is in."""
    asm = mm.HilAssembler()
    a = _wire(mm.hil_sensor_msgs(1.0, 3.0, 0.01, 0.02, 0.1))
    b = _wire(mm.hil_sensor_msgs(1.125, 3.5, 0.02, 0.03, -0.1))
    got = [asm.add(m) for m in (b[0], a[0], a[2], b[1], b[2])]  # step 1.0 lacks its speed frame
    assert got[:4] == [None] * 4
    assert got[4] is not None and got[4].t_s == 1.125 and got[4].depth_rate_m_s == pytest.approx(-0.1, rel=1e-7)
    late = asm.add(a[1])
    assert late is not None and late.t_s == 1.0 and late.depth_m == pytest.approx(3.0, abs=3e-7)
    with pytest.raises(CagetrackError, match="not a sensor-step frame"):
        asm.add(_wire([mm.actuator_msg(125000, 0.1)])[0])


def test_actuator_and_setpoint_round_trip():
    """Planes in controls[0] (rad) and the cage setpoint z/vz/time come back as sent."""
    (act,) = _wire([mm.actuator_msg(125000, -0.3999)])
    assert mm.decode_actuator(act) == (125000, pytest.approx(-0.3999, rel=1e-7))
    (sp,) = _wire([mm.setpoint_msg(1, 3.5, -0.157, 12.375)])
    d = mm.decode_setpoint(sp)
    assert (d.depth_m, d.stamp_s) == (3.5, 12.375)
    assert d.rate_m_s == pytest.approx(-0.157, rel=1e-7)


def test_nan_setpoint_and_foreign_frame_are_refused():
    """A NaN depth or a setpoint in another coordinate frame raises a clear error."""
    (sp,) = _wire([mm.setpoint_msg(1, math.nan, 0.0, 1.0)])
    with pytest.raises(NonFiniteInputError):
        mm.decode_setpoint(sp)
    bad = mm.setpoint_msg(1, 3.0, 0.0, 1.0)
    bad.coordinate_frame = mm.mavlink.MAV_FRAME_BODY_NED
    with pytest.raises(CagetrackError, match="LOCAL_NED"):
        mm.decode_setpoint(_wire([bad])[0])


def test_mission_item_mapping_round_trip():
    """Each mission kind maps onto its MAV_CMD and back; inf duration travels as 0."""
    for kind, dur, depth in [("hold_depth", 40.0, 3.0), ("track_cage", math.inf, 0.0), ("surface", 5.0, 0.0)]:
        (m,) = _wire([mm.mission_item_msg(1, 1, 0, kind, dur, depth)])
        assert m.command == mm.MISSION_CMDS[kind]
        assert mm.mission_item_fields(m) == (kind, dur, depth)
        wire_duration = m.param2 if kind == "track_cage" else m.param1
        assert wire_duration == (0.0 if math.isinf(dur) else dur)


def test_long_statustext_is_chunked():
    """Text beyond 50 bytes goes out in MAVLink 2 chunks that join back to the text."""
    text = "mode cage_tracking refused: mission starts by tracking the cage but no setpoint"
    msgs = _wire(mm.statustext_msgs(text, "warning", 7))
    assert len(msgs) == 2 and {m.id for m in msgs} == {7}
    assert "".join(mm.text_of(m) for m in msgs) == text


def test_float32_wire_moves_sea_trial_trace_less_than_1e6_m():
    """The wire's float32 roundings, applied in process, move the sea-trial depth < 1e-6 m."""
    ref = run_scenario("sea-trial")
    sc = load_scenario("sea-trial")
    plant = LinearPlant(load_coefficients(sc.truth), sc.dt_s, sc.initial_depth_m)
    core = make_core(sc)
    asm = mm.HilAssembler()
    depth = []
    for k in range(sc.steps):
        t = k * sc.dt_s
        x = plant.x
        (sp_msg,) = _wire([mm.setpoint_msg(1, sc.cage.depth_m(t), sc.cage.rate_m_s(t), t)])
        sp = mm.decode_setpoint(sp_msg)
        core.push_setpoint(CageSetpoint(sp.depth_m, sp.rate_m_s, sp.stamp_s))
        samples = [asm.add(m) for m in _wire(mm.hil_sensor_msgs(t, x[3], x[2], x[1], plant.depth_rate_m_s))]
        s = samples[-1]
        core.sense(SensorSample(s.t_s, s.depth_m, s.pitch_rad, s.pitch_rate_rad_s, s.depth_rate_m_s))
        if k == 0:
            core.set_mode(sc.mode, "test")
        res = core.control()
        depth.append(plant.depth_m)
        (act,) = _wire([mm.actuator_msg(s.time_usec, res.planes_rad)])
        plant.step(mm.decode_actuator(act)[1])
    diff = float(np.max(np.abs(np.array(depth) - ref.depth_m)))
    assert 0.0 < diff < 1e-6
