"""Benchmark the core: the in-process 150 s missions and one controller update.

The missions run through ``cagetrack.app.simulate.run_scenario`` (the real agent core,
``StepRunner``): the thesis's sea-trial as bundled, the same sea-trial with the product's
controller (``[control] controller = "product"``: the at-sea estimators, cage identification,
predictor and preview law; the thesis-only params ES_ANTIWINDUP / ES_BUMPLESS dropped so it flies
the product's defaults), and the bundled ``at-sea-link``. Each prints CPU time (process time) and
wall time, medians of the runs. Prints figures (medians); asserts nothing about time. Run with::

    .venv/bin/python benchmarks/bench_core.py [--runs N] [--updates M] [--missions-only]
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import statistics
import time

import numpy as np

from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import Scenario, load_scenario
from cagetrack.vehicle import design_model, load_coefficients
from vehicle_agent.controllers.error_space import ErrorSpaceController, design_error_space
from vehicle_agent.controllers.sliding_mode import SlidingModeController


def product_sea_trial() -> Scenario:
    """The bundled sea-trial flown by the product's controller with its own defaults."""
    sc = load_scenario("sea-trial")
    params = {k: v for k, v in sc.params.items() if k not in ("ES_ANTIWINDUP", "ES_BUMPLESS")}
    return dataclasses.replace(sc, name="sea-trial (product)", controller="product", params=params)


def bench_mission(sc: Scenario, runs: int) -> tuple[float, float]:
    """Median CPU time and median wall time (seconds) of ``runs`` in-process runs of ``sc``."""
    run_scenario(sc)  # warm-up: imports, designs, caches
    cpus, walls = [], []
    for _ in range(runs):
        c0, t0 = time.process_time_ns(), time.perf_counter_ns()
        run_scenario(sc)
        walls.append((time.perf_counter_ns() - t0) * 1e-9)
        cpus.append((time.process_time_ns() - c0) * 1e-9)
    return statistics.median(cpus), statistics.median(walls)


def bench_update(update, args_list: list[tuple[float, float, float, float]], repeats: int) -> float:
    """Median over ``repeats`` batches of the per-call cost (microseconds) of ``update``."""
    per_call = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for a in args_list:
            update(*a)
        per_call.append((time.perf_counter_ns() - t0) / len(args_list) / 1e3)
    return statistics.median(per_call)


def main() -> None:
    """Run both benchmarks and print a small table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7, help="mission runs (median taken)")
    ap.add_argument("--updates", type=int, default=2000, help="controller updates per batch")
    ap.add_argument("--repeats", type=int, default=15, help="batches (median taken)")
    ap.add_argument("--missions-only", action="store_true", help="skip the controller updates")
    a = ap.parse_args()

    print(f"python {platform.python_version()} on {platform.machine()}, numpy {np.__version__}")
    for sc in (load_scenario("sea-trial"), product_sea_trial(), load_scenario("at-sea-link")):
        cpu, wall = bench_mission(sc, a.runs)
        print(f"{sc.name} ({sc.controller} controller), {sc.duration_s:.0f} s simulated ({sc.steps} steps), "
              f"median of {a.runs}: CPU {cpu * 1e3:.1f} ms = {sc.duration_s / cpu:.0f}x real time, "
              f"{cpu / sc.steps * 1e6:.1f} us per step (sensors, agent, plant); "
              f"wall {wall * 1e3:.1f} ms = {sc.duration_s / wall:.0f}x")
    if a.missions_only:
        return

    rng = np.random.default_rng(0)
    # Realistic operating points: near 3 m, small pitch, some saturating, none non-finite.
    inputs = [(float(rng.normal(0, 0.02)), float(rng.normal(0, 0.05)), float(3 + rng.normal(0, 0.4)),
               float(3 + 0.5 * np.sin(k / 8 * 2 * np.pi / 20))) for k in range(a.updates)]
    smc = SlidingModeController()
    design = design_error_space(design_model(load_coefficients("aries")), 20.0, "tracking")
    es = ErrorSpaceController(design)
    es_aw = ErrorSpaceController(design, anti_windup=True)
    for name, fn in (("SlidingModeController.update", smc.update),
                     ("ErrorSpaceController.update", es.update),
                     ("ErrorSpaceController.update (anti-windup)", es_aw.update)):
        fn(*inputs[0])
        us = bench_update(fn, inputs, a.repeats)
        print(f"{name}: median {us:.2f} us per call ({a.repeats} batches of {a.updates}); "
              f"headroom at 8 Hz: {1e6 / us / 8:.0f}x")


if __name__ == "__main__":
    main()
