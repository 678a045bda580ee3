"""Start the three processes (sim bridge, vehicle agent, ground station) on loopback.

Used by ``cagetrack demo``, the protocol tests and the link benchmark: each process is a
real ``python -m cagetrack.app ...`` child talking over real sockets. :meth:`System.close`
always ends every child (SIGINT, then SIGKILL after a grace period).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from cagetrack.errors import CagetrackError
from cagetrack.node import RT_PRIORITY_DEFAULT, RT_PRIORITY_ENV
from gcs.recordings.tlog import numbered

UDP_SPAN = 13
"""Ports a ``udp:HOST:P`` system takes: the ground link on P .. the control link on P+12."""


def free_port(span: int = 1) -> int:
    """A loopback port p such that p .. p+span-1 were free a moment ago (TCP and UDP)."""
    for _ in range(200):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        if p + span >= 65535:
            continue
        try:
            for q in range(p, p + span):
                for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                    with socket.socket(socket.AF_INET, kind) as t:
                        t.bind(("127.0.0.1", q))
            return p
        except OSError:
            continue
    raise CagetrackError("no free loopback port found")


def free_port_at(port: int, span: int = 1) -> int | None:
    """``port`` if port .. port+span-1 are free on loopback (TCP and UDP), else None."""
    try:
        for q in range(port, port + span):
            for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                with socket.socket(socket.AF_INET, kind) as t:
                    t.bind(("127.0.0.1", q))
    except OSError:
        return None
    return port


def transport_string(kind: str, port: int | None = None) -> str:
    """``udp`` or ``zenoh`` as a connection string on loopback (free ports if ``port`` is None)."""
    if kind == "udp":
        return f"udp:127.0.0.1:{port or free_port(UDP_SPAN)}"
    if kind == "zenoh":
        return f"zenoh:tcp/127.0.0.1:{port or free_port()}"
    raise CagetrackError(f"unknown transport {kind!r}: udp or zenoh")


def _wait_listening(transport: str, gcs: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Return once the ground station's Zenoh listener accepts TCP (the clients fail if they
    connect first); over UDP nothing to wait for but a moment for the binds."""
    from cagetrack.link import parse

    spec = parse(transport, listen_default=True)
    tcp = [e.split("/", 1)[1] for e in spec.endpoints if e.startswith("tcp/")]
    if spec.kind != "zenoh" or not tcp:
        time.sleep(0.3)
        return
    host, _, port = tcp[0].rpartition(":")
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and gcs.poll() is None:
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise CagetrackError(f"the ground station is not listening on {tcp[0]} after {timeout_s:.0f} s "
                         f"(exit code {gcs.poll()}); see its log")


def _ground_faults(scenario: str) -> tuple[str, ...]:
    """``--faults SCENARIO`` when the scenario has ground-link faults (the ground station's end applies them)."""
    from cagetrack.scenario import load_scenario

    try:
        sc = load_scenario(scenario)
    except CagetrackError:
        return ()  # the sim bridge and the agent report a bad scenario
    return ("--faults", scenario) if any(f.link == "ground" for f in sc.faults) else ()


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "cagetrack.app", *args]


@dataclass
class System:
    """The three running children and where their outputs go."""

    transport: str
    out_dir: Path
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    #: the agent's own log (set by :func:`start_system`: vehicle.csv, or vehicle-N.csv if taken)
    vehicle_log_path: Path | None = None

    @property
    def trace_path(self) -> Path:
        return self.out_dir / "trace.csv"

    @property
    def events_path(self) -> Path:
        return self.out_dir / "events.jsonl"

    @property
    def tlog_path(self) -> Path:
        return self.out_dir / "flight.tlog"

    def log_path(self, name: str) -> Path:
        return self.out_dir / f"{name}.log"

    def send(self, line: str) -> None:
        """An operator command to the ground station's stdin."""
        gcs = self.procs["gcs"]
        assert gcs.stdin is not None
        gcs.stdin.write(line + "\n")
        gcs.stdin.flush()

    def events(self) -> list[dict]:
        """The ground station's JSON event lines so far."""
        if not self.events_path.exists():
            return []
        out = []
        for ln in self.events_path.read_text().splitlines():
            try:
                out.append(json.loads(ln))
            except json.JSONDecodeError:
                pass  # a line being written
        return out

    def wait_event(self, pred: Callable[[dict], bool], timeout_s: float, what: str = "an event") -> dict:
        """The first event line for which ``pred`` holds, polled as the ground station writes them.

        ``timeout_s`` only guards against a hang (make it generous: the machine may be loaded); it
        never decides a verdict, so running out, or the ground station exiting first, raises a
        CagetrackError naming ``what`` was awaited instead of returning something a caller could
        mistake for an answer.
        """
        end = time.monotonic() + timeout_s
        while True:
            gone = "gcs" in self.procs and not self.alive("gcs")  # before reading: its last lines are on disk
            for ev in self.events():
                if pred(ev):
                    return ev
            if gone:
                raise CagetrackError(f"the ground station exited ({self.procs['gcs'].returncode}) before {what} "
                                     f"(see {self.events_path}, {self.log_path('gcs')})")
            if time.monotonic() > end:
                raise CagetrackError(f"waited {timeout_s:g} s (a guard against a hang) for {what} "
                                     f"(see {self.events_path}, {self.log_path('gcs')})")
            time.sleep(0.1)

    def wait_sim(self, timeout_s: float) -> int:
        """Wait for the sim bridge to finish the scenario; its exit code."""
        try:
            return self.procs["sim"].wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise CagetrackError(f"sim bridge did not finish within {timeout_s:.0f} s "
                                 f"(see {self.log_path('sim')})") from None

    def alive(self, name: str) -> bool:
        return self.procs[name].poll() is None

    def close(self, grace_s: float = 5.0) -> dict[str, int]:
        """Stop every child still running (SIGINT, then SIGKILL); their exit codes."""
        return dict(zip(self.procs, stop_processes(list(self.procs.values()), grace_s), strict=True))


