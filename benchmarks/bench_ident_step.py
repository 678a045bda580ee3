"""Benchmark the control step's cost with the cage-period identification on and off the step.

Flies the 150 s ``at-sea-link`` product mission in process (identification on: CAGE_ID 1),
with 1 and 3 identified frequencies (CAGE_NFREQ), twice each in the same run: the
identification in the step (lag 0, as before issue 13's off-step fit) and deferred to the
worker thread (:data:`vehicle_agent.estimators.cage.IDENT_LAG_S`). Prints the wall time of
one ``StepRunner.step`` (median, p99, max, milliseconds) over the mission and whether the two
traces are equal (they need not be: the deferred result applies ``IDENT_LAG_S`` later).
The steps are paced on the wall clock at the control rate (8 Hz: the mission takes 150 s
per run), as on the vehicle: flown faster than real time, the deferred fit is still running
when its result is due 8 steps later and that step waits for it (``--fast`` shows that).
Asserts nothing about time. Run with::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_ident_step.py [--nfreq 1,3] [--fast]
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time

import numpy as np

import vehicle_agent.context as ctx
from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import load_scenario
from vehicle_agent.estimators.cage import IDENT_LAG_S
from vehicle_agent.step import StepRunner


def step_costs_ms(nfreq: int, lag_s: float, real_time: bool = True) -> tuple[np.ndarray, float]:
    """Per-step wall time (ms) of the mission, shape (steps,), and its RMS tracking error over the last 60 s (m)."""
    sc = load_scenario("at-sea-link")
    sc = dataclasses.replace(sc, params={**sc.params, "CAGE_ID": 1, "CAGE_NFREQ": nfreq})
    costs: list[float] = []
    real_step = StepRunner.step
    start = time.perf_counter()

    def timed(self: StepRunner, *args: object, **kwargs: object) -> object:
        if real_time:  # the next 8 Hz slot
            time.sleep(max(0.0, start + len(costs) * sc.dt_s - time.perf_counter()))
        t0 = time.perf_counter()
        out = real_step(self, *args, **kwargs)  # type: ignore[arg-type]
        costs.append(time.perf_counter() - t0)
        return out

    saved = ctx.IDENT_LAG_S
    StepRunner.step = timed  # type: ignore[method-assign,assignment]
    ctx.IDENT_LAG_S = lag_s
    try:
        tr = run_scenario(sc)
    finally:
        StepRunner.step = real_step  # type: ignore[method-assign]
        ctx.IDENT_LAG_S = saved
    tail = tr.t_s >= tr.t_s[-1] - 60.0
    return 1e3 * np.asarray(costs), float(np.sqrt(np.mean(tr.error_m[tail] ** 2)))


def main() -> None:
    """Print the step-cost table (markdown)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nfreq", default="1,3", help="comma-separated CAGE_NFREQ values")
    ap.add_argument("--fast", action="store_true", help="fly faster than real time (no pacing)")
    a = ap.parse_args()
    print(f"python {platform.python_version()} on {platform.machine()}, numpy {np.__version__};"
          f" {'faster than real time' if a.fast else 'paced at 8 Hz'}")
    print("| CAGE_NFREQ | identification | step median (ms) | p99 (ms) | max (ms) | RMS last 60 s (cm) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for nfreq in (int(n) for n in a.nfreq.split(",")):
        for label, lag in (("in the step", 0.0), (f"worker thread, applied {IDENT_LAG_S:g} s later", IDENT_LAG_S)):
            ms, rms = step_costs_ms(nfreq, lag, not a.fast)
            print(f"| {nfreq} | {label} | {np.median(ms):.2f} | {np.percentile(ms, 99):.2f} | {ms.max():.1f} |"
                  f" {100 * rms:.2f} |", flush=True)


if __name__ == "__main__":
    main()
