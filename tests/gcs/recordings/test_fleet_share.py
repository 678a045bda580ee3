"""Two ground stations share one fleet through a Zenoh router, each recording its half by key expression."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from cagetrack.app.simulate import run_scenario
from cagetrack.link import ZenohSession, key
from gcs.recordings.tlog import read_tlog
from gcs.station.launch import free_port, stop_processes
from tests.conftest import REPO, wait_until
from tests.gcs.trace_frames import trace_frames
from tests.protocol.conftest import accepts_tcp

CONFIG = REPO / "docs" / "zenoh-router.json5"


def _record(port: int, out, vehicles: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "gcs", "record",
                             "--listen", f"zenoh:tcp/127.0.0.1:{port}?listen=0", "--vehicles", vehicles,
                             "--out-dir", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            cwd=REPO)
    line = proc.stderr.readline()
    assert "recording to" in line, line + proc.stderr.read()
    return proc


def _sources(out) -> dict[int, list[bytes]]:
    """The frames of the one .tlog in ``out``, per source system."""
    (tlog,) = list(out.glob("*.tlog"))
    got: dict[int, list[bytes]] = {}
    for _t, m in read_tlog(tlog):
        got.setdefault(m.get_srcSystem(), []).append(bytes(m.get_msgbuf()))
    return got


@pytest.mark.timeout(240)
def test_two_recorders_each_take_their_half_of_the_fleet(tmp_path):
    """Vehicles 1-2 reach only the first recorder and 3-4 only the second, every frame of each, none twice."""
    port = free_port()
    router = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "router", "--config", str(CONFIG),
                               "--listen", f"tcp/127.0.0.1:{port}"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    procs = [router]
    zs = None
    try:
        wait_until(lambda: router.poll() is not None or accepts_tcp(port), 60.0, "the router to listen")
        assert router.poll() is None, router.stderr.read()
        (tmp_path / "a").mkdir()
        (tmp_path / "b").mkdir()
        procs.append(_record(port, tmp_path / "a", "1-2"))
        procs.append(_record(port, tmp_path / "b", "3-4"))
        zs = ZenohSession.get((f"tcp/127.0.0.1:{port}",), False)
        pubs = {s: zs.session.declare_publisher(key(s, "veh2gcs")) for s in (1, 2, 3, 4)}
        trace = run_scenario("sea-trial")
        frames = {s: [raw for raw, m in trace_frames(trace, s) if m.get_srcSystem() == s][:200] for s in pubs}
        # the first frame of each vehicle again and again until its recorder has it: the
        # subscriptions have then reached the router (a sample before that goes nowhere)
        owner = {1: "a", 2: "a", 3: "b", 4: "b"}

        def all_heard() -> bool:
            for s, p in pubs.items():
                p.put(frames[s][0])
            time.sleep(0.2)
            try:
                got = {d: _sources(tmp_path / d) for d in ("a", "b")}
            except ValueError:  # no .tlog yet
                return False
            return all(s in got[owner[s]] for s in pubs)

        wait_until(all_heard, 60.0, "every recorder to hear its vehicles")
        for k in range(1, 200):
            for s, p in pubs.items():
                p.put(frames[s][k])
            time.sleep(0.002)
        wait_until(lambda: all(len(_sources(tmp_path / owner[s]).get(s, [])) >= 199 for s in pubs), 60.0,
                   "every frame in its recorder's .tlog")
        codes = stop_processes(procs[1:], 30.0)
        assert codes == [0, 0]
        for d, mine, theirs in (("a", (1, 2), (3, 4)), ("b", (3, 4), (1, 2))):
            got = _sources(tmp_path / d)
            for s in mine:
                assert got[s][-199:] == frames[s][1:], f"recorder {d}, vehicle {s}"
            assert not any(s in got for s in theirs), f"recorder {d} heard another station's vehicles"
    finally:
        if zs is not None:
            zs.release()
        stop_processes(procs, 10.0)