def stop_processes(procs: list[subprocess.Popen], grace_s: float = 5.0) -> list[int]:
    """SIGINT every process still running, SIGKILL those not out within ``grace_s``, close their pipes.

    Returns the exit codes in the order given.
    """
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    codes = []
    end = time.monotonic() + grace_s
    for p in procs:
        try:
            codes.append(p.wait(timeout=max(0.1, end - time.monotonic())))
        except subprocess.TimeoutExpired:
            p.kill()
            codes.append(p.wait())
        for pipe in (p.stdin, p.stdout, p.stderr):
            if pipe:
                try:
                    pipe.close()
                except OSError:
                    pass
    return codes


def start_system(transport: str, out_dir: Path, scenario: str = "sea-trial", realtime: bool = False,
                 agent_args: tuple[str, ...] = (), sim: bool = True, gcs: bool = True,
                 gcs_args: tuple[str, ...] = (), sim_args: tuple[str, ...] = (),
                 new_session: bool = True) -> System:
    """Start gcs, agent and sim bridge (in that order) on ``transport``.

    ``new_session`` puts each child in its own session so a test's Ctrl-C does not reach
    them (the demo passes False: one Ctrl-C stops all of them at once).

    ``realtime``: the children get ``CAGETRACK_RT_PRIORITY`` (unless already set; 0 turns it off), so the ground
    station's Zenoh threads run at real-time priority as the agent's and the sim bridge's loops do
    (:func:`cagetrack.node.realtime_scheduling`); the sim bridge starts stepping once it hears the vehicle.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    system = System(transport, out_dir)
    rt = ("--realtime",) if realtime else ()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if realtime:  # the ground station's Zenoh routing too (the agent and the sim bridge default to it in real time)
        env.setdefault(RT_PRIORITY_ENV, str(RT_PRIORITY_DEFAULT))
    try:
        def spawn(name: str, args: list[str], stdin: bool = False) -> None:
            log = open(system.log_path(name), "w")
            system.procs[name] = subprocess.Popen(
                args, stdout=subprocess.DEVNULL if name == "gcs" else log, stderr=log,
                stdin=subprocess.PIPE if stdin else subprocess.DEVNULL, text=True, env=env,
                start_new_session=new_session)
            log.close()

        if gcs:
            spawn("gcs", _cmd("gcs", "run", "--link", transport, "--tlog", str(system.tlog_path),
                              "--events", str(system.events_path), *_ground_faults(scenario), *gcs_args),
                  stdin=True)
            _wait_listening(transport, system.procs["gcs"])
        system.vehicle_log_path = numbered(out_dir / "vehicle.csv")
        spawn("agent", _cmd("agent", "--link", transport, "--scenario", scenario, *rt,
                            "--log", str(system.vehicle_log_path), *agent_args))
        if sim:
            spawn("sim", _cmd("sim-bridge", scenario, "--link", transport, "--trace", str(system.trace_path),
                              *rt, *sim_args))
    except BaseException:
        system.close(1.0)
        raise
    return system


@dataclass
class FleetSystem:
    """N vehicles (an agent and a sim bridge each) and the one ground station recording and relaying for all."""

    transport: str
    out_dir: Path
    sysids: list[int]
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    def trace_path(self, sysid: int) -> Path:
        """Vehicle ``sysid``'s sim-bridge trace (its true depth, every step)."""
        return self.out_dir / f"trace-{sysid}.csv"

    def vehicle_log_path(self, sysid: int) -> Path:
        return self.out_dir / f"vehicle-{sysid}.csv"

    def log_path(self, name: str) -> Path:
        return self.out_dir / f"{name}.log"

    @property
    def tlog_path(self) -> Path:
        """The ground station's ``.tlog`` (``flight-<stamp>.tlog``; the ``.rrd`` beside it)."""
        found = sorted(self.out_dir.glob("flight-*.tlog"))
        if not found:
            raise CagetrackError(f"the ground station wrote no .tlog in {self.out_dir} (see {self.log_path('gcs')})")
        return found[0]

    def wait_sims(self, timeout_s: float) -> dict[int, int]:
        """Wait for every sim bridge to finish its scenario; their exit codes by vehicle."""
        end = time.monotonic() + timeout_s
        codes = {}
        for s in self.sysids:
            try:
                codes[s] = self.procs[f"sim-{s}"].wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                raise CagetrackError(f"sim bridge {s} did not finish within {timeout_s:.0f} s "
                                     f"(see {self.log_path(f'sim-{s}')})") from None
        return codes

    def close(self, grace_s: float = 10.0) -> dict[str, int]:
        """Stop every child still running (SIGINT, then SIGKILL); their exit codes."""
        return dict(zip(self.procs, stop_processes(list(self.procs.values()), grace_s), strict=True))


