"""Link benchmark: lockstep speed of the 150 s sea-trial mission over UDP and Zenoh, and the
setpoint-to-planes latency in real time.

Three real processes on loopback each run (gcs.station.launch.start_system).

- Lockstep speed: 150 s of mission divided by the sim bridge's wall time from the first
  step to the last (process start-up excluded), median of ``--runs`` runs.
- Latency (real time, ``--rt-seconds`` of the mission): for each step, the wall time from
  the sim bridge sending the cage sensor reading (and the HIL sensor step) to the arrival
  of the planes command computed with it. The cage reading travels sim -> gcs -> vehicle
  as a setpoint, the planes vehicle -> sim; both ends are the sim bridge's clock.

Usage: ``.venv/bin/python benchmarks/bench_link.py [--runs 3] [--rt-seconds 30]``
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cagetrack.scenario import find_scenario  # noqa: E402
from gcs.station.demo import read_trace  # noqa: E402
from gcs.station.launch import start_system, transport_string  # noqa: E402


def lockstep_speed(kind: str, out: Path) -> float:
    """x real time of one lockstep sea-trial run."""
    system = start_system(transport_string(kind), out, "sea-trial")
    try:
        if system.wait_sim(300.0) != 0:
            raise RuntimeError(f"sim bridge failed, see {system.log_path('sim')}")
    finally:
        system.close()
    m = re.search(r"stepping took ([0-9.]+) s wall", system.log_path("sim").read_text())
    assert m is not None
    return 150.0 / float(m.group(1))


def short_scenario(seconds: float, tmp: Path) -> Path:
    """The sea-trial scenario cut to ``seconds`` (a copy; the shipped file is untouched)."""
    text = find_scenario("sea-trial").read_text()
    doc = tomllib.loads(text)
    assert "duration_s" in doc["scenario"]
    path = tmp / "sea-trial-short.toml"
    path.write_text(re.sub(r"duration_s = [0-9.]+", f"duration_s = {seconds}", text))
    return path


def realtime_latency(kind: str, scenario: Path, out: Path) -> tuple[float, float, int, int]:
    """(median, p99) setpoint-to-planes latency in seconds, late steps, steps."""
    system = start_system(transport_string(kind), out, str(scenario), realtime=True)
    try:
        if system.wait_sim(600.0) != 0:
            raise RuntimeError(f"sim bridge failed, see {system.log_path('sim')}")
    finally:
        system.close()
    tr = read_trace(system.trace_path)
    lat = tr["sp_to_planes_s"]
    lat = lat[np.isfinite(lat)]
    return float(np.median(lat)), float(np.percentile(lat, 99)), int(tr["late"].sum()), int(tr["t_s"].size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rt-seconds", type=float, default=30.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        print(f"lockstep, 150 s sea-trial mission, median of {args.runs} runs")
        for kind in ("udp", "zenoh"):
            speeds = [lockstep_speed(kind, tmp / f"{kind}-{i}") for i in range(args.runs)]
            print(f"  {kind:5s}  {statistics.median(speeds):6.1f} x real time   "
                  f"(runs: {', '.join(f'{s:.1f}' for s in speeds)})")
        sc = short_scenario(args.rt_seconds, tmp)
        print(f"real time, {args.rt_seconds:g} s of the mission: cage reading sent -> planes back at the sim")
        for kind in ("udp", "zenoh"):
            med, p99, late, n = realtime_latency(kind, sc, tmp / f"rt-{kind}")
            print(f"  {kind:5s}  median {med * 1e3:6.2f} ms   p99 {p99 * 1e3:6.2f} ms   "
                  f"late steps {late}/{n}")


if __name__ == "__main__":
    main()
