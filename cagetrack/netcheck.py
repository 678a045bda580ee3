"""Network isolation check for the containerized missions: who can reach whom.

``python -m cagetrack.netcheck --reach HOST:PORT ... --unknown HOST ... --connected PORT``
exits 0 when every ``--reach`` address accepts a TCP connection, no ``--unknown`` name
resolves and (``--connected``) this network namespace holds an established TCP connection
to a remote PORT, else 1, printing one line per check. ``--connected 7447`` is the health
check of the containers whose Zenoh session must be open (connected to the router) before
the next container starts. In ``docker/compose.split-networks.yaml`` it proves that the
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
        return sorted({str(ai[4][0]) for ai in socket.getaddrinfo(name, None)})
    except OSError:
        return []


def established_to(port: int, tables: Sequence[str] = ("/proc/net/tcp", "/proc/net/tcp6")) -> int:
    """How many established TCP connections in this network namespace go to remote ``port``."""
    n = 0
    for table in tables:
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            # f[2] = remote address:port (hex), f[3] = state (01 = ESTABLISHED)
            if len(f) > 3 and f[3] == "01" and int(f[2].rsplit(":", 1)[1], 16) == port:
                n += 1
    return n


def check(reach: Sequence[str], unknown: Sequence[str], retry_s: float = 10.0,
          connected: Sequence[int] = ()) -> list[str]:
    """Failures of the checks (empty: all held); prints one line per check."""
    failures = []
    for port in connected:
        n = established_to(port)
        print(f"connected to port {port}: {f'ok ({n})' if n else 'FAILED: no established connection'}", flush=True)
        if not n:
            failures.append(f"no established TCP connection to port {port}")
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
    ap.add_argument("--connected", action="append", type=int, default=[],
                    help="remote TCP port this namespace must hold an established connection to")
    ap.add_argument("--retry", type=float, default=10.0, help="keep trying a --reach this long (s)")
    args = ap.parse_args(argv)
    if not args.reach and not args.unknown and not args.connected:
        ap.error("nothing to check: give --reach, --unknown and/or --connected")
    return 1 if check(args.reach, args.unknown, args.retry, args.connected) else 0


if __name__ == "__main__":
    sys.exit(main())
