"""Benchmark the ground station: how many vehicles at 8 Hz one ground station takes with nothing dropped.

One real ground-station process (``cagetrack gcs record``: UDP socket, decoding, the
``.tlog`` and the Rerun dashboard recording to ``.rrd``) receives the telemetry of N
vehicles, each sending what the protocol sends per 8 Hz step (ATTITUDE, LOCAL_POSITION_NED,
NAMED_VALUE_FLOATs, POSITION_TARGET_LOCAL_NED, a 1 Hz HEARTBEAT, events, and its cage
sensor's LOCAL_POSITION_NED; the frames of the sea-trial run) in real time from a separate
sender process over loopback UDP, the vehicles spread over each 125 ms step as unsynchronised
vehicles are (``--burst``: all at the same instant, the worst case for the socket buffer).
A run counts, per vehicle, the frames sent and the frames the ground station wrote to its
``.tlog``; "nothing dropped" means equal for every vehicle.
N doubles until frames are dropped; the figure is the largest N with none dropped (and the
first N that drops, bisected). Prints figures; asserts nothing. Run with::

    .venv/bin/python benchmarks/bench_gcs.py [--seconds 10] [--max 512] [--view record] [--burst]

The sender is synthetic (recorded frames, not N vehicle agents and sim bridges: those would
measure the 2-core machine, not the ground station). Cage frames are attributed to a vehicle
only with one vehicle (the cage sensor carries no vehicle id on a shared port), but they
are all written to the ``.tlog`` and counted.
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from cagetrack.app.simulate import run_scenario  # noqa: E402
from gcs.recordings.tlog import read_tlog  # noqa: E402
from tests.gcs.trace_frames import trace_frames  # noqa: E402


def steps_of(sysid: int, trace) -> list[list[bytes]]:
    """The frames of each 8 Hz step of one vehicle (ending with its cage sensor's frame)."""
    steps, cur = [], []
    for raw, msg in trace_frames(trace, sysid):
        cur.append(raw)
        if msg.get_srcSystem() == 100:
            steps.append(cur)
            cur = []
    return steps


def run(n: int, seconds: float, view: str, trace, burst: bool = False) -> dict:
    """One run with ``n`` vehicles for ``seconds`` of real time; returns sent/recorded counts."""
    port = _free_port()
    out = Path(tempfile.mkdtemp(prefix="bench-gcs-"))
    gcs = subprocess.Popen([sys.executable, "-m", "cagetrack.app",
                            "gcs", "record", "--listen", f"udpin:127.0.0.1:{port}",
                            "--out-dir", str(out), "--view", view], cwd=REPO, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    assert "recording to" in gcs.stderr.readline()
    # vehicles' system ids 1..n, skipping the cage's (100) and ground station's (255)
    sysids = [s for s in range(1, n + 200) if s not in (100, 255)][:n]
    streams = {s: steps_of(s, trace) for s in sysids}
    sent: Counter = Counter()
    k_steps = int(seconds * 8)
    late = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        t0 = time.monotonic()
        cpu0 = _cpu_s(gcs.pid)
        for k in range(k_steps):
            for i, s in enumerate(sysids):
                if not burst:  # vehicles are not in phase: vehicle i sends at i/n of the step
                    time.sleep(max(0.0, t0 + (k + i / n) * 0.125 - time.monotonic()))
                for raw in streams[s][k % len(streams[s])]:
                    sock.sendto(raw, ("127.0.0.1", port))
                    sent[s] += 1
            wait = t0 + (k + 1) * 0.125 - time.monotonic()
            if wait < 0:
                late += 1
            time.sleep(max(0.0, wait))
        wall = time.monotonic() - t0
    time.sleep(1.5)  # let the ground station drain its socket and flush
    cpu = _cpu_s(gcs.pid) - cpu0
    gcs.send_signal(signal.SIGTERM)
    gcs.wait(timeout=120)
    (tlog,) = list(out.glob("*.tlog"))
    got: Counter = Counter()
    for _t, m in read_tlog(tlog):
        got[m.get_srcSystem()] += 1
    cage_sent = k_steps * len(sysids)  # one cage-sensor frame (srcSystem 100) per vehicle and step
    vehicle_sent = {s: sent[s] - k_steps for s in sysids}
    dropped_vehicle = sum(max(0, vehicle_sent[s] - got[s]) for s in sysids)
    dropped_cage = max(0, cage_sent - got[100])
    for p in out.iterdir():
        p.unlink()
    out.rmdir()
    return {"n": n, "sent": sum(sent.values()), "recorded": sum(got.values()),
            "dropped": dropped_vehicle + dropped_cage, "frames_per_s": sum(sent.values()) / wall,
            "gcs_cpu_share": cpu / wall, "sender_late_steps": late}


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="real time per run")
    ap.add_argument("--max", type=int, default=512, help="largest fleet tried")
    ap.add_argument("--view", default="record", help="dashboard view of the ground station (record)")
    ap.add_argument("--burst", action="store_true",
                    help="every vehicle sends its step at the same instant (worst case; default: spread over the step)")
    args = ap.parse_args()
    trace = run_scenario("sea-trial")
    print(f"python {platform.python_version()}, {os.cpu_count()} cores, {args.seconds:.0f} s per run, "
          f"dashboard view {args.view!r}, vehicles {'in phase (burst)' if args.burst else 'spread over the step'}")
    print(f"{'vehicles':>8} {'frames/s':>9} {'sent':>8} {'recorded':>9} {'dropped':>8} {'gcs cpu':>8} "
          f"{'sender late':>11}")
    results = {}

    def one(n: int) -> dict:
        r = run(n, args.seconds, args.view, trace, args.burst)
        results[n] = r
        print(f"{n:>8} {r['frames_per_s']:>9.0f} {r['sent']:>8} {r['recorded']:>9} {r['dropped']:>8} "
              f"{r['gcs_cpu_share'] * 100:>7.0f}% {r['sender_late_steps']:>11}", flush=True)
        return r

    n, good, bad = 1, 0, None
    while n <= args.max:
        if one(n)["dropped"] == 0 and one_more_ok(results[n]):
            good = n
            n *= 2
        else:
            bad = n
            break
    if bad is not None:
        lo, hi = good, bad
        while hi - lo > max(1, lo // 8):
            mid = (lo + hi) // 2
            if one(mid)["dropped"] == 0 and one_more_ok(results[mid]):
                lo = mid
            else:
                hi = mid
        good, bad = lo, hi
    print(f"largest fleet at 8 Hz with nothing dropped: {good} vehicles"
          + (f" (drops from {bad})" if bad is not None else f" (not reached the limit at {args.max})"))


def one_more_ok(r: dict) -> bool:
    """A run only counts as keeping up if the sender kept 8 Hz too (else the offered load was lower)."""
    return r["sender_late_steps"] <= max(1, r["n"] // 100)


if __name__ == "__main__":
    main()
