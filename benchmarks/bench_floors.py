"""Benchmark what bounds issue 14's in-process and product-batch targets: the library calls a product mission makes.

Item 3 asks 10,000x real time for a 150 s mission with the product's controller: 15 ms of CPU a mission. Item 4 asks
10,000 product missions in 10 s on this machine's cores: 2 ms of CPU a mission on two. This prints, for product
missions flown in process (``run_scenario``, the real agent core), what the mission spends in the calls the project
makes to its libraries, each counted and timed where it is made:

- the cage identification's fits (``identify_periods``, on the identifier's worker thread: that thread's CPU time),
  and inside them scipy's ``least_squares``;
- the product's designs (``design_product``: python-control's and scipy's Riccati and Sylvester solves), with the
  design caches emptied before each mission, so each mission pays for its own;
- and, as the floor no rewrite of our own code can go under, scipy's ``least_squares`` with the fit's own options on
  a trivial 4-parameter problem started at its solution, and one ``design_product`` of the bundled vehicle.

The mission's whole CPU time (``time.process_time``, every thread) is printed beside them; the thesis's
controller's sea-trial too: the agent core's own per-step Python with the smallest law. Prints figures (medians);
asserts nothing about time. Run with::

    .venv/bin/python benchmarks/bench_floors.py [--table-runs N] [--repeats R]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

# As the project's packages set it on import (cagetrack._threads), before numpy and scipy load here: with two
# OpenBLAS threads, one spins after scipy's calls, and the process's CPU time doubles while the mission's does not.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy  # noqa: E402
from bench_core import bench_mission, product_sea_trial  # noqa: E402  (this folder is the script's: on sys.path)
from scipy.optimize import least_squares  # noqa: E402

import vehicle_agent.context as context  # noqa: E402
import vehicle_agent.estimators.cage as cage  # noqa: E402
from cagetrack.app.montecarlo import load_table, mission_scenario  # noqa: E402
from cagetrack.app.simulate import run_scenario  # noqa: E402
from cagetrack.scenario import Scenario, load_scenario  # noqa: E402
from cagetrack.vehicle import load_coefficients  # noqa: E402
from vehicle_agent.controllers.product import ProductWeights, design_product  # noqa: E402

#: Item 3's budget: a 150 s mission at 10,000x real time (s of CPU).
ITEM3_BUDGET_S = 150.0 / 10_000
#: Item 4's budget for the product: 10,000 missions in 10 s on two cores (s of CPU a mission).
ITEM4_BUDGET_S = 10.0 * 2 / 10_000


@dataclasses.dataclass
class Tally:
    """Calls and CPU seconds of one wrapped function."""

    calls: int = 0
    cpu_s: float = 0.0


def _timed(fn: Callable[..., Any], tally: Tally) -> Callable[..., Any]:
    """``fn`` counting its calls and its calling thread's CPU time into ``tally``."""
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.thread_time()
        try:
            return fn(*args, **kwargs)
        finally:
            tally.cpu_s += time.thread_time() - t0
            tally.calls += 1
    return wrapper


def fly_counted(sc: Scenario) -> dict[str, float]:
    """Fly ``sc`` once with the fits, scipy's fit and the designs counted; the design caches emptied first."""
    fits, lsq, designs = Tally(), Tally(), Tally()
    saved = cage.identify_periods, cage.least_squares, context.design_product
    cage.identify_periods = _timed(saved[0], fits)  # the worker looks it up at run time
    cage.least_squares = _timed(saved[1], lsq)
    context.design_product = _timed(saved[2], designs)
    for cached in (context.product_design, context.feedforward_bank):
        cached.cache_clear()
    try:
        c0 = time.process_time()
        run_scenario(sc)
        cpu = time.process_time() - c0
    finally:
        cage.identify_periods, cage.least_squares, context.design_product = saved
    return {"cpu_s": cpu, "steps": sc.steps, "fits": fits.calls, "fit_s": fits.cpu_s, "lsq_s": lsq.cpu_s,
            "designs": designs.calls, "design_s": designs.cpu_s}


def lsq_floor_s(repeats: int) -> tuple[float, int]:
    """Median CPU seconds of scipy's ``least_squares`` with the fit's options on a trivial 4-parameter problem
    started at its solution (the fewest evaluations scipy makes), and that count of evaluations."""
    target = np.array([0.1, 0.9, 1.1, 0.5])
    jac = np.eye(4)
    lo, hi = np.array([-np.inf, -np.inf, -np.inf, 0.1]), np.array([np.inf, np.inf, np.inf, 1.0])
    times, nfev = [], 0
    for _ in range(repeats):
        t0 = time.process_time_ns()
        fit = least_squares(lambda p: p - target, target.copy(), jac=lambda p: jac, bounds=(lo, hi), method="trf",
                            x_scale="jac", max_nfev=cage.MAX_FIT_EVALUATIONS, tr_solver="exact")
        times.append((time.process_time_ns() - t0) * 1e-9)
        nfev = int(fit.nfev)
    return statistics.median(times), nfev


