"""The operator's commands over Zenoh: two vehicles, a recording ground station and a command beside it."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections import Counter

import pytest

from gcs.recordings.tlog import read_tlog
from gcs.station.launch import free_port, stop_processes
from tests.conftest import REPO, TlogTail, wait_until
from tests.gcs.dashboard.test_dashboard import rrd_rows


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cagetrack.app", *args], cwd=REPO, text=True, **kw)


@pytest.mark.timeout(240)
def test_two_vehicles_over_zenoh_record_status_and_mode(tmp_path):
    """`gcs record` listens on Zenoh; two vehicles connect; `gcs status`/`gcs mode` run beside it as clients."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    rec = _cli("gcs", "record", "--listen", f"zenoh:{ep}", "--out-dir", str(tmp_path), stdout=subprocess.PIPE,
               stderr=subprocess.PIPE)
    procs = []
    try:
        assert "recording to" in rec.stderr.readline()
        for sysid in ("1", "2"):
            procs.append(_cli("agent", "--link", f"zenoh:{ep}", "--realtime", "--sysid", sysid, "--scenario",
                              "sea-trial", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            procs.append(_cli("sim-bridge", "sea-trial", "--link", f"zenoh:{ep}", "--realtime", "--sysid", sysid,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        client = f"zenoh:{ep}?listen=0"
        status = None
        deadline = time.monotonic() + 120  # retries until both are listed; only a guard against a hang
        while time.monotonic() < deadline:
            status = subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", "status", "--listen", client,
                                     "--seconds", "2"], capture_output=True, text=True, timeout=60, cwd=REPO)
            rows = [ln for ln in status.stdout.splitlines() if ln.startswith("│")]
            if len(rows) == 2:
                break
        assert status is not None and status.returncode == 0, status.stderr if status else ""
        assert [r.split("│")[1].strip() for r in rows] == ["1", "2"]
        mode = subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", "mode", "depth_hold", "--vehicle", "2",
                               "--listen", client], capture_output=True, text=True, timeout=60, cwd=REPO)
        assert mode.returncode == 0 and "accepted" in mode.stdout, mode.stderr
        # stop recording once vehicle 2's new mode and 2 s of each vehicle's telemetry are on disk
        tail = TlogTail(next(iter(tmp_path.glob("*.tlog"))))
        wait_until(lambda: tail.poll() and any(m.custom_mode == 2 for m in tail.of("HEARTBEAT", 2))
                   and all(len(tail.of("ATTITUDE", s)) > 16 for s in (1, 2)), 120.0,
                   "vehicle 2's ALT_HOLD heartbeat and 17 ATTITUDE of each vehicle in the .tlog")
    finally:
        rec.send_signal(signal.SIGTERM)
        rec.communicate(timeout=60)
        stop_processes(procs, grace_s=10.0)
    assert rec.returncode == 0
    (tlog,) = list(tmp_path.glob("*.tlog"))
    msgs = [m for _t, m in read_tlog(tlog)]
    srcs = Counter(m.get_srcSystem() for m in msgs)
    assert srcs[1] > 50 and srcs[2] > 50
    # vehicle 2's mode change is in the recording: its heartbeat goes from MISSION (3) to ALT_HOLD (2)
    modes2 = [m.custom_mode for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2]
    assert modes2[-1] == 2 and 3 in modes2
    rows = rrd_rows(tlog.with_suffix(".rrd"))
    assert rows["/vehicles/1/depth/vehicle"] > 16 and rows["/vehicles/2/depth/vehicle"] > 16
