"""The one recording reader: .tlog files and CSV logs read back as per-vehicle time series."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from cagetrack import messages as mm
from cagetrack import recording
from cagetrack.app.simulate import Trace, run_scenario
from cagetrack.modes import Mode
from gcs.recordings.tlog import TlogWriter
from tests.gcs.trace_frames import trace_frames
from vehicle_agent.context import SensorSample
from vehicle_agent.onboard_log import OnboardLog


@pytest.fixture(scope="module")
def trace() -> Trace:
    """The sea-trial run in process (vehicle 1, its cage, a handoff at 40 s)."""
    return run_scenario("sea-trial")


@pytest.fixture(scope="module")
def frames(trace: Trace) -> list[tuple[bytes, object]]:
    """The run's frames as the protocol puts them on the wire."""
    return list(trace_frames(trace, 1))


def _write(path: Path, frames: list[tuple[bytes, object]]) -> Path:
    with TlogWriter(path) as w:
        for k, (raw, _msg) in enumerate(frames):
            w.write_frame(raw, 1_700_000_000_000_000 + 1000 * k)
    return path


def _step(frames: list[tuple[bytes, object]], t_ms: int) -> list[tuple[bytes, object]]:
    """The frames stamped ``t_ms`` (one step's telemetry and its cage sample)."""
    return [f for f in frames if getattr(f[1], "time_boot_ms", None) == t_ms]


def test_tlog_reads_as_the_vehicles_series(trace: Trace, frames, tmp_path: Path) -> None:
    """A ground-station .tlog reads as the vehicle's depth, pitch, planes and the cage depth per step, float32."""
    rec = recording.read_tlogs([_write(tmp_path / "a.tlog", frames)])
    assert list(rec.vehicles) == [1]
    s = rec.vehicle(1)
    np.testing.assert_array_equal(s.t_s, np.round(trace.t_s * 1e3) / 1e3)
    for name in ("depth_m", "pitch_rad", "planes_rad", "cage_depth_m"):
        assert s.count(name) == trace.t_s.size, name
    np.testing.assert_allclose(s.depth_m, trace.depth_m, atol=1e-5)
    np.testing.assert_allclose(s.pitch_rad, trace.pitch_rad, atol=1e-6)
    np.testing.assert_allclose(s.pitch_rate_rad_s, trace.pitch_rate_rad_s, atol=1e-6)
    np.testing.assert_allclose(s.planes_rad, trace.planes_rad, atol=1e-6)
    np.testing.assert_allclose(s.cage_depth_m, trace.cage_m, atol=1e-5)
    assert s.count("servo_planes_rad") == 0 and s.planes_channel == "planes_rad"
    assert rec.frames == [len(frames)] and s.frames == [len(frames)]
    assert s.heartbeats == [sum(1 for _r, m in frames if m.get_type() == "HEARTBEAT")]
    # the first heartbeat comes before any ATTITUDE: it has no vehicle time, so it is only counted
    assert s.count("mode") == s.heartbeats[0] - 1 and set(s.mode[s.received["mode"]]) == {Mode.MISSION.label}
    handoff = [e for e in s.events if e.text.startswith("handoff")]
    assert handoff and handoff[0].t_s == pytest.approx(40.0)
    assert np.all(s.source == 0)


def test_a_sample_recorded_twice_counts_once(frames, tmp_path: Path) -> None:
    """A step (and its event) written twice into one .tlog reads exactly as the clean log."""
    clean = recording.read_tlogs([_write(tmp_path / "clean.tlog", frames)]).vehicle()
    event_ms = int(round(clean.events[0].t_s * 1e3))
    twice = frames[:]
    for t_ms in (1000, event_ms):
        step = _step(frames, t_ms)
        at = twice.index(step[-1]) + 1
        twice[at:at] = step + [f for f in frames[frames.index(step[0]):frames.index(step[-1])]
                               if f[1].get_type() == "STATUSTEXT"]
    s = recording.read_tlogs([_write(tmp_path / "twice.tlog", twice)]).vehicle()
    assert s.frames[0] > clean.frames[0]
    np.testing.assert_array_equal(s.t_s, clean.t_s)
    np.testing.assert_array_equal(s.depth_m, clean.depth_m)
    assert [(e.t_s, e.text) for e in s.events] == [(e.t_s, e.text) for e in clean.events]


def test_a_restart_merges_the_recordings_by_vehicle_time(trace: Trace, frames, tmp_path: Path) -> None:
    """Two overlapping recordings merge on vehicle time: the overlap once, from the first file; counts per file."""
    cut = len(frames) // 2
    a = _write(tmp_path / "flight-01.tlog", frames[:cut])
    b = _write(tmp_path / "flight-02.tlog", frames[cut - 40:])
    s = recording.read_tlogs([a, b]).vehicle()
    np.testing.assert_array_equal(s.t_s, np.round(trace.t_s * 1e3) / 1e3)
    assert s.frames == [cut, len(frames) - cut + 40]
    assert sum(s.heartbeats) >= sum(1 for _r, m in frames if m.get_type() == "HEARTBEAT")
    first_b = int(np.argmax(s.source == 1))
    assert np.all(s.source[:first_b] == 0) and np.all(s.source[first_b:] == 1)
    # the overlap's steps came from flight-01
    assert s.t_s[first_b] > frames[cut - 1][1].time_boot_ms / 1e3 - 0.25


