"""``cagetrack demo``: three processes on loopback fly the sea-trial mission over MAVLink."""

from __future__ import annotations

import fcntl
import os
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cagetrack.errors import CagetrackError
from cagetrack.metrics import TextEvent, at_planes_limit, handoff_time_s
from cagetrack.scenario import load_scenario
from cagetrack.trace import Trace
from gcs.station.launch import UDP_SPAN, free_port_at, start_system, transport_string


@dataclass
class DemoResult:
    """What the demo prints."""

    title: str
    rows: list[tuple[str, str]]
    notes: list[str] = field(default_factory=list)
    exit_code: int = 0


def read_trace(path: Path) -> Trace:
    """The sim bridge's trace CSV (columns by name, ``tr["t_s"]``, shape (n,) each; see cagetrack.trace)."""
    return Trace.read_csv(path)


def handoff_from_events(events: list[dict]) -> float | None:
    """Vehicle time of the handoff STATUSTEXT, if one came (the ground station's event lines)."""
    return handoff_time_s(TextEvent(float(ev["t_s"]), ev.get("text", "")) for ev in events
                          if ev.get("event") == "statustext")


def signing_args(out: Path) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...], str]:
    """A new key in ``out/keys/`` and the (gcs, agent, sim) arguments that fly signed with it; its key id.

    The agent and the sim bridge keep the key and their timestamps in ``out/state/<node>/``.
    """
    from cagetrack import signing as sg

    key_path = out / "keys" / "signing.key"
    key = sg.generate_key()
    sg.write_key_file(key_path, key)
    return (("--signing-key", str(key_path)),
            ("--signing-key", str(key_path), "--state-dir", str(out / "state" / "agent")),
            ("--signing-key", str(key_path), "--state-dir", str(out / "state" / "sim")), sg.key_id(key))


