"""MAVLink frames of an in-process run, as the protocol puts them on the wire.

A test source for the ground station's decoding, dashboard, recording and report, built
from :func:`cagetrack.app.simulate.run_scenario` with pymavlink's own encoder (frames are
packed and parsed back, so srcSystem and sequence numbers are real). The live-process
tests use the real vehicle agent instead.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

from pymavlink.dialects.v20 import common as mavlink

from cagetrack.app.simulate import Trace
from cagetrack.modes import Mode


def _packer(sysid: int, compid: int) -> tuple[mavlink.MAVLink, mavlink.MAVLink]:
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    dec = mavlink.MAVLink(None)
    dec.robust_parsing = True
    return enc, dec


def trace_frames(trace: Trace, sysid: int = 1, drop_every: int = 0) -> Iterator[tuple[bytes, object]]:
    """(raw frame, parsed message) per frame of the run, in send order.

    Per 8 Hz step: ATTITUDE, LOCAL_POSITION_NED, NAMED_VALUE_FLOAT (PLANES, ERR_M, CMD_M),
    POSITION_TARGET_LOCAL_NED, the cage sensor's LOCAL_POSITION_NED (sysid 100); a HEARTBEAT
    every 8 steps; a STATUSTEXT per event. ``drop_every`` > 0 leaves out every n-th vehicle
    frame after encoding it (a lossy link: the sequence numbers show the gap).
    """
    veh, dec = _packer(sysid, 1)
    cage, cdec = _packer(100, 1)
    events = sorted(trace.events, key=lambda e: e.t_s)
    ei = 0
    n = 0
    for k, t in enumerate(trace.t_s):
        ms = int(round(t * 1e3))
        mode = Mode.MISSION
        msgs = []
        if k % 8 == 0:
            msgs.append(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode), mavlink.MAV_STATE_ACTIVE, 3))
        msgs += [
            mavlink.MAVLink_attitude_message(ms, 0.0, trace.pitch_rad[k], 0.0, 0.0, trace.pitch_rate_rad_s[k], 0.0),
            mavlink.MAVLink_local_position_ned_message(ms, 0.0, 0.0, trace.depth_m[k], 0.0, 0.0,
                                                       trace.depth_rate_m_s[k]),
            mavlink.MAVLink_named_value_float_message(ms, b"PLANES", trace.planes_rad[k]),
            mavlink.MAVLink_named_value_float_message(ms, b"ERR_M", trace.error_m[k]),
        ]
        if math.isfinite(trace.command_m[k]):
            msgs.append(mavlink.MAVLink_named_value_float_message(ms, b"CMD_M", trace.command_m[k]))
        msgs.append(mavlink.MAVLink_position_target_local_ned_message(
            ms, mavlink.MAV_FRAME_LOCAL_NED, 0, 0.0, 0.0, trace.cage_m[k], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        while ei < len(events) and events[ei].t_s <= t + 1e-9:
            msgs.append(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, events[ei].text[:50].encode(),
                                                           0, 0))
            ei += 1
        for m in msgs:
            raw = bytes(m.pack(veh))
            veh.seq = (veh.seq + 1) % 256
            n += 1
            if drop_every and n % drop_every == 0:
                continue
            yield raw, dec.parse_char(raw)
        c = mavlink.MAVLink_local_position_ned_message(ms, 0.0, 0.0, trace.cage_m[k], 0.0, 0.0, 0.0)
        raw = bytes(c.pack(cage))
        cage.seq = (cage.seq + 1) % 256
        yield raw, cdec.parse_char(raw)