def test_a_gap_is_a_gap_and_the_window_may_skip_it(trace: Trace, frames, tmp_path: Path) -> None:
    """Lost steps are absent, not filled; the refusal names the longest unbroken stretch; a window may skip the gap."""
    lost = {int(round(t * 1e3)) for t in trace.t_s[400:403]}
    kept = [f for f in frames if getattr(f[1], "time_boot_ms", None) not in lost]
    s = recording.read_tlogs([_write(tmp_path / "gap.tlog", kept)]).vehicle()
    assert s.n == trace.t_s.size - 3
    gaps = np.nonzero(np.diff(s.t_s) > 0.2)[0]
    assert [(s.t_s[i], s.t_s[i + 1]) for i in gaps] == [(49.875, 50.375)]
    with pytest.raises(recording.RecordingError, match=r"about 3 telemetry sample\(s\) missing in 1 gap.*"
                                                      r"between t = 49.875 and 50.375 s.*"
                                                      r"Longest unbroken stretch: 50.375 to"):
        recording.unbroken_stretch(s.t_s, (None, None), "gap.tlog")
    keep = recording.unbroken_stretch(s.t_s, (60.0, None), "gap.tlog")
    assert s.t_s[keep][0] == 50.375 and s.t_s[keep][-1] == s.t_s[-1]


def test_chunked_statustext_is_one_event(frames, tmp_path: Path) -> None:
    """A STATUSTEXT longer than 50 bytes, sent as MAVLink 2 chunks, reads as one event with the whole text."""
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    dec = mavlink.MAVLink(None)
    text = "a long event text that will not fit in a single STATUSTEXT frame, so it is chunked"
    extra = []
    for m in mm.statustext_msgs(text, "warning", msg_id=7):
        raw = bytes(m.pack(enc))
        extra.append((raw, dec.parse_char(raw)))
    s = recording.read_tlogs([_write(tmp_path / "chunks.tlog", frames[:200] + extra)]).vehicle()
    assert [e.text for e in s.events if e.text.startswith("a long")] == [text]


def test_the_vehicles_own_log_reads_as_its_series(tmp_path: Path) -> None:
    """The vehicle's CSV log (vehicle_agent.onboard_log) reads as measured series with its modes, every row a sample."""
    path = tmp_path / "vehicle.csv"
    log = OnboardLog(path)
    for k in range(30):
        t = 0.125 * k
        log.write(SensorSample(t, 2.0 + 0.01 * k, 0.001 * k, -0.002 * k, 0.08), 0.01 * k,
                  Mode.DEPTH_HOLD if k < 10 else Mode.CAGE_TRACKING, 3.0 if k < 10 else None)
    log.close()
    s = recording.read_csv_log(path)
    assert s.measured and s.n == 30 and s.files == [path]
    np.testing.assert_array_equal(s.t_s, 0.125 * np.arange(30))
    np.testing.assert_allclose(s.depth_m, 2.0 + 0.01 * np.arange(30))
    np.testing.assert_allclose(s.planes_rad, 0.01 * np.arange(30))
    assert list(s.mode[:10]) == [Mode.DEPTH_HOLD.label] * 10 and s.mode[10] == Mode.CAGE_TRACKING.label
    assert s.count("depth_m") == 30 and s.count("cage_depth_m") == 0


def test_the_sim_trace_reads_measured_or_true(tmp_path: Path) -> None:
    """A trace CSV reads its sensor columns by default and the plant's true states on request, with the cage."""
    tr = run_scenario("sea-trial")
    path = tmp_path / "trace.csv"
    tr.write_csv(path)
    meas = recording.read_csv_log(path)
    true = recording.read_csv_log(path, use_measured=False)
    assert meas.measured and not true.measured
    np.testing.assert_array_equal(meas.depth_m, tr.meas_depth_m)
    np.testing.assert_array_equal(true.depth_m, tr.depth_m)
    np.testing.assert_array_equal(true.cage_depth_m, tr.cage_m)


def test_unreadable_recordings_are_refused(tmp_path: Path) -> None:
    """A missing .tlog, no file at all, and a CSV without the needed columns each give a RecordingError; a .tlog of
    random bytes reads as no telemetry (pymavlink finds no valid frame in it)."""
    with pytest.raises(recording.RecordingError, match="no telemetry log"):
        recording.read_tlogs([tmp_path / "none.tlog"])
    with pytest.raises(recording.RecordingError, match="no .tlog"):
        recording.read_tlogs([])
    (tmp_path / "bad.csv").write_text("t_s,depth_m\n0,1\n")
    with pytest.raises(recording.RecordingError, match="missing column"):
        recording.read_csv_log(tmp_path / "bad.csv")
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8)))
    assert recording.read_tlogs([junk]).vehicle(1).count("depth_m") == 0
