"""Benchmark the ground station: how many vehicles at 8 Hz one ground station takes with nothing dropped.

One real ground-station process (``cagetrack gcs record``: UDP socket, decoding, the
``.tlog`` and the Rerun dashboard recording to ``.rrd``) receives the telemetry of N
vehicles, each sending what the protocol sends per 8 Hz step (ATTITUDE, LOCAL_POSITION_NED,
NAMED_VALUE_FLOATs, POSITION_TARGET_LOCAL_NED, a 1 Hz HEARTBEAT, events, and its cage
sensor's LOCAL_POSITION_NED; the frames of the sea-trial run) in real time from a separate
sender process over loopback UDP, the vehicles spread over each 125 ms step as unsynchronised
vehicles are (``--burst``: all at the same instant, the worst case for the socket buffer).
A run counts, per vehicle, the frames sent and the frames the ground station wrote to its
``.tlog``; "nothing dropped" means equal for every vehicle. The ground station's CPU (user +
system, from /proc) is printed as a share of one core, per vehicle and per frame.

By default the fleets of 32, 64, 128 and 253 vehicles (MAVLink's 255 system ids less the
ground station's, 255, and the cage sensor's, 100) are flown, spread and burst, beside
pymavlink's bare decode rate of the same frames measured in the same run (``parse_buffer``
in this process: the floor any Python ground station pays per frame). ``--search`` instead
doubles N until frames are dropped and bisects to the largest N with none dropped.
``--repo DIR`` runs the ground station of another checkout (the figure before a change).
Prints figures; asserts nothing. Run with::

    .venv/bin/python benchmarks/bench_gcs.py [--seconds 10] [--fleets 32,64,128,253] [--view record]
    .venv/bin/python benchmarks/bench_gcs.py --search [--burst] [--max 512]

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

_STEPS: dict[tuple[int, int], list[list[bytes]]] = {}


def steps_of(sysid: int, trace, max_steps: int | None = None) -> list[list[bytes]]:
    """The frames of each 8 Hz step of one vehicle (ending with its cage sensor's frame), the first ``max_steps``."""
    key = (sysid, max_steps or 0)
    if key in _STEPS:  # encoded once per run of the benchmark (pymavlink's encoder is slow)
        return _STEPS[key]
    steps, cur = [], []
    for raw, msg in trace_frames(trace, sysid):
        cur.append(raw)
        if msg.get_srcSystem() == 100:
            steps.append(cur)
            cur = []
            if max_steps is not None and len(steps) >= max_steps:
                break
    _STEPS[key] = steps
    return steps


def run(n: int, seconds: float, view: str, trace, burst: bool = False, repo: Path = REPO) -> dict:
    """One run with ``n`` vehicles for ``seconds`` of real time; returns sent/recorded counts."""
    # vehicles' system ids 1..n, skipping the cage's (100) and ground station's (255): MAVLink's
    # ids 1..255 leave 253 for vehicles
    sysids = [s for s in range(1, 255) if s != 100][:n]
    if len(sysids) < n:
        raise SystemExit(f"{n} vehicles: MAVLink has {len(sysids)} system ids left for vehicles (1..254 but 100)")
    k_steps = int(seconds * 8)
    streams = {s: steps_of(s, trace, k_steps) for s in sysids}
    port = _free_port()
    out = Path(tempfile.mkdtemp(prefix="bench-gcs-"))
    gcs = subprocess.Popen([sys.executable, "-m", "cagetrack.app",
                            "gcs", "record", "--listen", f"udpin:127.0.0.1:{port}",
                            "--out-dir", str(out), "--view", view], cwd=repo, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(repo)))
    assert "recording to" in gcs.stderr.readline()
    sent: Counter = Counter()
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
            "gcs_cpu_share": cpu / wall, "cpu_us_per_frame": cpu / max(1, sum(got.values())) * 1e6,
            "sender_late_steps": late}


def bare_decode_rate(trace, n_frames: int = 20000) -> float:
    """pymavlink's own decode of the benchmark's frames (frames/s): ``parse_buffer`` of each datagram, nothing else."""
    from pymavlink.dialects.v20 import common as mavlink

    frames = [raw for step in steps_of(1, trace, 400) for raw in step]
    frames = (frames * (n_frames // len(frames) + 1))[:n_frames]
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    best = 0.0
    for _ in range(3):  # the best of three: the machine is shared
        t0 = time.perf_counter()
        for raw in frames:
            parser.parse_buffer(raw)
        best = max(best, n_frames / (time.perf_counter() - t0))
    return best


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
    ap.add_argument("--fleets", default="32,64,128,253", help="fleet sizes flown, spread and burst")
    ap.add_argument("--search", action="store_true", help="search the largest fleet with nothing dropped instead")
    ap.add_argument("--max", type=int, default=512, help="largest fleet tried (--search)")
    ap.add_argument("--view", default="record", help="dashboard view of the ground station (record)")
    ap.add_argument("--burst", action="store_true",
                    help="--search only: every vehicle sends its step at the same instant (default: spread)")
    ap.add_argument("--repo", type=Path, default=REPO, help="the checkout whose ground station runs")
    args = ap.parse_args()
    trace = run_scenario("sea-trial")
    bare = bare_decode_rate(trace)
    print(f"python {platform.python_version()}, {os.cpu_count()} cores, {args.seconds:.0f} s per run, "
          f"dashboard view {args.view!r}, ground station from {args.repo}")
    print(f"bare pymavlink decode (parse_buffer, same frames, this run): {bare:,.0f} frames/s "
          f"({1e6 / bare:.1f} us a frame)")
    print(f"{'vehicles':>8} {'sending':>7} {'frames/s':>9} {'sent':>8} {'recorded':>9} {'dropped':>8} "
          f"{'gcs cpu':>8} {'cpu/vehicle':>11} {'us/frame':>8} {'x bare':>6} {'sender late':>11}")
    results = {}

    def one(n: int, burst: bool) -> dict:
        r = run(n, args.seconds, args.view, trace, burst, args.repo)
        results[n] = r
        print(f"{n:>8} {'burst' if burst else 'spread':>7} {r['frames_per_s']:>9.0f} {r['sent']:>8} "
              f"{r['recorded']:>9} {r['dropped']:>8} {r['gcs_cpu_share'] * 100:>7.0f}% "
              f"{r['gcs_cpu_share'] * 100 / n:>10.2f}% {r['cpu_us_per_frame']:>8.1f} "
              f"{r['cpu_us_per_frame'] * bare / 1e6:>6.1f} {r['sender_late_steps']:>11}", flush=True)
        return r

    if not args.search:
        for n in (int(x) for x in args.fleets.split(",")):
            for burst in (False, True):
                one(n, burst)
        print("cpu/vehicle: the ground station's CPU as a share of one core, divided by the fleet; "
              "x bare: its CPU per frame over pymavlink's bare decode of one frame")
        return
    n, good, bad = 1, 0, None
    while n <= args.max:
        if one(n, args.burst)["dropped"] == 0 and one_more_ok(results[n]):
            good = n
            n *= 2
        else:
            bad = n
            break
    if bad is not None:
        lo, hi = good, bad
        while hi - lo > max(1, lo // 8):
            mid = (lo + hi) // 2
            if one(mid, args.burst)["dropped"] == 0 and one_more_ok(results[mid]):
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