def _wait_heard(fleet: FleetSystem, timeout_s: float) -> None:
    """Return once the ground station's ``.tlog`` holds a heartbeat of every vehicle of ``fleet``."""
    from cagetrack.recording import heartbeat_vehicles, read_frames

    end = time.monotonic() + timeout_s
    heard: set[int] = set()
    while time.monotonic() < end:
        for name, p in fleet.procs.items():
            if p.poll() is not None:
                raise CagetrackError(f"{name} exited ({p.returncode}) while the fleet started: see "
                                     f"{fleet.log_path(name)}")
        found = sorted(fleet.out_dir.glob("flight-*.tlog"))
        if found:
            heard = set(heartbeat_vehicles(read_frames(found[0])))
            if heard >= set(fleet.sysids):
                return
        time.sleep(0.25)
    missing = sorted(set(fleet.sysids) - heard)
    raise CagetrackError(f"the ground station has not heard vehicles {missing} after {timeout_s:.0f} s "
                         f"(see {fleet.log_path('gcs')} and the agents' logs)")


def start_fleet(n: int, out_dir: Path, scenario: str = "sea-trial", realtime: bool = False,
                transport: str | None = None, new_session: bool = True,
                gcs_args: tuple[str, ...] = ()) -> FleetSystem:
    """One ground station (``gcs record --relay``: the ``.tlog``, the dashboard, the cage relay) and
    ``n`` vehicles, each an agent and its own sim bridge with its own system id (1..n, skipping the
    cage sensor's 100), over Zenoh (``transport``: ``zenoh:tcp/127.0.0.1:P``, a free port if None).

    Over Zenoh each vehicle's streams are its own key expressions (``cagetrack/<sysid>/...``), so
    the vehicles need no ports of their own: the ground station listens, every other process is
    a client of it. ``new_session``: as :func:`start_system`.
    """
    if not 1 <= n <= 253:
        raise CagetrackError(f"a fleet of {n}: MAVLink leaves 1..253 vehicles (ids 1..254 but the cage sensor's 100)")
    transport = transport or transport_string("zenoh")
    if not transport.startswith("zenoh:"):
        raise CagetrackError(f"a fleet flies over zenoh (each vehicle its own key expressions), not {transport!r}")
    out_dir.mkdir(parents=True, exist_ok=True)
    sysids = [s for s in range(1, 255) if s != 100][:n]
    fleet = FleetSystem(transport, out_dir, sysids)
    rt = ("--realtime",) if realtime else ()
    env = dict(os.environ, PYTHONUNBUFFERED="1")

    def spawn(name: str, args: list[str]) -> None:
        log = open(fleet.log_path(name), "w")
        fleet.procs[name] = subprocess.Popen(args, stdout=subprocess.DEVNULL if name == "gcs" else log, stderr=log,
                                             stdin=subprocess.DEVNULL, text=True, env=env,
                                             start_new_session=new_session)
        log.close()

    try:
        spawn("gcs", _cmd("gcs", "record", "--listen", transport, "--relay", "--out-dir", str(out_dir),
                          "--prefix", "flight", *gcs_args))
        _wait_listening(transport, fleet.procs["gcs"])
        for s in sysids:
            spawn(f"agent-{s}", _cmd("agent", "--link", transport, "--sysid", str(s), "--scenario", scenario, *rt,
                                     "--log", str(fleet.vehicle_log_path(s))))
        # every agent heard by the ground station (its heartbeat in the .tlog) before any sim bridge
        # steps: in real time a sim bridge does not wait, and a vehicle still starting misses steps
        _wait_heard(fleet, 60.0 + 2.0 * n)
        for s in sysids:
            spawn(f"sim-{s}", _cmd("sim-bridge", scenario, "--link", transport, "--sysid", str(s),
                                   "--trace", str(fleet.trace_path(s)), *rt))
    except BaseException:
        fleet.close(1.0)
        raise
    return fleet
