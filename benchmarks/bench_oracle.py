"""Benchmark the oracle (:func:`cagetrack.oracle.fly_oracle`): how well perfect knowledge tracks a JONSWAP cage.

For each sea state (Tp, Hs) and seed, the oracle flies the ARIES truth from the cage's mean
depth for ``--duration`` s and its RMS error over the last ``--window`` s is printed as a
percentage of the cage's heave standard deviation over that window (staying still: 100 %),
for each preview; then the median wall time of one oracle mission (the weight ladder
included, gains cached as in a Monte Carlo on one truth). Asserts nothing about time. Run with::

    .venv/bin/python benchmarks/bench_oracle.py [--seeds 5] [--previews 0 1 3 5]

The issue's figures (a preview LQ on the ARIES model, 3 s preview): about 1 % at Tp 20 s,
Hs 0.5 m; 5 to 12 % at Tp 15 s; about 26 % at Tp 12 s; 32 to 110 % without preview.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from cagetrack.cage import JonswapCage
from cagetrack.oracle import R_PLANES_LADDER, fly_constrained, fly_oracle, heave_std_m
from cagetrack.scenario import Scenario
from cagetrack.vehicle import load_coefficients, save_coefficients

MEAN_M = 3.0


def mission(tp_s: float, hs_m: float, seed: int, duration_s: float) -> Scenario:
    """ARIES (truth = design), no lag, no bias, starting at rest at the cage's mean depth."""
    return Scenario(name=f"oracle-Tp{tp_s:g}-Hs{hs_m:g}-s{seed}", path=None, duration_s=duration_s,
                    initial_depth_m=MEAN_M, cage=JonswapCage(MEAN_M, hs_m, tp_s, seed=seed))


def main() -> None:
    """Print one row per sea state: min..median..max over the seeds, per preview."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds 1..N per sea state")
    ap.add_argument("--previews", type=float, nargs="+", default=[0.0, 1.0, 3.0, 5.0], help="preview (s)")
    ap.add_argument("--tp", type=float, nargs="+", default=[12.0, 15.0, 20.0], help="peak periods (s)")
    ap.add_argument("--hs", type=float, nargs="+", default=[0.3, 0.5], help="significant wave heights (m)")
    ap.add_argument("--duration", type=float, default=180.0, help="mission length (s)")
    ap.add_argument("--window", type=float, default=60.0, help="judged final window (s)")
    ap.add_argument("--r-planes", type=float, default=None, help="fly this one planes weight (default: the ladder)")
    ap.add_argument("--mpc", type=int, default=1,
                    help="seeds per sea state for the constrained (QP) check, 3 s preview, 5 s horizon; 0: none")
    a = ap.parse_args()
    print(f"python {platform.python_version()} on {platform.machine()}, numpy {np.__version__}")
    weight = (f"planes weight {a.r_planes:g} per rad^2" if a.r_planes is not None else
              f"planes weight picked per mission from {len(R_PLANES_LADDER)} "
              f"({R_PLANES_LADDER[0]:g}..{R_PLANES_LADDER[-1]:g} per rad^2)")
    print(f"oracle: clipped preview LQ, {weight}, depth 1 per m^2; "
          f"RMS over the last {a.window:g} s as % of the cage's heave std; min / median / max over "
          f"seeds 1..{a.seeds}")
    header = f"{'Tp s':>5} {'Hs m':>5} {'std cm':>6} | " + " | ".join(f"{f'preview {p:g} s':^17}" for p in a.previews)
    print(header)
    print("-" * len(header))
    ms: list[float] = []
    for tp in a.tp:
        for hs in a.hs:
            cells = []
            stds = []
            for p in a.previews:
                pct = []
                for seed in range(1, a.seeds + 1):
                    sc = mission(tp, hs, seed, a.duration)
                    t0 = time.perf_counter()
                    run = fly_oracle(sc, p, r_planes=a.r_planes, window_s=a.window)
                    ms.append((time.perf_counter() - t0) * 1e3)
                    std = heave_std_m(run, a.window)
                    stds.append(std)
                    pct.append(100.0 * run.rms_m(a.window) / std)
                cells.append(f"{min(pct):5.1f} {statistics.median(pct):5.1f} {max(pct):5.1f}")
            print(f"{tp:5g} {hs:5g} {100 * statistics.median(stds):6.1f} | " + " | ".join(f"{c:^17}" for c in cells))
    flown = 1 if a.r_planes is not None else len(R_PLANES_LADDER)
    print(f"median {statistics.median(ms):.1f} ms per oracle mission ({a.duration:g} s, {flown} "
          f"weight(s) flown; gains cached; {len(ms)} missions)")
    fresh = []
    for k in range(3):  # a Monte Carlo draws a new truth per mission: nothing cached
        sc = mission(15.0, 0.5, 1, a.duration)
        sc.truth = str(_perturbed_truth(k))
        t0 = time.perf_counter()
        fly_oracle(sc, 3.0, r_planes=a.r_planes, window_s=a.window)
        fresh.append((time.perf_counter() - t0) * 1e3)
    print(f"median {statistics.median(fresh):.1f} ms per oracle mission on a new truth (gains designed)")
    if a.mpc:
        print(f"constrained check (box-constrained QP each step, scipy lsq_linear BVLS), 3 s preview, 5 s horizon, "
              f"seeds 1..{a.mpc}: % of heave std, clipped LQ vs QP at the weight the ladder picked")
        for tp in a.tp:
            for hs in a.hs:
                for seed in range(1, a.mpc + 1):
                    sc = mission(tp, hs, seed, a.duration)
                    lq = fly_oracle(sc, 3.0, r_planes=a.r_planes, window_s=a.window)
                    std = heave_std_m(lq, a.window)
                    t0 = time.perf_counter()
                    qp = fly_constrained(sc, 3.0, horizon_s=5.0, r_planes=lq.r_planes)
                    s_qp = time.perf_counter() - t0
                    print(f"  Tp {tp:g} s Hs {hs:g} m seed {seed}: r {lq.r_planes:.3g}: clipped "
                          f"{100 * lq.rms_m(a.window) / std:.2f} %, QP {100 * qp.rms_m(a.window) / std:.2f} % "
                          f"({s_qp:.1f} s)")


def _perturbed_truth(k: int) -> Path:
    """A truth file 5 % + k off ARIES in every damping term (a fresh design for the oracle)."""
    c = load_coefficients("aries")
    f = 1.05 + 0.01 * k
    c = c.replace(name=f"aries-x{f:g}", Zw=c.Zw * f, Mq=c.Mq * f, Zq=c.Zq * f, Mw=c.Mw * f)
    path = Path(tempfile.gettempdir()) / f"bench-oracle-truth-{k}.toml"
    save_coefficients(c, path)
    return path


if __name__ == "__main__":
    main()
