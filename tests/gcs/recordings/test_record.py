"""`cagetrack gcs record` as a real process on a real UDP socket: crashes and restarts lose nothing flushed."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

import pytest

from cagetrack.app.simulate import run_scenario
from gcs.recordings.tlog import read_tlog
from gcs.station.launch import free_port
from tests.conftest import REPO
from tests.gcs.trace_frames import trace_frames


def start_record(tmp_path, port: int, *extra: str) -> subprocess.Popen:
    """Start the recorder and wait until it says where it records."""
    proc = subprocess.Popen([sys.executable, "-m", "cagetrack.app",
                             "gcs", "record", "--listen", f"udpin:127.0.0.1:{port}",
                             "--out-dir", str(tmp_path), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=REPO)
    line = proc.stderr.readline()
    assert "recording to" in line, line + proc.stderr.read()
    return proc


@pytest.fixture(scope="module")
def frames():
    """Raw frames of the sea-trial run (vehicle 1 and its cage)."""
    return [raw for raw, _m in trace_frames(run_scenario("sea-trial"), 1)]


def wait_size(path_glob, size: int, timeout_s: float = 30.0) -> int:
    """The on-disk size of the one file matching ``path_glob`` once it reaches ``size`` (or at the time-out)."""
    end = time.monotonic() + timeout_s
    got = 0
    while time.monotonic() < end:
        files = list(path_glob())
        got = files[0].stat().st_size if files else 0
        if got >= size:
            return got
        time.sleep(0.05)
    return got


def test_sigkill_leaves_a_log_that_parses_up_to_the_last_flush(tmp_path, frames):
    """SIGKILL after a stream too slow to spill the write buffer: only the periodic flush put the frames on disk."""
    port = free_port()
    proc = start_record(tmp_path, port)
    # 3 frames a second for 3 s: ~0.5 KB in all, far under the file buffer, so nothing
    # but the flusher thread moves them from the process to the OS before the kill
    slow = frames[:9]
    assert sum(8 + len(f) for f in slow) < 1024
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for raw in slow:
            sock.sendto(raw, ("127.0.0.1", port))
            time.sleep(1 / 3)
    want_size = sum(8 + len(f) for f in slow)
    # a condition, not a sleep: the flushed records reach the OS (what a SIGKILL cannot take back)
    on_disk = wait_size(lambda: tmp_path.glob("*.tlog"), want_size)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    proc.stdout.close()
    proc.stderr.close()
    assert on_disk == want_size, f"only {on_disk} of {want_size} bytes reached the file before the kill"
    tlogs = list(tmp_path.glob("*.tlog"))
    assert len(tlogs) == 1
    back = [bytes(m.get_msgbuf()) for _t, m in read_tlog(tlogs[0])]
    assert back == slow  # every frame, nothing garbled, nothing reordered
    assert tlogs[0].stat().st_size == want_size  # whole records only


def test_restart_writes_a_new_file_and_keeps_the_old(tmp_path, frames):
    """A ground station restarted mid-mission records into a new file; the first one is left as it was."""
    from tests.conftest import TlogTail, wait_until

    port = free_port()
    first = start_record(tmp_path, port)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for raw in frames[:200]:
            sock.sendto(raw, ("127.0.0.1", port))
            time.sleep(0.001)
        # stop it once all 200 are on disk (received and flushed), not after a fixed time
        old_tail = TlogTail(next(iter(tmp_path.glob("*.tlog"))))
        wait_until(lambda: len(old_tail.poll()) >= 200, 60.0, "200 frames in the first .tlog")
        first.send_signal(signal.SIGTERM)
        assert first.wait(timeout=30) == 0
        first.stdout.close()
        first.stderr.close()
        (old,) = list(tmp_path.glob("*.tlog"))
        old_bytes = old.read_bytes()
        second = start_record(tmp_path, port)
        for raw in frames[200:300]:
            sock.sendto(raw, ("127.0.0.1", port))
            time.sleep(0.001)
        new_tail = TlogTail(next(p for p in tmp_path.glob("*.tlog") if p != old))
        wait_until(lambda: len(new_tail.poll()) >= 100, 60.0, "100 frames in the second .tlog")
        second.send_signal(signal.SIGTERM)
        assert second.wait(timeout=30) == 0
        second.stdout.close()
        second.stderr.close()
    logs = sorted(tmp_path.glob("*.tlog"))
    assert len(logs) == 2 and old.read_bytes() == old_bytes
    new = [p for p in logs if p != old][0]
    assert [bytes(m.get_msgbuf()) for _t, m in read_tlog(old)] == frames[:200]
    assert [bytes(m.get_msgbuf()) for _t, m in read_tlog(new)] == frames[200:300]
    assert len(list(tmp_path.glob("*.rrd"))) == 2


def test_bad_listen_address_and_busy_port_fail_clearly(tmp_path):
    """A malformed connection string or a port already taken exits 2 with what to do."""
    res = subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", "record", "--listen", "udpin:nowhere",
                          "--out-dir", str(tmp_path)],
                             capture_output=True, text=True, timeout=60, cwd=REPO)
    assert res.returncode == 2 and "bad connection string" in res.stderr and "udpin:127.0.0.1:14550" in res.stderr
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        res = subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", "record",
                              "--listen", f"udpin:127.0.0.1:{port}", "--out-dir", str(tmp_path)],
                             capture_output=True, text=True, timeout=60, cwd=REPO)
    assert res.returncode == 2 and "cannot listen" in res.stderr and "another port" in res.stderr
    assert not list(tmp_path.glob("*.tlog"))  # a failed start leaves no empty recording behind


@pytest.mark.parametrize("display", [None, ":97"])
def test_spawn_without_a_usable_display_fails_clearly(tmp_path, display):
    """`--view spawn` with no display (or one nobody serves) exits 2, points to --view serve, leaves no files."""
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if display:
        env["DISPLAY"] = display
    res = subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", "dashboard", "--view", "spawn", "--listen",
                          f"udpin:127.0.0.1:{free_port()}", "--grpc-port", str(free_port()), "--out-dir",
                          str(tmp_path)], capture_output=True, text=True, timeout=120, cwd=REPO, env=env)
    assert res.returncode == 2, res.stderr
    assert "--view serve" in res.stderr
    assert ("no display" in res.stderr) if display is None else ("viewer exited" in res.stderr)
    assert list(tmp_path.iterdir()) == []


def test_sigkill_loses_at_most_the_last_half_second(tmp_path, frames):
    """SIGKILL mid-stream: every frame sent more than 0.5 s before the kill is in the .tlog, whole and in order."""
    from gcs.recordings.tlog import BLOCK_BYTES, FLUSH_S

    port = free_port()
    proc = start_record(tmp_path, port)
    stream = frames[:400]
    # ~100 frames a second for 4 s: a few KiB, far under one write block, so only the flush
    # deadline can have moved them to the OS before the kill
    assert sum(8 + len(f) for f in stream) < BLOCK_BYTES
    sent_at: list[float] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        t0 = time.monotonic()
        for i, raw in enumerate(stream):
            time.sleep(max(0.0, t0 + i * 0.01 - time.monotonic()))
            sock.sendto(raw, ("127.0.0.1", port))
            sent_at.append(time.monotonic())
    t_kill = time.monotonic()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    proc.stdout.close()
    proc.stderr.close()
    (tlog,) = list(tmp_path.glob("*.tlog"))
    back = [bytes(m.get_msgbuf()) for _t, m in read_tlog(tlog)]
    old = [raw for raw, t in zip(stream, sent_at, strict=True) if t < t_kill - FLUSH_S]
    assert len(old) > 300
    assert back[:len(old)] == old, f"{len(back)} frames on disk; {len(old)} were sent over {FLUSH_S} s before the kill"


def test_fleet_relay_refuses_a_strangers_cage_flood_with_a_few_log_lines(caplog):
    """A flood of 1,000 cage readings from a stranger on a vehicle's cage key relays no setpoint and logs at most
    the limiter's burst of lines, while the real cage sensor's next reading is relayed."""
    import logging

    from pymavlink.dialects.v20 import common as mavlink_dialect

    from cagetrack import messages as mm
    from gcs.recordings.recorder import relay_cage

    class Sent:
        addr: dict = {}

        def __init__(self) -> None:
            self.frames: list = []

        def send(self, msg, sysid, heard_only=True) -> None:
            self.frames.append((msg.get_type(), sysid))

    def reading(sysid: int, compid: int):
        mav = mavlink_dialect.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        msg = mavlink_dialect.MAVLink_local_position_ned_message(1000, 0.0, 0.0, 3.0, 0.0, 0.0, 0.1)
        return mav.decode(bytearray(msg.pack(mav)))

    link = Sent()
    relay = relay_cage(link)
    with caplog.at_level(logging.WARNING, logger="gcs"):
        for _ in range(1000):
            relay(reading(7, 1), 1)
    assert link.frames == []
    assert 1 <= len([r for r in caplog.records if "refused" in r.getMessage()]) <= 5
    relay(reading(mm.CAGE_SYSID, mm.CAGE_COMPID), 1)
    assert link.frames == [("SET_POSITION_TARGET_LOCAL_NED", 1)]
