"""Zenoh security benchmark: lockstep speed of the 150 s sea-trial mission through a Zenoh router,
in the clear, over TLS with mutual authentication, and over TLS with the access control of
docs/zenoh-router-tls.json5, side by side in one run.

Four real processes on loopback each run: ``cagetrack router`` and the three MAVLink processes
as its clients (gcs.station.launch.start_system), each with its own role's certificate
(``CAGETRACK_ZENOH_CERTS``, certificates made for the run by cagetrack.certs).

- Lockstep speed: 150 s of mission divided by the sim bridge's wall time from the first step
  to the last (process start-up excluded), median of ``--runs`` runs, the configurations
  interleaved run by run (so a load change on the machine hits all of them alike).
- "tls+acl+log" adds the router's security log (zenoh's access-control trace, every
  decision, read and filtered in the router: cagetrack.zenoh_router.log_security_events),
  the router's default; "tls+acl" is ``cagetrack router --no-security-log``.

Usage: ``.venv/bin/python benchmarks/bench_zenoh_tls.py [--runs 3]``
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cagetrack.certs import CERTS_ENV, make_deployment  # noqa: E402
from gcs.station.launch import free_port, start_system, stop_processes  # noqa: E402

CONFIGS = {  # name -> (router config, endpoint scheme, router options)
    "tcp": (ROOT / "docs" / "zenoh-router.json5", "tcp", ()),
    "tls": (None, "tls", ()),  # written at run time: the TLS config with access control off
    "tls+acl": (ROOT / "docs" / "zenoh-router-tls.json5", "tls", ("--no-security-log",)),
    "tls+acl+log": (ROOT / "docs" / "zenoh-router-tls.json5", "tls", ()),
}


def start_router(config: Path, endpoint: str, port: int, log: Path, opts: tuple[str, ...]) -> subprocess.Popen:
    """``cagetrack router`` with ``config`` on ``endpoint``, returned once it accepts TCP."""
    fh = open(log, "w")
    proc = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "router", "--config", str(config),
                             "--listen", endpoint, *opts], stdout=fh, stderr=fh, stdin=subprocess.DEVNULL, text=True)
    fh.close()
    end = time.monotonic() + 60
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"router exited: {log.read_text()}")
        try:
            socket.create_connection(("127.0.0.1", port), 0.5).close()
            return proc
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"router not listening on {port}")


def lockstep_speed(config: Path, scheme: str, opts: tuple[str, ...], out: Path) -> float:
    """x real time of one lockstep sea-trial run through a router."""
    out.mkdir(parents=True)
    port = free_port()
    endpoint = f"{scheme}/127.0.0.1:{port}"
    router = start_router(config, endpoint, port, out / "router.log", opts)
    try:
        system = start_system(f"zenoh:{endpoint}?listen=0", out, "sea-trial")
        try:
            if system.wait_sim(300.0) != 0:
                raise RuntimeError(f"sim bridge failed, see {system.log_path('sim')}")
        finally:
            system.close()
    finally:
        stop_processes([router])
    m = re.search(r"stepping took ([0-9.]+) s wall", system.log_path("sim").read_text())
    assert m is not None
    if "ACL denied" in (out / "router.log").read_text():
        raise RuntimeError(f"the router denied the mission's own traffic: {out / 'router.log'}")
    return 150.0 / float(m.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        make_deployment(tmp / "certs", ["router", "vehicle", "gcs", "sim"])
        os.environ[CERTS_ENV] = str(tmp / "certs")  # every child finds its role's folder there
        no_acl = tmp / "zenoh-router-tls-no-acl.json5"
        tls_acl = ROOT / "docs" / "zenoh-router-tls.json5"
        no_acl.write_text(tls_acl.read_text().replace("enabled: true,", "enabled: false,", 1))
        configs = {name: (cfg or no_acl, scheme, opts) for name, (cfg, scheme, opts) in CONFIGS.items()}
        speeds: dict[str, list[float]] = {name: [] for name in configs}
        for i in range(args.runs):
            for name, (cfg, scheme, opts) in configs.items():
                speeds[name].append(lockstep_speed(cfg, scheme, opts, tmp / f"{name.replace('+', '-')}-{i}"))
        print(f"lockstep, 150 s sea-trial mission through a zenoh router, median of {args.runs} runs")
        base = statistics.median(speeds["tcp"])
        for name, s in speeds.items():
            med = statistics.median(s)
            print(f"  {name:12s} {med:6.1f} x real time  ({med / base:4.2f} of tcp)   "
                  f"(runs: {', '.join(f'{v:.1f}' for v in s)})")


if __name__ == "__main__":
    main()
