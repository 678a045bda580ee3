"""Benchmark the product law on irregular (JONSWAP) cages: RMS error as % of the cage's heave std.

For each sea state (Tp, Hs) and seed, a mission scenario (the vehicle at the cage's mean depth, handoff
at 40 s) is flown in process (:func:`cagetrack.app.simulate.run_scenario`) for ``--duration`` s with the
product's defaults (the AR cage preview, PRV_ENABLE), with the preview off (PRV_ENABLE 0: the Francis
feedforward on the internal model's single identified frequency), the same with the feedforward bank
(FF_BANK 1) and with the thesis's controller; the oracle (:func:`cagetrack.oracle.fly_oracle`,
perfect knowledge of the cage) with 0 and 3 s preview. Judged after ``--from`` s; the median over the
seeds is printed (staying still: 100 %). Asserts nothing. Run with::

    .venv/bin/python benchmarks/bench_waves.py [--seeds 5] [--tp 12 15 20 25] [--hs 0.3 0.5 1.0]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np

from cagetrack.app.simulate import run_scenario
from cagetrack.cage import JonswapCage
from cagetrack.oracle import fly_oracle
from cagetrack.scenario import Scenario

MEAN_M = 3.0

#: The flown variants: (column title, controller, parameters on top).
VARIANTS: tuple[tuple[str, str, dict[str, float]], ...] = (
    ("product", "product", {}),
    ("PRV_ENABLE 0", "product", {"PRV_ENABLE": 0}),
    ("PRV 0, FF_BANK 1", "product", {"PRV_ENABLE": 0, "FF_BANK": 1}),
    ("thesis", "thesis", {}),
)


def mission(tp_s: float, hs_m: float, seed: int, duration_s: float, controller: str = "product",
            params: dict[str, float] | None = None) -> Scenario:
    """ARIES (truth = design), no noise, the vehicle at the cage's mean depth (handoff at 40 s)."""
    return Scenario(name=f"waves-Tp{tp_s:g}-Hs{hs_m:g}-s{seed}", path=None, duration_s=duration_s,
                    initial_depth_m=MEAN_M, cage=JonswapCage(MEAN_M, hs_m, tp_s, seed=seed),
                    controller=controller, params=dict(params or {}))


def percent(t_s: np.ndarray, depth_m: np.ndarray, cage_m: np.ndarray, from_s: float) -> float:
    """RMS of depth - cage after ``from_s`` as % of the cage's std there."""
    m = np.asarray(t_s) >= from_s
    cage = np.asarray(cage_m)[m]
    return float(100.0 * np.sqrt(np.mean((np.asarray(depth_m)[m] - cage) ** 2)) / np.std(cage))


def main() -> None:
    """Print one row per sea state: median % over the seeds per variant and the oracle's."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds 1..N per sea state")
    ap.add_argument("--tp", type=float, nargs="+", default=[12.0, 15.0, 20.0, 25.0], help="peak periods (s)")
    ap.add_argument("--hs", type=float, nargs="+", default=[0.3, 0.5, 1.0], help="significant wave heights (m)")
    ap.add_argument("--duration", type=float, default=250.0, help="mission length (s)")
    ap.add_argument("--from", dest="from_s", type=float, default=120.0, help="judged from this time (s)")
    ap.add_argument("--previews", type=float, nargs="+", default=[0.0, 3.0], help="oracle previews (s)")
    a = ap.parse_args()
    print(f"python {platform.python_version()} on {platform.machine()}, numpy {np.__version__}")
    print(f"RMS error after {a.from_s:g} s of {a.duration:g} s as % of the cage's heave std, median over seeds "
          f"1..{a.seeds}")
    titles = [v[0] for v in VARIANTS] + [f"oracle {p:g} s" for p in a.previews]
    header = f"{'Tp s':>5} {'Hs m':>5} | " + " | ".join(f"{t:>12}" for t in titles)
    print(header)
    print("-" * len(header))
    ms: list[float] = []
    for tp in a.tp:
        for hs in a.hs:
            cells = []
            for _, controller, params in VARIANTS:
                pct = []
                for seed in range(1, a.seeds + 1):
                    t0 = time.perf_counter()
                    tr = run_scenario(mission(tp, hs, seed, a.duration, controller, params))
                    ms.append((time.perf_counter() - t0) * 1e3)
                    pct.append(percent(tr.t_s, tr.depth_m, tr.cage_m, a.from_s))
                cells.append(statistics.median(pct))
            for p in a.previews:
                pct = []
                for seed in range(1, a.seeds + 1):
                    run = fly_oracle(mission(tp, hs, seed, a.duration), p, window_s=a.duration - a.from_s)
                    pct.append(percent(run.t_s, run.depth_m, run.cage_m, a.from_s))
                cells.append(statistics.median(pct))
            print(f"{tp:5g} {hs:5g} | " + " | ".join(f"{c:12.1f}" for c in cells), flush=True)
    print(f"median {statistics.median(ms):.0f} ms per {a.duration:g} s mission in process ({len(ms)} missions)")


if __name__ == "__main__":
    main()
