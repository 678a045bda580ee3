"""Telemetry logs: pymavlink reads them back, and nothing recorded is ever overwritten."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cagetrack.app.simulate import run_scenario
from gcs.recordings.tlog import TlogWriter, read_tlog
from tests.conftest import wait_until
from tests.gcs.trace_frames import trace_frames


@pytest.fixture(scope="module")
def frames():
    """The sea-trial run's frames (vehicle 1 and its cage)."""
    return list(trace_frames(run_scenario("sea-trial"), 1))


def test_tlog_round_trips_through_pymavlink(tmp_path, frames):
    """Every frame written comes back from pymavlink's tlog reader, in order, with its timestamp."""
    t0 = 1_700_000_000_000_000
    with TlogWriter(tmp_path / "a.tlog") as w:
        for k, (raw, _msg) in enumerate(frames):
            w.write_frame(raw, t0 + 1000 * k)
    back = list(read_tlog(tmp_path / "a.tlog"))
    assert len(back) == len(frames)
    assert [m.get_type() for _t, m in back] == [m.get_type() for _r, m in frames]
    assert back[10][0] == pytest.approx((t0 + 10_000) / 1e6)
    assert bytes(back[-1][1].get_msgbuf()) == frames[-1][0]
    # every frame, byte for byte, and every timestamp (tlog stamps are integer microseconds)
    assert [bytes(m.get_msgbuf()) for _t, m in back] == [raw for raw, _m in frames]
    assert [round(t * 1e6) for t, _m in back] == [t0 + 1000 * k for k in range(len(frames))]


def test_mavlogdump_reads_the_log(tmp_path, frames):
    """pymavlink's mavlogdump.py (the standard tool) lists the log's message types."""
    with TlogWriter(tmp_path / "b.tlog") as w:
        for raw, _msg in frames[:400]:
            w.write_frame(raw)
    mavlogdump = Path(sys.executable).parent / "mavlogdump.py"  # installed by pymavlink
    tool = subprocess.run([sys.executable, str(mavlogdump), "--types", "LOCAL_POSITION_NED",
                           str(tmp_path / "b.tlog")], capture_output=True, text=True, timeout=60)
    assert tool.returncode == 0, tool.stderr
    want = sum(1 for _r, m in frames[:400] if m.get_type() == "LOCAL_POSITION_NED")
    assert tool.stdout.count("LOCAL_POSITION_NED") == want


def test_a_restart_opens_a_new_file(tmp_path, frames):
    """Two writers on the same directory (a restarted ground station) write two files, the first kept intact."""
    first = TlogWriter(directory=tmp_path, prefix="gcs")
    for raw, _m in frames[:100]:
        first.write_frame(raw)
    first.close()
    size = first.path.stat().st_size
    second = TlogWriter(directory=tmp_path, prefix="gcs")
    for raw, _m in frames[100:150]:
        second.write_frame(raw)
    second.close()
    assert second.path != first.path
    assert first.path.stat().st_size == size
    assert len(list(read_tlog(first.path))) == 100 and len(list(read_tlog(second.path))) == 50


def test_explicit_existing_path_is_refused(tmp_path):
    """Asking for a log file that exists is refused with advice, and the file is untouched."""
    p = tmp_path / "run.tlog"
    p.write_bytes(b"old")
    with pytest.raises(ValueError, match="never overwritten"):
        TlogWriter(p)
    assert p.read_bytes() == b"old"


def test_background_flush_reaches_the_os_without_close(tmp_path, frames):
    """Records written and then left alone reach the disk by the background flush alone, without close()."""
    w = TlogWriter(tmp_path / "c.tlog", flush_s=0.5)
    for raw, _m in frames[:20]:
        w.write_frame(raw)
    want = sum(8 + len(r) for r, _m in frames[:20])
    # the flusher's period (flush_s / 2) is its own business; the wait only guards against a hang
    wait_until(lambda: (tmp_path / "c.tlog").stat().st_size == want, 30.0, "the 20 records on disk", poll_s=0.05)
    assert [bytes(m.get_msgbuf()) for _t, m in read_tlog(tmp_path / "c.tlog")] == [r for r, _m in frames[:20]]
    w.close()


def test_missing_log_is_a_clear_error(tmp_path):
    """Reading a log that does not exist names the path."""
    with pytest.raises(ValueError, match="no telemetry log"):
        list(read_tlog(tmp_path / "nope.tlog"))
