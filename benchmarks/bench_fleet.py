"""Benchmark the fleet demo: the largest fleet this machine flies in real time with no late step.

Each run is ``cagetrack demo --vehicles N --realtime`` as :func:`gcs.station.launch.start_fleet`
starts it: N vehicle agents, each with its own sim bridge, and one ground station (``gcs
record --relay``: the ``.tlog``, the Rerun dashboard, the cage relay for every vehicle), all
real processes over Zenoh on loopback, flying a short copy of the sea-trial scenario on the
wall clock. A step is late when its planes reply missed the sim bridge's deadline (the
trace's ``late`` column, the truth each sim bridge keeps). N grows (1, 2, 3, 4, 6, 8, ...)
until a run has a late step or a vehicle that did not fly every step; the figure is the
largest N before it. Beside it, the same short scenario with one vehicle and ``gcs run`` (the
single-vehicle demo) is the baseline. Prints figures; asserts nothing. Run with::

    .venv/bin/python benchmarks/bench_fleet.py [--seconds 20] [--max 64] [--beyond 3]

On this 2-core machine every vehicle is two Python processes stepping at 8 Hz, so the bound is
the machine's cores (and whatever else runs on them), not the ground station.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from cagetrack.scenario import find_scenario  # noqa: E402
from gcs.station.demo import read_trace  # noqa: E402
from gcs.station.launch import start_fleet, start_system, transport_string  # noqa: E402


def short_scenario(directory: Path, seconds: float) -> Path:
    """The sea-trial scenario cut to ``seconds``."""
    path = directory / "sea-trial-short.toml"
    text = find_scenario("sea-trial").read_text()
    path.write_text(re.sub(r"(?m)^duration_s = .*$", f"duration_s = {seconds}", text))
    return path


def fleet_run(n: int, scenario: Path, seconds: float) -> dict:
    """One real-time run of ``n`` vehicles; steps flown and late steps, summed over the fleet."""
    out = Path(tempfile.mkdtemp(prefix=f"bench-fleet-{n}-"))
    t0 = time.monotonic()
    fleet = start_fleet(n, out, str(scenario), realtime=True)
    try:
        fleet.wait_sims(seconds * 2 + 60.0 + 5.0 * n)
    finally:
        fleet.close()
    wall = time.monotonic() - t0
    steps, late, worst = [], 0, 0.0
    for s in fleet.sysids:
        p = fleet.trace_path(s)
        tr = read_trace(p) if p.exists() else None
        steps.append(0 if tr is None else len(tr))
        if tr is not None and len(tr):
            late += int(tr.late.sum())
            reply = np.asarray(tr["sp_to_planes_s"], dtype=float)
            if np.isfinite(reply).any():
                worst = max(worst, float(np.nanmax(reply)))
    return {"n": n, "min_steps": min(steps), "late": late, "wall_s": wall, "worst_reply_ms": worst * 1e3}


def single_run(scenario: Path, seconds: float) -> dict:
    """The baseline: one vehicle, the single-vehicle demo's three processes (``gcs run``), in real time."""
    out = Path(tempfile.mkdtemp(prefix="bench-fleet-single-"))
    system = start_system(transport_string("zenoh"), out, str(scenario), realtime=True)
    try:
        system.wait_sim(seconds * 2 + 60.0)
    finally:
        system.close()
    tr = read_trace(system.trace_path)
    return {"min_steps": len(tr), "late": int(tr.late.sum())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="scenario length of each run (real time, s)")
    ap.add_argument("--max", type=int, default=64, help="largest fleet tried")
    ap.add_argument("--sizes", default="1,2,3,4,6,8,12,16,24,32,48,64,96,128,192,253",
                    help="fleet sizes flown, in order (e.g. 16,24,32 to resume)")
    ap.add_argument("--beyond", type=int, default=0, help="fly this many larger fleets after the first late step "
                    "(the trend; the figure stays the largest fleet before it)")
    args = ap.parse_args()
    scenario = short_scenario(Path(tempfile.mkdtemp(prefix="bench-fleet-")), args.seconds)
    want = int(round(args.seconds * 8))
    print(f"python {platform.python_version()}, {os.cpu_count()} cores, {args.seconds:g} s runs in real time "
          f"({want} steps a vehicle)")
    b = single_run(scenario, args.seconds)
    print(f"baseline, one vehicle with `gcs run` (the single-vehicle demo): {b['min_steps']} steps, "
          f"{b['late']} late")
    print(f"{'vehicles':>8} {'steps (min)':>11} {'late steps':>10} {'worst reply ms':>14} {'wall s':>7}")
    good, bad, extra = 0, None, args.beyond
    sizes = [int(x) for x in args.sizes.split(",")]
    for n in (s for s in sizes if s <= args.max):
        r = fleet_run(n, scenario, args.seconds)
        print(f"{n:>8} {r['min_steps']:>11} {r['late']:>10} {r['worst_reply_ms']:>14.1f} {r['wall_s']:>7.1f}",
              flush=True)
        ok = r["late"] == 0 and r["min_steps"] >= want - 1
        if bad is None:
            if ok:
                good = n
            else:
                bad = n
        else:
            extra -= 1  # one more of the fleets flown past the first late step, for the trend
        if bad is not None and extra <= 0:
            break
    if good == 0 and bad is not None:
        print(f"no fleet of those flown held real time: a late step or a missed step at {bad} vehicles")
        return
    print(f"largest fleet in real time with no late step: {good} vehicles"
          + (f" (a late step or a missed step at {bad})" if bad is not None else f" (not reached at {args.max})"))


if __name__ == "__main__":
    main()
