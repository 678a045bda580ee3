"""Identification from a MAVLink .tlog of standard telemetry (ATTITUDE, LOCAL_POSITION_NED, planes)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from cagetrack import ident
from cagetrack.app.simulate import Trace, run_scenario
from cagetrack.scenario import load_scenario
from cagetrack.vehicle import load_coefficients

ARIES = load_coefficients("aries")


def write_tlog(trace: Trace, path: Path, planes: str = "named", drop: range | set[int] = frozenset(),
               twice: range | set[int] = frozenset()) -> None:
    """Write the trace's sensor columns as the vehicle (sysid 1) sends them, plus the cage's (sysid 100).

    Steps in ``drop`` are left out (telemetry lost); steps in ``twice`` are written twice.
    """
    vehicle = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    cage = mavlink2.MAVLink(None, srcSystem=100, srcComponent=1)
    with open(path, "wb") as fh:
        def put(mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message, t_s: float) -> None:
            fh.write(struct.pack(">Q", int(1.7e15 + t_s * 1e6)) + msg.pack(mav))
        steps = [k for k in range(trace.t_s.size) if k not in drop for _ in range(2 if k in twice else 1)]
        for k in steps:
            t = float(trace.t_s[k])
            ms = int(round(t * 1000))
            put(vehicle, vehicle.attitude_encode(ms, 0.0, trace.meas_pitch_rad[k], 0.0, 0.0,
                                                 trace.meas_pitch_rate_rad_s[k], 0.0), t)
            put(vehicle, vehicle.local_position_ned_encode(ms, 0.0, 0.0, trace.meas_depth_m[k], 0.0, 0.0,
                                                           trace.meas_depth_rate_m_s[k]), t)
            if planes == "named":
                put(vehicle, vehicle.named_value_float_encode(ms, b"PLANES", trace.planes_rad[k]), t)
            else:
                raw = int(round(1500 + 500 * trace.planes_rad[k]))
                put(vehicle, vehicle.servo_output_raw_encode(ms * 1000, 0, raw, 1500, 1500, 1500,
                                                             1500, 1500, 1500, 1500), t)
            # the cage sensor's own LOCAL_POSITION_NED must not be taken for the vehicle's
            put(cage, cage.local_position_ned_encode(ms, 0.0, 0.0, trace.cage_m[k], 0.0, 0.0, 0.0), t)


@pytest.fixture(scope="module")
def trace() -> Trace:
    return run_scenario(load_scenario("ident-excitation"))


def test_tlog_reader_returns_the_vehicles_measurements(trace: Trace, tmp_path: Path) -> None:
    """A .tlog reads as the vehicle's depth, pitch, rates and planes (float32), not the cage's."""
    path = tmp_path / "run.tlog"
    write_tlog(trace, path)
    log = ident.read_run_log(path)
    assert log.t_s.size == trace.t_s.size
    np.testing.assert_allclose(log.depth_m, trace.meas_depth_m, rtol=1e-6)
    np.testing.assert_allclose(log.pitch_rad, trace.meas_pitch_rad, atol=1e-7)
    np.testing.assert_allclose(log.pitch_rate_rad_s, trace.meas_pitch_rate_rad_s, atol=1e-7)
    np.testing.assert_allclose(log.depth_rate_m_s, trace.meas_depth_rate_m_s, atol=1e-7)
    np.testing.assert_allclose(log.planes_rad, trace.planes_rad, atol=1e-7)


def test_identification_from_tlog_matches_the_csv(trace: Trace, tmp_path: Path) -> None:
    """The same run identified from its .tlog and from its trace CSV gives the same four estimates to 1 %."""
    tlog, csv = tmp_path / "run.tlog", tmp_path / "run.csv"
    write_tlog(trace, tlog)
    trace.write_csv(csv)
    a = ident.identify(ident.read_run_log(tlog), ARIES, window_s=(10.0, None)).estimates()
    b = ident.identify(ident.read_run_log(csv), ARIES, window_s=(10.0, None)).estimates()
    for k in ident.ESTIMATED:
        assert a[k] == pytest.approx(b[k], rel=0.01), k
    assert a["Mq"] == pytest.approx(ARIES.Mq, rel=0.02)


def test_servo_output_is_the_fallback_for_the_planes(trace: Trace, tmp_path: Path) -> None:
    """Without NAMED_VALUE_FLOAT PLANES, SERVO_OUTPUT_RAW servo1 reads as (raw - 1500) / 500 rad."""
    path = tmp_path / "servo.tlog"
    write_tlog(trace, path, planes="servo")
    log = ident.read_run_log(path)
    np.testing.assert_allclose(log.planes_rad, trace.planes_rad, atol=0.5 / 500 + 1e-9)


def test_tlog_without_vehicle_telemetry_is_refused(tmp_path: Path) -> None:
    """A .tlog of garbage bytes, or with no vehicle attitude, is refused and says what it found."""
    path = tmp_path / "junk.tlog"
    path.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8)))
    with pytest.raises(ident.IdentificationError, match="no sample of vehicle 1"):
        ident.read_run_log(path)
    # well-formed frames, but only the cage sensor's (sysid 100): no vehicle attitude
    cage = mavlink2.MAVLink(None, srcSystem=100, srcComponent=1)
    path = tmp_path / "cage-only.tlog"
    path.write_bytes(b"".join(struct.pack(">Q", int(1.7e15) + 125_000 * k)
                              + cage.local_position_ned_encode(125 * k, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0).pack(cage)
                              for k in range(50)))
    # and it says what it found: none of the cage's 50 positions counted as the vehicle's
    found = r"no sample of vehicle 1.*\(ATTITUDE 0, LOCAL_POSITION_NED 0, "
    with pytest.raises(ident.IdentificationError, match=found):
        ident.read_run_log(path)


def test_duplicated_telemetry_counts_once(trace: Trace, tmp_path: Path) -> None:
    """Samples recorded twice (same time_boot_ms) read as one: the log equals the clean one."""
    path = tmp_path / "twice.tlog"
    write_tlog(trace, path, twice=range(100, 200))
    log = ident.read_run_log(path)
    np.testing.assert_array_equal(log.t_s, trace.t_s)
    np.testing.assert_allclose(log.depth_m, trace.meas_depth_m, rtol=1e-6)


def test_telemetry_gap_is_refused_naming_it_unless_the_window_skips_it(trace: Trace, tmp_path: Path) -> None:
    """Steps 400-402 lost: refused with the gap and the longest stretch; a window after it identifies."""
    path = tmp_path / "gap.tlog"
    write_tlog(trace, path, drop=range(400, 403))
    with pytest.raises(ident.IdentificationError, match=r"about 3 telemetry sample\(s\) missing in 1 gap.*"
                                                        r"between t = 49.875 and 50.375 s.*"
                                                        r"Longest unbroken stretch: 50.375 to 1799.88 s"):
        ident.read_run_log(path)
    with pytest.raises(ident.IdentificationError, match="missing"):
        ident.read_run_log(path, window_s=(10.0, 100.0))  # across the gap
    log = ident.read_run_log(path, window_s=(60.0, None))
    # the whole stretch after the gap, so the planes lag starts before the window
    np.testing.assert_array_equal(log.t_s, trace.t_s[403:])
    a = ident.identify(log, ARIES, window_s=(60.0, None)).estimates()
    assert a["Mq"] == pytest.approx(ARIES.Mq, rel=0.02)
    early = ident.read_run_log(path, window_s=(None, 40.0))
    np.testing.assert_array_equal(early.t_s, trace.t_s[:400])
