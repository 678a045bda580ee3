"""Benchmark what a PARAM_SET costs the agent's loop: ``VehicleCore.set_param`` of a design parameter vs another.

A burst of PARAM_SETs is handled between control steps, so each one's cost is what a step
can wait for. Prints medians (microseconds); asserts nothing about time. Run with::

    .venv/bin/python benchmarks/bench_redesign.py [--sets N] [--repeats R]

It uses only ``VehicleCore.set_param``, so the same script measures an older tree too
(``PYTHONPATH=/path/to/that/tree``).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np

from vehicle_agent.core import VehicleCore


def per_set_us(core: VehicleCore, name: str, value: Callable[[int], float], sets: int, repeats: int) -> float:
    """Median over ``repeats`` batches of the per-call cost (microseconds) of ``set_param(name, value(k))``."""
    batches = []
    k = 0
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(sets):
            core.set_param(name, value(k))
            k += 1
        batches.append((time.perf_counter_ns() - t0) / sets / 1e3)
    return statistics.median(batches)


def main() -> None:
    """Print one line per kind of PARAM_SET."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=50, help="PARAM_SETs per batch")
    ap.add_argument("--repeats", type=int, default=15, help="batches (median taken)")
    a = ap.parse_args()
    print(f"python {platform.python_version()} on {platform.machine()}, numpy {np.__version__}")
    core = VehicleCore()
    cases = (
        ("HANDOFF_S (no controller built from it), 30 <-> 40", "HANDOFF_S", lambda k: 30.0 + 10 * (k % 2)),
        ("CAGE_PERIOD_S, the value it has (20 s) again", "CAGE_PERIOD_S", lambda k: 20.0),
        ("CAGE_PERIOD_S (design), 20 <-> 25 s: designs seen before", "CAGE_PERIOD_S",
         lambda k: 20.0 + 5 * (k % 2)),
        ("CAGE_PERIOD_S (design), a new period each time: one pole placement", "CAGE_PERIOD_S",
         lambda k: 30.0 + 1e-3 * k),
        ("SMC_GAIN (sliding mode only), 1.2801 <-> 0.4994", "SMC_GAIN", lambda k: (1.2801, 0.4994)[k % 2]),
    )
    for label, name, value in cases:
        core.set_param(name, value(0))  # warm-up
        us = per_set_us(core, name, value, a.sets, a.repeats)
        print(f"set_param {label}: median {us:.1f} us per PARAM_SET ({a.repeats} batches of {a.sets}); "
              f"{125e3 / us:.0f} fit in one 8 Hz step")


if __name__ == "__main__":
    main()
