"""Network isolation check for the containerized missions: who can reach whom.

``python -m cagetrack.netcheck --reach HOST:PORT ... --unknown HOST ...`` exits 0 when every
``--reach`` address accepts a TCP connection and no ``--unknown`` name resolves, else 1,
printing one line per check. In ``docker/compose.split-networks.yaml`` it proves that the
ground station's network knows the Zenoh router but not the sim bridge or the vehicle
(containers on another network have no name, and no route, there).
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from collections.abc import Sequence


def reachable(address: str, timeout_s: float = 2.0, retry_s: float = 10.0) -> str | None:
    """None if ``HOST:PORT`` accepts a TCP connection within ``retry_s``, else the reason."""
    host, _, port = address.rpartition(":")
    end = time.monotonic() + retry_s
    while True:
        try:
            socket.create_connection((host, int(port)), timeout_s).close()
            return None
        except (OSError, ValueError) as exc:
            if time.monotonic() >= end:
                return str(exc)
            time.sleep(0.5)


def resolves(name: str) -> list[str]:
    """The addresses ``name`` resolves to (empty if it does not)."""
    try:
        return sorted({ai[4][0] for ai in socket.getaddrinfo(name, None)})
    except OSError:
        return []


def check(reach: Sequence[str], unknown: Sequence[str], retry_s: float = 10.0) -> list[str]:
    """Failures of the checks (empty: all held); prints one line per check."""
    failures = []
    for addr in reach:
        why = reachable(addr, retry_s=retry_s)
        print(f"reach {addr}: {'ok' if why is None else 'FAILED: ' + why}", flush=True)
        if why is not None:
            failures.append(f"{addr} not reachable: {why}")
    for name in unknown:
        addrs = resolves(name)
        print(f"unknown {name}: {'ok (does not resolve)' if not addrs else 'FAILED: resolves to ' + ', '.join(addrs)}",
              flush=True)
        if addrs:
            failures.append(f"{name} resolves to {', '.join(addrs)}")
    return failures


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cagetrack.netcheck", description=__doc__.splitlines()[0])
    ap.add_argument("--reach", action="append", default=[], help="HOST:PORT that must accept TCP")
    ap.add_argument("--unknown", action="append", default=[], help="host name that must not resolve")
    ap.add_argument("--retry", type=float, default=10.0, help="keep trying a --reach this long (s)")
    args = ap.parse_args(argv)
    if not args.reach and not args.unknown:
        ap.error("nothing to check: give --reach and/or --unknown")
    return 1 if check(args.reach, args.unknown, args.retry) else 0


if __name__ == "__main__":
    sys.exit(main())
