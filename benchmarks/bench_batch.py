"""Issue 14 item 4: 10,000 Monte Carlo missions of 150 s with the thesis's controller, batched vs one by one.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_batch.py [--runs 10000] [--loop 100] [--jobs 2] [--repeat 3]
        [--link perfect|bundled] [--profile FILE]

The batch (cagetrack.app.batch.fly_batch) flies ``--runs`` draws of the bundled sea-state table with 150 s missions
and, with ``--link perfect`` (the default, the figures of the first measurements), a perfect setpoint link (latency
and loss 0), with ``--link bundled`` the table's own (latency 0 to 1 s, loss 0 to 30 %); the loop flies ``--loop``
of the same draws one by one through the agent core (cagetrack.app.montecarlo.fly, scenario file written and loaded
each, as ``cagetrack montecarlo`` does) and its time is scaled to ``--runs`` (said so in the output). Wall times,
median of ``--repeat``, and the CPU time of this process and its children beside them; ``--jobs 2`` splits the
batch's chunks over two processes, their start counted: forked (this process runs no other thread), and, as
``cagetrack montecarlo --batch`` gets them (its progress bar is a thread), spawned (each a fresh interpreter
importing the batch, about 2 s). ``--profile FILE``: cProfile of one in-process batch of ``--runs``, the top
functions by own time printed, the stats written to FILE.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import os
import pstats
import statistics
import threading
import time

from cagetrack.app import montecarlo as mc
from cagetrack.app.batch import fly_batch


def table(link: str) -> mc.SeaStateTable:
    """The bundled table with 150 s missions and, for ``link == "perfect"``, no setpoint latency or loss."""
    t = mc.load_table()
    d = dict(t.dists)
    if link == "perfect":
        d["link"] = {k: mc.Dist("constant", (0.0,)) for k in ("setpoint_latency_s", "setpoint_loss")}
    d["mission"] = {**d["mission"], "duration_s": mc.Dist("constant", (150.0,))}
    return dataclasses.replace(t, dists=d)


def batched(t: mc.SeaStateTable, runs: int, jobs: int) -> tuple[float, float]:
    """``run_montecarlo(batch=True)``: draws, arrays, figures (what ``cagetrack montecarlo --batch`` does).
    (wall s, CPU s of this process and its children)."""
    c0, t0 = os.times(), time.perf_counter()
    mc.run_montecarlo(t, runs, 1, jobs, controllers=["thesis"], batch=True)
    wall, c1 = time.perf_counter() - t0, os.times()
    return wall, sum(c1[:4]) - sum(c0[:4])


def arrays_only(t: mc.SeaStateTable, runs: int) -> tuple[float, float]:
    """(drawing ``runs`` missions, flying them with ``fly_batch``) in one process, chunks of BATCH_CHUNK."""
    t0 = time.perf_counter()
    draws = mc.draw_missions(t, 1, 0, runs)
    t1 = time.perf_counter()
    for lo in range(0, runs, mc.BATCH_CHUNK):
        fly_batch(t, draws[lo:lo + mc.BATCH_CHUNK])
    return t1 - t0, time.perf_counter() - t1


def loop(t: mc.SeaStateTable, n: int) -> float:
    """``run_montecarlo`` one by one (draw, scenario file, agent core, figures), thesis's controller."""
    t0 = time.perf_counter()
    mc.run_montecarlo(t, n, 1, 1, controllers=["thesis"])
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--loop", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--link", choices=("perfect", "bundled"), default="perfect",
                    help="the setpoint link: perfect, or the bundled table's latency and loss")
    ap.add_argument("--profile", default=None, help="write a cProfile of one in-process batch here")
    a = ap.parse_args()
    t = table(a.link)
    print(f"load average at the start: {os.getloadavg()[0]:.2f} (2 cores); setpoint link: {a.link}")
    per = statistics.median(loop(t, a.loop) for _ in range(a.repeat)) / a.loop
    print(f"loop (run_montecarlo one by one): {1e3 * per:.1f} ms a mission (median of {a.repeat} loops of {a.loop}); "
          f"scaled to {a.runs}: {per * a.runs:.1f} s")
    draw, fly = (statistics.median(v) for v in zip(*(arrays_only(t, a.runs) for _ in range(a.repeat)), strict=True))
    print(f"of which: drawing {a.runs} missions {draw:.3f} s, flying them as arrays (fly_batch) {fly:.2f} s "
          f"(median of {a.repeat}, one process)")
    for jobs in sorted({1, a.jobs}):
        runs = [batched(t, a.runs, jobs) for _ in range(a.repeat)]
        wall, cpu = statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)
        how = "" if jobs == 1 else ", forked"
        print(f"montecarlo --batch, {jobs} process(es){how}: {a.runs} missions of 150 s in {wall:.2f} s (median of "
              f"{a.repeat}; draws, arrays, figures; CPU {cpu:.2f} s); {per * a.runs / wall:.0f}x the loop")
    if a.jobs > 1:
        stop = threading.Event()
        other = threading.Thread(target=stop.wait)  # a thread, as the CLI's progress bar: the processes are spawned
        other.start()
        try:
            runs = [batched(t, a.runs, a.jobs) for _ in range(a.repeat)]
        finally:
            stop.set()
            other.join()
        wall, cpu = statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)
        print(f"montecarlo --batch, {a.jobs} processes spawned (a thread running, as the CLI's progress bar): "
              f"{a.runs} missions in {wall:.2f} s (median of {a.repeat}; their imports included; CPU {cpu:.2f} s); "
              f"{per * a.runs / wall:.0f}x the loop")
    if a.profile:
        prof = cProfile.Profile()
        prof.enable()
        mc.run_montecarlo(t, a.runs, 1, 1, controllers=["thesis"], batch=True)
        prof.disable()
        prof.dump_stats(a.profile)
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(15)
        print(out.getvalue())


if __name__ == "__main__":
    main()