def _new_dir(parent: Path, name: str) -> Path:
    """``parent/name``, or ``name-2``, ``name-3``.. if taken: two demos in one second keep apart."""
    parent.mkdir(parents=True, exist_ok=True)
    for n in range(1, 1000):
        path = parent / (name if n == 1 else f"{name}-{n}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise CagetrackError(f"no free run folder {parent / name}-N")


@contextmanager
def claim_port(port: int, span: int) -> Iterator[bool]:
    """Whether ``port`` .. ``port+span-1`` are this demo's for as long as the block runs.

    A free-port check alone races: two demos started together both see the default port
    free, and UDP's SO_REUSEADDR lets both ground stations bind it, so one hears the
    other's vehicle and neither flies. A lock file per port, held until the demo ends,
    lets only one demo take it; the others fall back to free ports.
    """
    lock_path = Path(tempfile.gettempdir()) / f"cagetrack-demo-port-{port}.lock"
    # O_NOFOLLOW: a link planted in the shared temp folder cannot make the demo create a file elsewhere
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    except OSError:  # a link there, or another user's lock: not ours to take
        yield False
        return
    with os.fdopen(fd, "r+b") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            yield False
            return
        try:
            yield free_port_at(port, span) is not None
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def run_demo(transport: str = "zenoh", realtime: bool = False, runs: Path = Path("runs"),
             scenario: str = "sea-trial", signing: bool = False, vehicles: int = 1) -> DemoResult:
    """Start the three processes, fly the scenario, stop them, summarise.

    ``signing``: every link MAVLink 2 signed with a key made for the run (``docs/security.md``).
    ``vehicles`` > 1: a fleet (:func:`run_fleet_demo`), over Zenoh.
    """
    if vehicles != 1:
        if signing:
            raise CagetrackError("a fleet demo flies unsigned (--signing is for one vehicle)")
        if transport != "zenoh":
            raise CagetrackError("a fleet demo flies over zenoh: each vehicle its own key expressions "
                                 "(--transport zenoh)")
        return run_fleet_demo(vehicles, realtime, runs, scenario)
    port = 7447 if transport == "zenoh" else 14550
    with claim_port(port, UDP_SPAN if transport == "udp" else 1) as ours:
        return _fly(transport, realtime, runs, scenario, signing, port, ours)


def _fly(transport: str, realtime: bool, runs: Path, scenario: str, signing: bool, port: int,
         ours: bool) -> DemoResult:
    """:func:`run_demo` once the default port is known to be ours (``ours``) or not."""
    sc = load_scenario(scenario)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = _new_dir(runs, f"demo-{stamp}")
    busy = not ours
    conn = transport_string(transport, None if busy else port)
    t0 = time.monotonic()
    # the ground station also records its Rerun dashboard (flight.rrd beside flight.tlog)
    gcs_sign: tuple[str, ...] = ()
    agent_sign: tuple[str, ...] = ()
    sim_sign: tuple[str, ...] = ()
    kid = ""
    if signing:
        gcs_sign, agent_sign, sim_sign, kid = signing_args(out)
    system = start_system(conn, out, scenario, realtime, new_session=False,
                          gcs_args=("--dashboard", "record", *gcs_sign), agent_args=agent_sign, sim_args=sim_sign)
    interrupted = False
    try:
        sim_code = system.wait_sim(sc.duration_s * (1.5 if realtime else 1.0) + 120.0)
    except KeyboardInterrupt:
        interrupted = True
        sim_code = 130
    finally:
        time.sleep(0.3)  # let the last telemetry and events land in the log
        system.close()
    wall = time.monotonic() - t0
    notes = [f"default port {port} busy: used {conn}"] if busy else []
    notes += [f"logs, trace, events and telemetry log in {out}/ "
             f"(mavlogdump.py {system.tlog_path} reads the .tlog; `rerun {system.tlog_path.with_suffix('.rrd')}` "
             f"shows the dashboard; `cagetrack gcs report {system.tlog_path}` writes the run report; "
             f"{system.vehicle_log_path} is the vehicle's own log, which `cagetrack ident` reads)"]
    if not system.trace_path.exists():
        return DemoResult(f"{sc.name}: no trace", [], notes, 1)
    tr = read_trace(system.trace_path)
    if len(tr) == 0:
        notes.append("the sim bridge flew no step: see the logs above (is another process on the ports?)")
        return DemoResult(f"{sc.name}: no step flown over {conn}", [], notes, 1)
    # the sim bridge does not know the controller's flag: saturated is the planes at their limit
    saturated = at_planes_limit(tr.planes_rad, sc.planes_limit_rad)
    m = tr.metrics(saturated=saturated, handoff_s=handoff_from_events(system.events()))
    mode = "real time" if realtime else "lockstep"
    rows = list(m.rows()) + [
        ("transport", conn + (f", MAVLink 2 signed (key {kid})" if signing else "")),
        ("steps flown", f"{len(tr)} of {sc.steps}"),
        ("wall time", f"{wall:.1f} s ({sc.duration_s / wall:.1f}x real time)" if not interrupted
         else f"{wall:.1f} s (interrupted)"),
    ]
    if realtime:
        rows.append(("late steps (planes held)", f"{int(tr.late.sum())}"))
    title = f"{sc.name} over MAVLink, three processes, {mode}"
    if interrupted:
        notes.append("interrupted: every process stopped")
    return DemoResult(title, rows, notes, 0 if sim_code == 0 else 1)


def run_fleet_demo(n: int, realtime: bool = False, runs: Path = Path("runs"),
                   scenario: str = "sea-trial") -> DemoResult:
    """``n`` vehicles (an agent and its own sim bridge each) against one ground station and dashboard.

    The ground station (``gcs record --relay``) records every vehicle to one ``.tlog`` and one
    ``.rrd`` and relays each vehicle's cage sensor to it as setpoints. Summarised per vehicle
    from its sim bridge's trace (the truth): steps flown, tracking error, late steps.
    """
    from gcs.station.launch import start_fleet

    if not 2 <= n <= 253:
        raise CagetrackError(f"--vehicles {n}: a fleet is 2..253 vehicles (MAVLink's ids less the cage's "
                             "and the ground station's)")
    sc = load_scenario(scenario)
    with claim_port(7447, 1) as ours:
        out = _new_dir(runs, f"fleet-{time.strftime('%Y%m%d-%H%M%S')}")
        conn = transport_string("zenoh", 7447 if ours else None)
        t0 = time.monotonic()
        fleet = start_fleet(n, out, scenario, realtime, conn, new_session=False)
        interrupted = False
        codes: dict[int, int] = {}
        try:
            codes = fleet.wait_sims(sc.duration_s * (1.5 if realtime else 1.0) + 60.0 + 10.0 * n)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            time.sleep(0.5)  # the last telemetry lands in the log
            fleet.close()
        wall = time.monotonic() - t0
    rows: list[tuple[str, str]] = [("transport", conn), ("vehicles", str(n)),
                                   ("wall time", f"{wall:.1f} s ({sc.duration_s / wall:.1f}x real time)")]
    failed = interrupted
    for s in fleet.sysids:
        path = fleet.trace_path(s)
        tr = read_trace(path) if path.exists() else None
        if tr is None or len(tr) == 0:
            rows.append((f"vehicle {s}", "no step flown"))
            failed = True
            continue
        err = tr["depth_m"] - tr["cage_m"]
        tail = err[tr["t_s"] >= sc.duration_s / 2]
        late = f", {int(tr.late.sum())} late" if realtime else ""
        rows.append((f"vehicle {s}", f"{len(tr)} of {sc.steps} steps{late}, tracking error rms "
                                     f"{float(np.sqrt(np.mean(tail ** 2))) * 100:.1f} cm (second half)"))
        failed |= codes.get(s, 1) != 0
    notes = [f"logs, traces (trace-N.csv) and the ground station's .tlog and .rrd in {out}/"]
    if interrupted:
        notes.append("interrupted: every process stopped")
    mode = "real time" if realtime else "lockstep"
    return DemoResult(f"{sc.name}: a fleet of {n} over Zenoh, one ground station, {mode}", rows, notes,
                      1 if failed else 0)
