"""Issue 14 item 4: 10,000 Monte Carlo missions of 150 s with the thesis's controller, batched vs one by one.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_batch.py [--runs 10000] [--loop 100] [--jobs 2] [--repeat 3]

The batch (cagetrack.app.batch.fly_batch) flies ``--runs`` draws of the bundled sea-state table with a perfect
setpoint link (latency and loss 0: what the batch flies) and 150 s missions; the loop flies ``--loop`` of the same
draws one by one through the agent core (cagetrack.app.montecarlo.fly, scenario file written and loaded each, as
``cagetrack montecarlo`` does) and its time is scaled to ``--runs`` (said so in the output). Wall times, median of
``--repeat``; ``--jobs 2`` splits the batch over two processes (spawned), its pool start counted.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from cagetrack.app import montecarlo as mc
from cagetrack.app.batch import fly_batch


def table() -> mc.SeaStateTable:
    t = mc.load_table()
    d = dict(t.dists)
    d["link"] = {k: mc.Dist("constant", (0.0,)) for k in ("setpoint_latency_s", "setpoint_loss")}
    d["mission"] = {**d["mission"], "duration_s": mc.Dist("constant", (150.0,))}
    return dataclasses.replace(t, dists=d)


def _chunk(lo: int, hi: int) -> float:
    t = table()
    b = fly_batch(t, [mc.draw_mission(t, 1, i) for i in range(lo, hi)])
    return float(np.sqrt(np.mean(b.error_m[:, -480:] ** 2)))


def batched(runs: int, jobs: int) -> float:
    t0 = time.perf_counter()
    if jobs == 1:
        _chunk(0, runs)
    else:
        cuts = np.linspace(0, runs, jobs + 1).astype(int)
        with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
            list(pool.map(_chunk, cuts[:-1], cuts[1:]))
    return time.perf_counter() - t0


def loop(n: int) -> float:
    t = table()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(n):
            _, sc = mc.mission_scenario(t, 1, i, Path(tmp))
            mc.fly(sc, "thesis")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--loop", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    per = statistics.median(loop(a.loop) for _ in range(a.repeat)) / a.loop
    print(f"loop: {1e3 * per:.1f} ms a mission (median of {a.repeat} loops of {a.loop}); "
          f"scaled to {a.runs}: {per * a.runs:.1f} s")
    for jobs in sorted({1, a.jobs}):
        wall = statistics.median(batched(a.runs, jobs) for _ in range(a.repeat))
        print(f"batch, {jobs} process(es): {a.runs} missions of 150 s in {wall:.2f} s (median of {a.repeat}); "
              f"{per * a.runs / wall:.0f}x the loop")


if __name__ == "__main__":
    main()
