"""A Zenoh router in our own image, and a two-client probe that proves it routes.

Where a container registry is reachable, Zenoh's own router image (``eclipse/zenoh``, the
``zenohd`` daemon) does this job. Where none is (this project's CI), a zenoh-python session
opened in *router* mode routes just the same: clients in client mode connect only to a
router, so two clients that reach each other do so through it.

The router itself is :func:`cagetrack.link.run_router` (``cagetrack router``); this module
adds the client configs and the echo probe (``python -m cagetrack.zenoh_router serve|ask``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import sys
import threading
import time
from collections.abc import Sequence

import zenoh

from cagetrack.errors import CagetrackError

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
PROBE_KEY = "cagetrack/probe/echo"

#: zenoh's log filter for the router's security events: the TLS listener's accepted and
#: refused handshakes (debug) and the access-control decisions (trace: zenoh logs a denial
#: at no higher level; the allowed ones are dropped here, see :func:`_security_line`).
SECURITY_LOG_FILTER = "warn,zenoh_link_tls=debug,zenoh::net::routing::interceptor::access_control=trace"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_LEVEL = re.compile(r"\b(TRACE|DEBUG|INFO|WARN|ERROR)\b")
seclog = logging.getLogger("cagetrack.router.security")


_TARGET = re.compile(r"\b(zenoh[\w:]*): (.*)$")
_DECISION = re.compile(r"^(?:Using cached result: )?(\w+)(?: on (\S+))? is (un)?authorized to (.+) on (\S+)$")
_CN = re.compile(r"CertCommonName\(([^)]*)\)")
_HINT = ". Hint: increase the system open file limit."  # zenoh's hint on every failed accept: wrong here


def _security_line(line: str, names: dict[str, str]) -> tuple[int, str, str] | None:
    """(log level, rate-limit key, text) of a zenoh log line worth reporting, or None.

    zenoh's access control traces two kinds of decisions: the permissions it computes for a
    client and key expression when one is declared (``<zid> on <subject> is unauthorized to
    Put (ingress) on <key>``: what the client may not do there, DEBUG, for the ingress put and
    subscribe; the rest follows from them), and each message it checks against them (``Using
    cached result: <zid> is unauthorized to ...``, and the subscriber declarations it withholds:
    a message dropped, WARNING). ``names`` maps
    client ids to their certificate's common name, learnt from the former. Also reported:
    clients that match no ACL subject, refused TLS connections (the TLS listener's warnings),
    accepted ones (INFO) and anything else zenoh logs at WARN or above. Allowed decisions: dropped.
    """
    line = _ANSI.sub("", line).strip()
    lv = _LEVEL.search(line)
    tm = _TARGET.search(line)
    if lv is None or tm is None:
        return None
    target, text = tm.group(1), tm.group(2).replace(_HINT, "")
    level = lv.group(1)
    d = _DECISION.match(text)
    if d is not None:
        zid, subject, denied, action, key_expr = d.groups()
        if subject is not None and (cn := _CN.search(subject)):
            names[zid] = cn.group(1)
        who = f"{names.get(zid, '?')} ({zid})"
        if not denied:
            return None
        if text.startswith("Using cached result") or action == "Declare Subscriber (egress)":
            # a message dropped; "Declare Subscriber (egress)": a subscriber withheld from a
            # client, whose publisher on that key is then told of nobody to send to
            return logging.WARNING, f"{zid} {action} {key_expr}", f"ACL denied: {who} {action} on {key_expr}"
        if action in ("Put (ingress)", "Declare/Undeclare Subscriber (ingress)"):
            return logging.DEBUG, text, f"ACL: {who} may not {action.split(' (')[0].lower()} on {key_expr}"
        return None
    if "did not match any configured ACL subject" in text:
        return logging.WARNING, text, f"ACL: {text}"
    if target.startswith("zenoh_link_tls") and "handshake eof" in text:
        return logging.DEBUG, "tls eof", f"TLS: {text} (closed before any handshake: a port probe, a health check)"
    if target.startswith("zenoh_link_tls") and level in ("WARN", "ERROR"):
        return logging.WARNING, "tls " + text, f"TLS connection refused: {text}"
    if "Accepted TLS connection" in text:
        return logging.INFO, text, f"TLS: {text}"
    if level in ("WARN", "ERROR"):
        return logging.WARNING, text, f"zenoh: {text}"
    return None


def log_security_events(period_s: float = 1.0) -> None:
    """Report the router's refused TLS connections and ACL denials through :data:`seclog`.

    zenoh writes its log to the process's stdout (file descriptor 1); this points that
    descriptor at a pipe read by a thread that keeps what :func:`_security_line` keeps, at
    most once per ``period_s`` per kind (the count of the suppressed in the next line), and
    gives Python's ``sys.stdout`` the original descriptor back. Call once, before the session opens.
    """
    read_fd, write_fd = os.pipe()
    sys.stdout.flush()
    original = os.dup(1)
    os.dup2(write_fd, 1)
    os.close(write_fd)
    sys.stdout = os.fdopen(original, "w", buffering=1)
    last: dict[str, float] = {}
    suppressed: dict[str, int] = {}
    names: dict[str, str] = {}

    def reader() -> None:
        with os.fdopen(read_fd, "r", errors="replace") as fh:
            for line in fh:
                got = _security_line(line, names)
                if got is None:
                    continue
                level, k, text = got
                now = time.monotonic()
                if now - last.get(k, -float("inf")) < period_s:
                    suppressed[k] = suppressed.get(k, 0) + 1
                    continue
                last[k] = now
                more = suppressed.pop(k, 0)
                seclog.log(level, "%s%s", text, f" ({more} more since)" if more else "")

    threading.Thread(target=reader, name="zenoh-log", daemon=True).start()
    zenoh.init_log_from_env_or(SECURITY_LOG_FILTER)


def _config(mode: str, *, listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Config:
    """A zenoh config with explicit endpoints and multicast scouting off.

    Raises
    ------
    CagetrackError
        An endpoint zenoh does not accept (e.g. ``tcp/host`` without a port).
    """
    cfg = zenoh.Config()
    try:
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        if listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    except Exception as exc:  # zenoh raises its own ZError for bad values
        raise CagetrackError(f"bad zenoh endpoint in {list(listen) + list(connect)}: {exc}") from exc
    return cfg


def router_config(listen: Sequence[str]) -> zenoh.Config:
    """Config of a session in router mode listening on ``listen`` (e.g. ``tcp/0.0.0.0:7447``)."""
    if not listen:
        raise CagetrackError("a router needs at least one listen endpoint")
    return _config("router", listen=listen)


def client_config(connect: Sequence[str]) -> zenoh.Config:
    """Config of a session in client mode that talks only through the routers in ``connect``."""
    if not connect:
        raise CagetrackError("a client needs at least one router endpoint to connect to")
    return _config("client", connect=connect)


def open_client(connect: Sequence[str], timeout_s: float = 30.0) -> zenoh.Session:
    """Open a client session, retrying while the router is not up yet (containers start in any order).

    Raises
    ------
    CagetrackError
        No router answered at ``connect`` within ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(client_config(connect))
        except CagetrackError:
            raise
        except Exception as exc:  # zenoh's ZError: no router reachable (yet)
            if time.monotonic() >= deadline:
                raise CagetrackError(f"no zenoh router at {', '.join(connect)} within {timeout_s:.0f} s: "
                                     f"{exc}") from exc
            time.sleep(0.5)


def serve_echo(connect: Sequence[str], count: int = 1, timeout_s: float = 60.0,
               key: str = PROBE_KEY) -> int:
    """Answer ``count`` queries on ``key`` with their own payload, as a client of a router.

    Returns the number of queries answered before ``timeout_s`` ran out.
    """
    answered = threading.Semaphore(0)
    deadline = time.monotonic() + timeout_s
    with open_client(connect, timeout_s) as session:
        zid = str(session.info.zid())

        def on_query(query: zenoh.Query) -> None:
            payload = query.payload.to_string() if query.payload is not None else ""
            query.reply(key, json.dumps({"echo": payload, "server": zid}))
            answered.release()

        with session.declare_queryable(key, on_query):
            print(f"echo server {zid} ready on {key} via {', '.join(connect)}", flush=True)
            done = 0
            while done < count and answered.acquire(timeout=max(0.0, deadline - time.monotonic())):
                done += 1
            # Let the last reply leave before the session closes.
            time.sleep(0.5)
    return done


def ask_echo(connect: Sequence[str], message: str, timeout_s: float = 30.0,
             key: str = PROBE_KEY) -> dict[str, str]:
    """Query ``key`` through a router until an echo server answers; return its reply.

    Raises
    ------
    CagetrackError
        No answer within ``timeout_s``, or a session that reached the server directly
        (a peer link) instead of through a router.
    """
    deadline = time.monotonic() + timeout_s
    with open_client(connect, timeout_s) as session:
        while time.monotonic() < deadline:
            for reply in session.get(key, payload=message, timeout=2.0):
                if reply.ok is None:
                    continue
                answer: dict[str, str] = json.loads(reply.ok.payload.to_string())
                routers = session.info.routers_zid()
                peers = session.info.peers_zid()
                if not routers or peers:
                    raise CagetrackError(f"not routed: routers {routers}, direct peers {peers}")
                answer["router"] = str(routers[0])
                return answer
            time.sleep(0.5)
    raise CagetrackError(f"no echo on {key} through {', '.join(connect)} within {timeout_s:.0f} s")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m cagetrack.zenoh_router {router|serve|ask} ...``."""
    ap = argparse.ArgumentParser(prog="python -m cagetrack.zenoh_router", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("router", help="run a router")
    r.add_argument("--listen", action="append", help=f"endpoint to listen on (default {DEFAULT_LISTEN})")
    for name in ("serve", "ask"):
        p = sub.add_parser(name, help=f"probe: {name} an echo through a router")
        p.add_argument("--connect", action="append", required=True, help="router endpoint")
        p.add_argument("--timeout", type=float, default=60.0, help="seconds")
    sub.choices["serve"].add_argument("--count", type=int, default=1)
    sub.choices["ask"].add_argument("--message", default="ping")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "router":
            from cagetrack.link import run_router
            from cagetrack.node import StopFlag

            stop = StopFlag()
            stop.install()
            run_router(tuple(args.listen or [DEFAULT_LISTEN]), None, stop)
            print("zenoh router stopped", flush=True)
        elif args.cmd == "serve":
            done = serve_echo(args.connect, args.count, args.timeout)
            print(f"answered {done} of {args.count}", flush=True)
            return 0 if done == args.count else 1
        else:
            answer = ask_echo(args.connect, args.message, args.timeout)
            ok = answer.get("echo") == args.message
            print(json.dumps(answer), flush=True)
            return 0 if ok else 1
    except CagetrackError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
