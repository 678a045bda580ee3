"""Mission files (QGC WPL 110) and the ground station's upload with timeouts and retries."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack.errors import CagetrackError
from cagetrack.mission import MISSION_DIR
from cagetrack.mission import read_wpl as load_mission_file
from gcs.recordings.tlog import read_tlog
from gcs.station.launch import free_port
from gcs.station.node import GcsNode

ROOT = Path(__file__).resolve().parents[3]
MISSION = MISSION_DIR / "sea-trial.waypoints"


def test_example_mission_is_the_sea_trial():
    """The shipped example dives to 3 m for 40 s, tracks the cage, then surfaces."""
    items = load_mission_file(MISSION)
    assert [(i.kind, i.duration_s, i.depth_m) for i in items] == [
        ("hold_depth", 40.0, 3.0), ("track_cage", 110.0, 0.0), ("surface", math.inf, 0.0)]


def test_cli_checks_a_bundled_mission_by_name(tmp_path):
    """`cagetrack gcs mission sea-trial`, run outside the repo, prints the bundled mission's three items."""
    res = subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", "mission", "sea-trial"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "0: hold_depth duration 40 s depth 3 m" in res.stdout and "2: surface" in res.stdout


@pytest.mark.parametrize("text, why", [
    ("0 1 1 19 40 0 0 0 0 0 3 1\n", "QGC WPL 110"),
    ("QGC WPL 110\n0 1 1 16 0 0 0 0 0 0 3 1\n", "mission command 16 not supported"),
    ("QGC WPL 110\n0 1 1 19 40 0 0\n", "expected 12 columns"),
    ("QGC WPL 110\n0 1 1 19 nan 0 0 0 0 0 3 1\n", "finite"),
])
def test_bad_mission_files_are_refused(tmp_path, text, why):
    """A wrong header, an unsupported command, a short line or a NaN duration is refused."""
    p = tmp_path / "m.waypoints"
    p.write_text(text)
    with pytest.raises(CagetrackError, match=why):
        load_mission_file(p)
    with pytest.raises(CagetrackError, match="not found"):
        load_mission_file(tmp_path / "missing.waypoints")


@pytest.mark.timeout(120)
def test_gcs_upload_resends_until_the_vehicle_answers(tmp_path):
    """The gcs resends MISSION_COUNT when unanswered, each after its time-out on its own clock, then completes."""
    port, cage = free_port(), free_port()
    tlog = tmp_path / "upload.tlog"  # the gcs's own record of what it sent, stamped with its clock
    gcs = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "gcs", "run", "--tlog", str(tlog),
                            "--ground", f"udpin:127.0.0.1:{port}", "--cage", f"udpin:127.0.0.1:{cage}"],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                           text=True, cwd=ROOT)
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    try:
        def recv(kind, timeout_s=15.0):  # only a guard against a hang
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                vehicle.mav.heartbeat_send(12, 3, 1, 3, 4)  # a vehicle the gcs can answer
                m = vehicle.recv_match(type=kind, blocking=True, timeout=0.2)
                if m is not None:
                    return m
            return None

        assert recv("HEARTBEAT", 30) is not None
        gcs.stdin.write(f"upload {MISSION}\n")
        gcs.stdin.flush()
        first = recv("MISSION_COUNT")
        assert first is not None and first.count == 3
        again = recv("MISSION_COUNT")  # not answered: resent after its timeout
        assert again is not None and again.count == 3
        for seq in range(3):
            vehicle.mav.mission_request_int_send(255, 190, seq)
            # Under load a resend of an earlier item may still be in flight: the protocol
            # allows duplicates, so wait for the item asked for.
            item = recv("MISSION_ITEM_INT")
            while item is not None and item.seq < seq:
                item = recv("MISSION_ITEM_INT")
            assert item is not None and item.seq == seq
        vehicle.mav.mission_ack_send(255, 190, 0)
        gcs.stdin.write("quit\n")
        gcs.stdin.flush()
        out, _ = gcs.communicate(timeout=60)
        assert '"event": "mission_upload", ' in out and '"result": "accepted"' in out
        assert gcs.returncode == 0
        # resent, at most MISSION_RETRIES times, each no sooner than the time-out on the sender's clock
        sent = [t for t, m in read_tlog(tlog) if m.get_type() == "MISSION_COUNT"]
        assert 2 <= len(sent) <= 1 + GcsNode.MISSION_RETRIES
        assert min(np.diff(sent)) >= GcsNode.MISSION_TIMEOUT_S - 1e-3, np.diff(sent)
    finally:
        vehicle.close()
        if gcs.poll() is None:
            gcs.kill()
            gcs.wait()
