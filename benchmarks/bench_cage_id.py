"""Benchmark the cage's period identification and estimator: what one call costs the agent's step.

Prints median and p95 (milliseconds) of one ``identify_periods`` call (1 and 3 peaks, a
180 s window at 8 Hz) and of one ``CageEstimator`` predict + update; asserts nothing about
time. With ``--convergence`` it also measures, on clean sines at T = 8 ... 60 s (8 Hz,
random phases), how long ``CageIdentifier`` takes to hold the period within 1 % for good
(and, noisy: 0.046 m noise, 30 % loss, within 2 %): the table in
``vehicle_agent/estimators/cage.py``'s docstring. Run with::

    .venv/bin/python benchmarks/bench_cage_id.py [--calls N] [--convergence] [--seeds S]
"""

from __future__ import annotations

import argparse
import math
import platform
import time
from collections.abc import Callable

import numpy as np
import scipy

from cagetrack.cage import JonswapCage
from vehicle_agent.estimators.cage import CageEstimator, CageIdentifier, convergence_time_s, identify_periods

PERIODS_S = (8.0, 12.0, 20.0, 30.0, 45.0, 60.0)


def timed_ms(call: Callable[[], object], calls: int) -> tuple[float, float]:
    """Median and 95th percentile (ms) of ``calls`` calls (after one warm-up)."""
    call()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter_ns()
        call()
        times.append((time.perf_counter_ns() - t0) / 1e6)
    return float(np.median(times)), float(np.percentile(times, 95))


def settle_time_s(period_s: float, seed: int, noise_m: float, loss: float, tol: float) -> float:
    """Time after the first reading from which the identifier's period stays within ``tol``."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0.0, 2.0 * math.pi)
    ident = CageIdentifier()
    last_bad = 0.0
    duration = convergence_time_s(period_s) + 3.0 * period_s + 30.0
    for k in range(int(duration * 8) + 1):
        t = k / 8.0
        if rng.random() >= loss:
            ident.add(3.0 + 0.5 * math.sin(2 * math.pi * t / period_s + phase) + noise_m * rng.standard_normal(), t)
        ident.poll(t)
        p = ident.periods_s
        if p is None or abs(p[0] - period_s) > tol * period_s:
            last_bad = t + 0.125
    return last_bad


def main() -> None:
    """Print the timings (and, with --convergence, the convergence table)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=200, help="timed calls per case")
    ap.add_argument("--convergence", action="store_true", help="also measure the convergence table")
    ap.add_argument("--seeds", type=int, default=20, help="random phases per period (convergence)")
    a = ap.parse_args()
    print(f"python {platform.python_version()} on {platform.machine()}, numpy {np.__version__}, "
          f"scipy {scipy.__version__}")
    t = np.arange(0.0, 180.0, 0.125)
    rng = np.random.default_rng(1)
    sine = 3.0 + 0.5 * np.sin(2 * np.pi * t / 20.0 + 0.3) + 0.046 * rng.standard_normal(t.size)
    sea = JonswapCage(hs_m=0.5, tp_s=15.0, seed=3)
    irregular = np.array([sea.depth_m(x) for x in t]) + 0.046 * rng.standard_normal(t.size)
    for label, y, peaks in (("sine 20 s + noise, 1 peak", sine, 1), ("JONSWAP Tp 15 s, 3 peaks", irregular, 3),
                            ("JONSWAP Tp 15 s, 1 peak", irregular, 1)):
        med, p95 = timed_ms(lambda y=y, peaks=peaks: identify_periods(t, y, peaks), a.calls)
        print(f"identify_periods, 180 s at 8 Hz ({t.size} readings), {label}: median {med:.2f} ms, p95 {p95:.2f} ms")
    for k in (1, 3):
        est = CageEstimator([2 * np.pi / 20.0 * (i + 1) for i in range(k)])
        state = {"t": 0.0}

        def step(est: CageEstimator = est, state: dict[str, float] = state) -> None:
            state["t"] += 0.125
            est.predict_to(state["t"])
            est.update(3.0 + 0.5 * math.sin(state["t"] * 0.314), state["t"] - 0.7)

        for _ in range(100):
            step()
        med, p95 = timed_ms(step, a.calls * 10)
        print(f"CageEstimator ({k} sinusoid(s)) predict_to + update of a 0.7 s old reading: "
              f"median {med * 1e3:.0f} us, p95 {p95 * 1e3:.0f} us")
    ident = CageIdentifier()
    for x, y in zip(t, sine, strict=True):
        ident.add(float(y), float(x))
    ident.identify(180.0)
    med, p95 = timed_ms(lambda: ident.poll(180.5), a.calls * 10)
    print(f"CageIdentifier.poll when not due: median {med * 1e3:.1f} us, p95 {p95 * 1e3:.1f} us")
    if a.convergence:
        print(f"convergence: worst of {a.seeds} random phases, s after the first reading "
              "(clean: within 1 %; noisy 0.046 m + 30 % loss: within 2 %), vs the documented bound")
        for period in PERIODS_S:
            clean = max(settle_time_s(period, s, 0.0, 0.0, 0.01) for s in range(a.seeds))
            noisy = max(settle_time_s(period, 1000 + s, 0.046, 0.3, 0.02) for s in range(a.seeds))
            print(f"  T {period:4.0f} s: clean {clean:6.2f} s, noisy {noisy:6.2f} s, "
                  f"bound {convergence_time_s(period):6.2f} s")


if __name__ == "__main__":
    main()