def design_floor_s(repeats: int) -> float:
    """Median CPU seconds of one ``design_product`` of the bundled vehicle for a 20 s cage (the defaults' weights)."""
    coeffs = load_coefficients()
    times = []
    for i in range(repeats):
        t0 = time.process_time_ns()
        design_product(coeffs, (2.0 * math.pi / (20.0 + 0.01 * i),), context.CONTROL_DT_S, ProductWeights())
        times.append((time.process_time_ns() - t0) * 1e-9)
    return statistics.median(times)


def main() -> None:
    """Fly the missions counted and print the table and the floors against the two budgets."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table-runs", type=int, default=4, help="missions of the bundled sea-state table flown too")
    ap.add_argument("--repeats", type=int, default=200, help="calls of the floors' measurements (median taken)")
    a = ap.parse_args()
    print(f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}")

    thesis = load_scenario("sea-trial")
    thesis_s, _ = bench_mission(thesis, 5)  # median CPU of 5 after a warm-up

    missions: list[Scenario] = [product_sea_trial(), load_scenario("at-sea-link")]
    table = load_table()
    with tempfile.TemporaryDirectory(prefix="bench-floors-") as tmp:
        for i in range(a.table_runs):
            _, sc = mission_scenario(table, 1, i, Path(tmp) / str(i))
            missions.append(dataclasses.replace(sc, name=f"sea-states run {i}", controller="product"))
        fly_counted(missions[0])  # warm-up: imports, first-call caches
        print(f"\n{'product mission':<22} {'steps':>5} {'CPU':>8} {'fits':>4} {'fits CPU':>9} {'of it lsq':>9} "
              f"{'designs':>7} {'designs CPU':>11} {'per mission: fits + designs':>27}")
        rows = []
        for sc in missions:
            r = fly_counted(sc)
            rows.append(r)
            lib = r["fit_s"] + r["design_s"]
            print(f"{sc.name:<22} {r['steps']:>5} {r['cpu_s'] * 1e3:>6.0f} ms {r['fits']:>4} "
                  f"{r['fit_s'] * 1e3:>6.0f} ms {r['lsq_s'] * 1e3:>6.0f} ms {r['designs']:>7} "
                  f"{r['design_s'] * 1e3:>8.0f} ms {lib * 1e3:>24.0f} ms")
    (lsq_s, lsq_nfev), design_s = lsq_floor_s(a.repeats), design_floor_s(max(5, a.repeats // 20))
    per_150 = [r for r in rows if r["steps"] == 1200]
    fits_150 = statistics.median(r["fits"] for r in per_150) if per_150 else float("nan")
    fits_all = statistics.median(r["fits"] / r["steps"] for r in rows) * 1200
    evaluations = f"{lsq_nfev} evaluation" + ("" if lsq_nfev == 1 else "s")
    print(f"\nscipy least_squares (the fit's options) on a trivial 4-parameter problem started at its "
          f"solution ({evaluations}): {lsq_s * 1e6:.0f} us a call (median of {a.repeats}): scipy's own "
          f"cost, whatever our model costs")
    print(f"design_product of the bundled vehicle, one period: {design_s * 1e3:.1f} ms a design")
    print(f"thesis's controller, sea-trial ({thesis.steps:,} steps), median of 5: CPU {thesis_s * 1e3:.1f} ms = "
          f"{thesis_s / thesis.steps * 1e6:.1f} us a step: the agent core's Python with the smallest law")
    print(f"\nbudget, item 3 (10,000x, one 150 s mission): {ITEM3_BUDGET_S * 1e3:.1f} ms of CPU a mission")
    print(f"budget, item 4 (10,000 product missions in 10 s on 2 cores): {ITEM4_BUDGET_S * 1e3:.1f} ms a mission")
    floor = fits_150 * lsq_s
    print(f"floor of the fits alone, {fits_150:.0f} fits a 150 s mission (every mission flown here: a median of "
          f"{fits_all:.0f} fits per 1,200 steps) x scipy's {lsq_s * 1e6:.0f} us: {floor * 1e3:.1f} ms a mission = "
          f"{floor / ITEM3_BUDGET_S:.1f}x item 3's budget, {floor / ITEM4_BUDGET_S:.0f}x item 4's")
    print(f"floor of the agent core with the thesis's law: {thesis_s * 1e3:.1f} ms a mission = "
          f"{thesis_s / ITEM3_BUDGET_S:.1f}x item 3's budget")


if __name__ == "__main__":
    main()
