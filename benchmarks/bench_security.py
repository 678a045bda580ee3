"""Security benchmark: lockstep speed with and without TLS and with and without MAVLink 2 signing, side by side.

The 150 s sea-trial mission in lockstep, three real processes on loopback (plus ``cagetrack router`` for the
Zenoh rows), in five configurations:

- ``udp``: UDP, in the clear, unsigned (the baseline of the UDP rows);
- ``udp+signed``: UDP, every link signed and verified (a key made for the run, as ``demo --signing``);
- ``router``: Zenoh through a router on TCP, no access control (the baseline of the router rows);
- ``router tls+acl``: the router on TLS with mutual authentication and the access control of
  docs/zenoh-router-tls.json5, its security log on (the router's default);
- ``router tls+acl+signed``: the same, MAVLink 2 signing on top.

Speed: the 1200 steps divided by the sim bridge's wall time from the first step to the last (start-up
excluded); median of ``--runs`` runs. The configurations are interleaved run by run, in an order rotated
each run (a shared machine's load drifts; no configuration always runs first). The runs come from
bench_signing.py and bench_zenoh_tls.py (same helpers, same figures).

Usage: ``.venv/bin/python benchmarks/bench_security.py [--runs 5]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_signing import STEPS, fly, stepping_wall_s  # noqa: E402  (benchmarks/, the script's folder)
from bench_zenoh_tls import prepare, router_run  # noqa: E402

from gcs.station.launch import transport_string  # noqa: E402

#: one run of a configuration: its output folder -> the wall seconds of its stepping
Run = Callable[[Path], float]


def configurations(tmp: Path) -> dict[str, tuple[str, Run]]:
    """name -> (the row it is compared with, its run): certificates and router configurations made in ``tmp``."""
    routers = prepare(tmp)
    tcp, tls_acl = routers["tcp"], routers["tls+acl+log"]
    return {
        "udp": ("udp", lambda out: stepping_wall_s(fly(transport_string("udp"), out, False))),
        "udp+signed": ("udp", lambda out: stepping_wall_s(fly(transport_string("udp"), out, True))),
        "router": ("router", lambda out: router_run(*tcp, out)),
        "router tls+acl": ("router", lambda out: router_run(*tls_acl, out)),
        "router tls+acl+signed": ("router", lambda out: router_run(*tls_acl, out, signed=True)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        configs = configurations(tmp)
        names = list(configs)
        speeds: dict[str, list[float]] = {name: [] for name in names}
        for i in range(args.runs):
            for j in range(len(names)):
                name = names[(i + j) % len(names)]
                out = tmp / f"{name.replace(' ', '-').replace('+', '-')}-{i}"
                speeds[name].append(STEPS / configs[name][1](out))
            print(f"run {i + 1}/{args.runs}: " + ", ".join(f"{n} {speeds[n][-1]:.0f}" for n in names),
                  file=sys.stderr, flush=True)
    print(f"lockstep, 150 s sea-trial mission ({STEPS} steps), steps/s, median of {args.runs} interleaved runs "
          f"(load {os.getloadavg()[0]:.1f})")
    print(f"  {'configuration':<22} {'steps/s':>8} {'vs plain':>9}   runs")
    for name in names:
        med, base = statistics.median(speeds[name]), statistics.median(speeds[configs[name][0]])
        print(f"  {name:<22} {med:8.1f} {med / base:9.2f}   {', '.join(f'{v:.0f}' for v in speeds[name])}")


if __name__ == "__main__":
    main()
