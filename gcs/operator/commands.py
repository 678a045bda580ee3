"""``cagetrack gcs ...``: the operator's commands (typer + rich).

Recording and review (transport: a MAVLink UDP connection string as mavutil reads them,
``udpin:127.0.0.1:14550`` by default, the port vehicles send their telemetry to):

- ``record``   receive every vehicle's telemetry, write the ``.tlog`` and the ``.rrd``, and
               show the live dashboard (``--view record|serve|spawn``);
- ``dashboard`` the same with a viewer by default (``--view serve`` prints the browser URL);
- ``replay``   a recorded ``.tlog`` into a new ``.rrd`` and, optionally, a viewer;
- ``report``   a recorded ``.tlog``/``.rrd`` as Markdown with PNG plots and the metrics table.

Errors print what went wrong and what to do, and exit with status 2.
"""

from __future__ import annotations

import math
import signal
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, NamedTuple

import typer
from rich.table import Table

from cagetrack.errors import CagetrackError
from cagetrack.messages import CAGE_SYSID
from gcs.console import console, err_console, fail

operator_app = typer.Typer()

DEFAULT_LISTEN = "udpin:127.0.0.1:14550"  # or zenoh:tcp/127.0.0.1:7447 (?listen=0 beside a running gcs)
VIEW_HELP = "record: .rrd only; serve: gRPC + web viewer on 127.0.0.1 (browser); spawn: native viewer"


def _check_loopback_udp(conn: str) -> None:
    if conn.startswith("zenoh:"):
        return  # checked by cagetrack.link.parse when the session opens
    scheme, _, rest = conn.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in ("udpin", "udp", "udpout") or not host or not port.isdigit():
        fail(f"bad connection string {conn!r}", "use udpin:HOST:PORT, e.g. udpin:127.0.0.1:14550")


def status_table(fleet, now: float | None = None) -> Table:
    """A rich table of every vehicle the fleet has heard: mode, depth, error, planes, link health."""
    now = time.time() if now is None else now
    table = Table(title="vehicles")
    for col in ("sysid", "mode", "t (s)", "depth (m)", "cage (m)", "error (cm)", "planes (rad)", "frames/s",
                "loss %", "last heard", "last event"):
        table.add_column(col)
    for sysid, v in sorted(fleet.vehicles.items()):
        lat = v.latest

        def num(key: str, fmt: str, scale: float = 1.0, _lat=lat) -> str:
            return fmt.format(_lat[key] * scale) if key in _lat else "-"

        age = v.age_s(now)
        table.add_row(str(sysid), v.mode.label if v.mode else "?", f"{v.t_s:.1f}", num("depth_m", "{:.3f}"),
                      num("setpoint_m", "{:.3f}") if "setpoint_m" in lat else num("cage_m", "{:.3f}"),
                      num("error_m", "{:+.1f}", 100.0), num("planes_rad", "{:+.3f}"), f"{v.rate_hz(now):.1f}",
                      f"{v.loss_pct:.1f}", "never" if age == float("inf") else f"{age:.1f} s ago",
                      v.last_event[:40])
    return table


def _record(listen: str, out_dir: Path, prefix: str, view: str | None, grpc_port: int, web_port: int,
            duration_s: float, show_status: bool, vehicles: str | None = None, relay: bool = False) -> None:
    from gcs.operator.fleet_link import open_fleet_link, parse_vehicles
    from gcs.recordings.recorder import Recorder, relay_cage

    _check_loopback_udp(listen)
    if relay and not listen.startswith("zenoh:"):
        fail("--relay needs a zenoh: link", "over Zenoh each cage sensor's key names its vehicle; over UDP the "
             "cage sensors of a fleet share one port and cannot be told apart")
    try:
        share = parse_vehicles(vehicles) if vehicles else None
    except CagetrackError as exc:
        fail(str(exc))  # the message gives the form (1-126 or 1,3,5)
        return
    try:
        link = open_fleet_link(listen, vehicles=share, cage=True)
    except CagetrackError as exc:
        fail(str(exc), "is another ground station already bound to that port? stop it or choose another port")
        return
    try:
        rec = Recorder(out_dir, prefix, view, grpc_port, web_port)
    except CagetrackError as exc:
        link.close()
        fail(str(exc))  # the message says what to do (another name, another view)
        return
    except OSError as exc:
        link.close()
        fail(f"cannot open the recording in {out_dir}: {exc}", "check the directory exists and is writable")
        return
    def on_frame(msg: Any, outgoing: bool) -> None:
        # over UDP every sender reaches the socket: keep this station's share (and the cage sensors)
        if share is None or outgoing or msg.get_srcSystem() in share or msg.get_srcSystem() == CAGE_SYSID:
            rec.frame(msg)

    def on_cage(msg: Any, vehicle: int) -> None:
        rec.frame(msg, vehicle)
        if relayer is not None:
            relayer(msg, vehicle)

    relayer = relay_cage(link) if relay else None
    link.on_frame = on_frame
    link.on_cage = on_cage
    stopping = {"flag": False}

    def _stop(_signum: int, _frame: object) -> None:
        stopping["flag"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    tlog = rec.tlog
    assert tlog is not None  # this recorder writes the frames itself
    err_console.print(f"recording to {tlog.path}" + (f" and {rec.rrd_path}" if rec.rrd_path else ""))
    if rec.dashboard is not None and rec.dashboard.web_url:
        err_console.print(f"dashboard in the browser: {rec.dashboard.web_url}")
    sys.stderr.flush()
    t_end = time.monotonic() + duration_s if duration_s > 0 else float("inf")
    last_status = 0.0
    try:
        while not stopping["flag"] and time.monotonic() < t_end:
            # one loop, one thread: drain the socket, then send the dashboard's rows when due
            link.pump(min(0.2, rec.tick()))  # every frame goes to the recorder through on_frame
            if relayer is not None:
                relayer(None, None)  # the 1 Hz ground heartbeat to every vehicle heard
            if show_status and time.monotonic() - last_status > 2.0:
                last_status = time.monotonic()
                console.print(status_table(rec.fleet))
    finally:
        link.close()
        rec.close()
    console.print(status_table(rec.fleet))
    console.print(f"recorded {tlog.records} frames to {tlog.path}")


@operator_app.command()
def record(
    listen: str = typer.Option(DEFAULT_LISTEN, "--listen", help="where vehicles send telemetry (udpin:HOST:PORT)"),
    out_dir: Path = typer.Option(Path("runs"), "--out-dir", help="where the .tlog and .rrd go"),
    prefix: str = typer.Option("gcs", "--prefix", help="file-name prefix of the recording"),
    view: str = typer.Option("record", "--view", help=VIEW_HELP),
    grpc_port: int = typer.Option(9876, "--grpc-port", help="rerun gRPC port (serve/spawn)"),
    web_port: int = typer.Option(9090, "--web-port", help="web viewer HTTP port (serve)"),
    duration_s: float = typer.Option(0.0, "--duration", help="stop after this many seconds (0: until Ctrl-C)"),
    status: bool = typer.Option(False, "--status/--no-status", help="print the vehicle table every 2 s"),
    vehicles: str | None = typer.Option(None, "--vehicles", help="record only these vehicles (e.g. 1-126 or "
                                        "1,3,5): over Zenoh a key expression each, so ground stations "
                                        "share a fleet through a router (docs/protocol.md)"),
    relay: bool = typer.Option(False, "--relay", help="also be the fleet's ground station: relay each cage "
                               "sensor to its vehicle as setpoints, heartbeat every vehicle (zenoh: only)"),
) -> None:
    """Record every frame from the vehicles (.tlog) and the dashboard (.rrd) until Ctrl-C."""
    _record(listen, out_dir, prefix, view, grpc_port, web_port, duration_s, status, vehicles, relay)


@operator_app.command()
def dashboard(
    listen: str = typer.Option(DEFAULT_LISTEN, "--listen", help="where vehicles send telemetry (udpin:HOST:PORT)"),
    out_dir: Path = typer.Option(Path("runs"), "--out-dir", help="where the .tlog and .rrd go"),
    view: str = typer.Option("serve", "--view", help=VIEW_HELP),
    grpc_port: int = typer.Option(9876, "--grpc-port"),
    web_port: int = typer.Option(9090, "--web-port"),
    duration_s: float = typer.Option(0.0, "--duration", help="stop after this many seconds (0: until Ctrl-C)"),
) -> None:
    """Open the live dashboard (browser by default; --view spawn for the native viewer); records as well."""
    _record(listen, out_dir, "gcs", view, grpc_port, web_port, duration_s, False)


@operator_app.command()
def replay(
    tlog: Path = typer.Argument(..., help="a .tlog written by the ground station"),
    out: Path | None = typer.Option(None, "--out", help="the .rrd to write (default: beside the log, -replay.rrd)"),
    view: str = typer.Option("record", "--view", help=VIEW_HELP),
    grpc_port: int = typer.Option(9876, "--grpc-port"),
    web_port: int = typer.Option(9090, "--web-port"),
    hold_s: float = typer.Option(0.0, "--hold", help="keep serving this many seconds after the replay"),
) -> None:
    """Replay a recorded .tlog into a dashboard recording (and a viewer)."""
    from cagetrack.recording import heartbeat_vehicles, read_frames
    from gcs.dashboard.rerun_dashboard import Dashboard
    from gcs.dashboard.telemetry import Fleet

    out = out or tlog.with_name(tlog.stem + "-replay.rrd")
    try:
        frames = list(read_frames(tlog))
        dash = Dashboard(out, view, grpc_port, web_port)
    except CagetrackError as exc:
        fail(str(exc))
        return
    fleet = Fleet()
    vehicles = heartbeat_vehicles(frames)
    owner = vehicles[0] if len(vehicles) == 1 else None
    for t_wall, msg in frames:
        if msg.get_srcSystem() == 100 and owner is None:
            continue
        dash.log(fleet.feed(msg, t_wall, owner if msg.get_srcSystem() == 100 else None), t_wall)
    if dash.web_url:
        err_console.print(f"dashboard in the browser: {dash.web_url}")
        sys.stderr.flush()
    time.sleep(max(0.0, hold_s))
    dash.close()
    console.print(f"replayed {len(frames)} frames of {len(fleet.vehicles)} vehicle(s) into {out}")


@operator_app.command()
def report(
    recording: Path = typer.Argument(..., help="a .tlog or .rrd recorded by the ground station"),
    out_dir: Path | None = typer.Option(None, "--out-dir", help="where the Markdown and PNGs go (default: beside it)"),
) -> None:
    """Write a Markdown report (PNG plots, metrics table) of a recorded mission."""
    from gcs.recordings.runreport import load_run, metrics_rows, write_report

    try:
        runs = load_run(recording)
        path = write_report(recording, out_dir, runs)
    except CagetrackError as exc:
        fail(str(exc), "record a mission with `cagetrack gcs record` (or `cagetrack demo`) first")
        return
    except OSError as exc:
        fail(f"cannot write the report: {exc}", "check --out-dir is writable")
        return
    for sysid, run in runs.items():
        table = Table(title=f"vehicle {sysid}")
        table.add_column("metric")
        table.add_column("value", justify="right")
        try:
            for a, b in metrics_rows(run):
                table.add_row(a, b)
        except CagetrackError as exc:
            table.add_row("metrics", f"not available: {exc}")
        console.print(table)
    console.print(f"report written to {path}")


# --- commands on a live vehicle ------------------------------------------------------------

VEHICLE_HELP = "the vehicle's MAVLink system id"
WAIT_HELP = "how long to wait for the vehicle's heartbeat (s)"
# The options every command to one vehicle takes, declared once.
Vehicle = Annotated[int, typer.Option("--vehicle", help=VEHICLE_HELP)]
Listen = Annotated[str, typer.Option("--listen")]
Wait = Annotated[float, typer.Option("--wait", help=WAIT_HELP)]


class VehicleSession(NamedTuple):
    """What an operator command on a live vehicle works with."""

    link: Any  # gcs.operator.fleet_link.FleetLink, the vehicle heard on it
    progress: Callable[[int, int], None]  # (done, total): the progress bar, if the session has one


@contextmanager
def vehicle_session(listen: str, vehicle: int, wait_s: float, what: str | None = None) -> Iterator[VehicleSession]:
    """An operator command's session with one vehicle: the one way every live-vehicle command runs.

    Binds ``listen``, waits ``wait_s`` for ``vehicle``'s heartbeat, shows a progress bar
    labelled ``what`` (none if None) while the body runs, closes the link at the end; a
    CagetrackError (binding, no heartbeat, the vehicle's refusal) exits through :func:`fail`.
    """
    from gcs.operator.fleet_link import open_fleet_link

    try:
        link = open_fleet_link(listen)
    except CagetrackError as exc:
        fail(str(exc), "stop the program bound to that port (another ground station?) or use --listen")
    try:
        try:
            hb = link.wait_heartbeat(vehicle, wait_s)
            if link.signing is None and hb.get_msgbuf()[2] & 1:  # MAVLINK_IFLAG_SIGNED
                err_console.print(f"[yellow]warning:[/] vehicle {vehicle} signs its frames and refuses unsigned "
                                  "ones: give the key with CAGETRACK_SIGNING_KEY=FILE (docs/security.md)")
        except CagetrackError as exc:
            fail(str(exc), "is the vehicle running and sending to this address? check --vehicle and --listen "
                 "(`cagetrack gcs status` lists the vehicles heard)")
        if what is None:
            yield VehicleSession(link, lambda _done, _total: None)
            return
        from rich.progress import Progress

        with Progress(console=err_console, transient=True) as prog:  # stopped before an error is printed
            task = prog.add_task(what, total=None)
            yield VehicleSession(link, lambda done, total: prog.update(task, completed=done, total=total))
    except CagetrackError as exc:
        fail(str(exc))
    finally:
        link.close()


@operator_app.command()
def status(
    listen: str = typer.Option(DEFAULT_LISTEN, "--listen", help="where vehicles send telemetry (udpin:HOST:PORT)"),
    seconds: float = typer.Option(3.0, "--seconds", help="how long to listen before printing"),
    vehicle: int | None = typer.Option(None, "--vehicle", help="fail unless this vehicle is heard"),
    watch: bool = typer.Option(False, "--watch", help="keep printing every --seconds until Ctrl-C"),
) -> None:
    """Live status of each vehicle heard: mode, depth, cage, error, planes, link health."""
    from gcs.dashboard.telemetry import Fleet
    from gcs.operator.fleet_link import open_fleet_link

    try:
        link = open_fleet_link(listen)
    except CagetrackError as exc:
        fail(str(exc), "stop the program bound to that port or use --listen")
        return
    fleet = Fleet()
    try:
        while True:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                m = link.recv(end - time.monotonic())
                if m is not None:
                    fleet.feed(m)
            console.print(status_table(fleet))
            if not watch:
                break
    except KeyboardInterrupt:
        pass
    finally:
        link.close()
    if not fleet.vehicles:
        fail(f"no vehicle heard on {listen} in {seconds:g} s", "start one (cagetrack agent) or check --listen")
    if vehicle is not None and vehicle not in fleet.vehicles:
        fail(f"vehicle {vehicle} not heard (heard: {', '.join(map(str, sorted(fleet.vehicles)))})",
             "check the vehicle's system id (--vehicle)")


@operator_app.command()
def mode(
    name: str = typer.Argument(..., help="depth_hold, mission, cage_tracking, surface, manual (ArduSub names too)"),
    vehicle: Vehicle = 1,
    listen: Listen = DEFAULT_LISTEN,
    wait_s: Wait = 10.0,
) -> None:
    """Change a vehicle's mode (acknowledged, or refused with the vehicle's reason)."""
    from cagetrack.modes import Mode
    from gcs.operator.vehicle_ops import set_mode

    try:
        Mode.parse(name)
    except CagetrackError as exc:
        fail(str(exc))
    with vehicle_session(listen, vehicle, wait_s) as (link, _):
        label = set_mode(link, vehicle, name)
    console.print(f"vehicle {vehicle}: mode {label} (accepted)")


params_app = typer.Typer(help="Vehicle parameters: list, get, set, save to / load from a file.", no_args_is_help=True)
missions_app = typer.Typer(help="Missions: upload, download, start, clear.", no_args_is_help=True)
signing_app = typer.Typer(help="MAVLink 2 signing: make a key, set it up on a vehicle (docs/security.md).",
                          no_args_is_help=True)
operator_app.add_typer(params_app, name="params")
operator_app.add_typer(missions_app, name="missions")
operator_app.add_typer(signing_app, name="signing")


@signing_app.command("keygen")
def signing_keygen(
    path: Path = typer.Argument(..., help="the key file to create (mode 0600; never overwritten without --force)"),
    force: bool = typer.Option(False, "--force", help="replace an existing key file"),
    passphrase: bool = typer.Option(False, "--passphrase", help="derive the key from a passphrase (asked for) "
                                    "as MAVProxy's signing module does, instead of a random key"),
) -> None:
    """Make a new 32-byte signing key (Python's secrets) in a file only you can read."""
    from gcs.operator.signing_ops import keygen

    phrase = typer.prompt("passphrase", hide_input=True, confirmation_prompt=True) if passphrase else None
    try:
        kid = keygen(path, force, phrase)
    except CagetrackError as exc:
        fail(str(exc))
        return
    console.print(f"key {kid} written to {path} (mode 0600); set it up with: cagetrack gcs signing setup {path}")


@signing_app.command("setup")
def signing_setup(
    key: Path = typer.Argument(..., help="the key file (cagetrack gcs signing keygen)"),
    vehicle: Vehicle = 1,
    listen: Listen = DEFAULT_LISTEN,
    wait_s: Wait = 10.0,
    current_key: Path | None = typer.Option(None, "--current-key",
                                            help="the key the vehicle signs with now (to change it)"),
    sim: bool = typer.Option(False, "--sim", help="also set the key up on the sim bridge (control link)"),
    link: str = typer.Option("udp:127.0.0.1:14550", "--link", help="the sim bridge's transport (with --sim)"),
    control: str | None = typer.Option(None, "--control", help="override the sim bridge's control link"),
) -> None:
    """Send SETUP_SIGNING with the key: the vehicle signs and verifies with it from now on (kept in its
    --state-dir). Succeeds once a heartbeat signed with the new key is heard. Use a link you trust: the
    key travels in the clear."""
    from gcs.operator.signing_ops import setup_sim, setup_vehicle

    try:
        if sim:
            setup_sim(link, key, vehicle, control, current_key)
            console.print(f"sim bridge of vehicle {vehicle}: SETUP_SIGNING sent")
        kid = setup_vehicle(listen, vehicle, key, wait_s, current_key)
    except CagetrackError as exc:
        fail(str(exc), "is the vehicle running and sending to --listen?")
        return
    console.print(f"vehicle {vehicle}: signing on with key {kid} (a heartbeat signed with it verified)")


@params_app.command("list")
def params_list(vehicle: Vehicle = 1,
                listen: Listen = DEFAULT_LISTEN,
                wait_s: Wait = 10.0) -> None:
    """List every parameter of a vehicle."""
    from gcs.operator.vehicle_ops import param_list

    with vehicle_session(listen, vehicle, wait_s, "reading parameters") as (link, progress):
        values = param_list(link, vehicle, progress)
    table = Table(title=f"vehicle {vehicle}: {len(values)} parameters")
    table.add_column("name")
    table.add_column("value", justify="right")
    for k, v in values.items():
        table.add_row(k, f"{v:.6g}")
    console.print(table)


@params_app.command("get")
def params_get(name: str = typer.Argument(..., help="parameter name, e.g. PLANES_LIM_RAD"),
               vehicle: Vehicle = 1,
               listen: Listen = DEFAULT_LISTEN,
               wait_s: Wait = 10.0) -> None:
    """Read one parameter."""
    from gcs.operator.vehicle_ops import param_get

    with vehicle_session(listen, vehicle, wait_s) as (link, _):
        value = param_get(link, vehicle, name)
    console.print(f"{name} = {value:.6g}")


@params_app.command("set")
def params_set(name: str = typer.Argument(...), value: float = typer.Argument(...),
               vehicle: Vehicle = 1,
               listen: Listen = DEFAULT_LISTEN,
               wait_s: Wait = 10.0) -> None:
    """Set one parameter (refused values are reported with the vehicle's reason; the old value stays)."""
    from gcs.operator.vehicle_ops import param_set

    with vehicle_session(listen, vehicle, wait_s) as (link, _):
        got = param_set(link, vehicle, name, value)
    console.print(f"{name} = {got:.6g} (set)")


@params_app.command("save")
def params_save(path: Path = typer.Argument(..., help="file to write (NAME VALUE per line)"),
                vehicle: Vehicle = 1,
                listen: Listen = DEFAULT_LISTEN,
                wait_s: Wait = 10.0) -> None:
    """Save every parameter of a vehicle to a file."""
    from gcs.operator.vehicle_ops import param_list, save_params

    with vehicle_session(listen, vehicle, wait_s, "reading parameters") as (link, progress):
        values = param_list(link, vehicle, progress)
    try:
        save_params(values, path)
    except OSError as exc:
        fail(f"cannot write {path}: {exc}", "check the directory exists and is writable")
    console.print(f"{len(values)} parameters saved to {path}")


@params_app.command("load")
def params_load(path: Path = typer.Argument(..., help="file written by `params save` (NAME VALUE per line)"),
                vehicle: Vehicle = 1,
                listen: Listen = DEFAULT_LISTEN,
                wait_s: Wait = 10.0) -> None:
    """Set every parameter in a file; a refused one is retried after the rest (rules between parameters), and
    the load stops saying which when nothing more can be set."""
    from gcs.operator.vehicle_ops import load_params, param_set_all

    try:
        values = load_params(path)
    except CagetrackError as exc:
        fail(str(exc), "write one with: cagetrack gcs params save FILE")
        return
    with vehicle_session(listen, vehicle, wait_s, "setting parameters") as (link, progress):
        param_set_all(link, vehicle, values, progress)
    console.print(f"{len(values)} parameters loaded from {path}")


@missions_app.command("upload")
def missions_upload(path: Path = typer.Argument(..., help="QGC WPL 110 mission file (MAVProxy wp save format) "
                                                  "or a bundled mission's name (sea-trial)"),
                    vehicle: Vehicle = 1,
                    listen: Listen = DEFAULT_LISTEN,
                    wait_s: Wait = 10.0) -> None:
    """Upload a mission to a vehicle (MAVLink mission protocol with retries)."""
    from cagetrack.mission import find_mission, read_wpl
    from gcs.operator.vehicle_ops import mission_upload

    try:
        items = read_wpl(find_mission(path))
    except CagetrackError as exc:
        fail(str(exc), "write one with: cagetrack gcs missions download FILE (or MAVProxy's wp save)")
        return
    with vehicle_session(listen, vehicle, wait_s, "uploading mission") as (link, progress):
        mission_upload(link, vehicle, items, progress)
    console.print(f"mission of {len(items)} items uploaded to vehicle {vehicle}")


@missions_app.command("download")
def missions_download(path: Path = typer.Argument(..., help="file to write (QGC WPL 110)"),
                      vehicle: Vehicle = 1,
                      listen: Listen = DEFAULT_LISTEN,
                      wait_s: Wait = 10.0) -> None:
    """Download a vehicle's mission to a file."""
    from cagetrack.mission import write_wpl
    from gcs.operator.vehicle_ops import mission_download

    with vehicle_session(listen, vehicle, wait_s, "downloading mission") as (link, progress):
        items = mission_download(link, vehicle, progress)
    try:
        write_wpl(items, path)
    except OSError as exc:
        fail(f"cannot write {path}: {exc}", "check the directory exists and is writable")
    console.print(f"mission of {len(items)} items saved to {path}")


@missions_app.command("start")
def missions_start(vehicle: Vehicle = 1,
                   listen: Listen = DEFAULT_LISTEN,
                   wait_s: Wait = 10.0) -> None:
    """Start the uploaded mission (mode MISSION / ArduSub AUTO)."""
    from gcs.operator.vehicle_ops import set_mode

    with vehicle_session(listen, vehicle, wait_s) as (link, _):
        set_mode(link, vehicle, "mission")
    console.print(f"vehicle {vehicle}: mission started")


@missions_app.command("clear")
def missions_clear(vehicle: Vehicle = 1,
                   listen: Listen = DEFAULT_LISTEN,
                   wait_s: Wait = 10.0) -> None:
    """Clear a vehicle's uploaded mission."""
    from gcs.operator.vehicle_ops import mission_clear

    with vehicle_session(listen, vehicle, wait_s) as (link, _):
        mission_clear(link, vehicle)
    console.print(f"vehicle {vehicle}: mission cleared")


def parse_source(source: str) -> tuple[str, tuple[float, ...]]:
    """``relay`` | ``fixed:DEPTH`` | ``sine:MEAN,AMPLITUDE,PERIOD`` (m, m, s) -> (kind, numbers)."""
    kind, _, rest = source.partition(":")
    try:
        nums = tuple(float(x) for x in rest.split(",")) if rest else ()
    except ValueError:
        nums = (math.nan,)
    want = {"relay": 0, "fixed": 1, "sine": 3}
    if kind not in want or len(nums) != want[kind] or not all(math.isfinite(x) for x in nums) or \
            (kind == "sine" and nums[2] <= 0):
        raise CagetrackError(f"bad setpoint source {source!r}: use relay, fixed:DEPTH_M or "
                             "sine:MEAN_M,AMPLITUDE_M,PERIOD_S (e.g. sine:3,0.5,20)")
    return kind, nums


@operator_app.command()
def setpoint(
    source: str = typer.Argument(..., help="relay | fixed:DEPTH_M | sine:MEAN_M,AMPLITUDE_M,PERIOD_S"),
    vehicle: Vehicle = 1,
    listen: Listen = DEFAULT_LISTEN,
    cage: str = typer.Option("udpin:127.0.0.1:14551", "--cage", help="where the cage sensor sends (relay)"),
    seconds: float = typer.Option(0.0, "--seconds", help="stop after this long (0: until Ctrl-C)"),
    rate_hz: float = typer.Option(8.0, "--rate", help="setpoints per second (fixed, sine)"),
    wait_s: Wait = 10.0,
    then_mode: str | None = typer.Option(None, "--mode", help="enter this mode once setpoints flow "
                                         "(e.g. cage_tracking, which needs a setpoint first)"),
) -> None:
    """Feed a vehicle cage-depth setpoints: relayed from the cage sensor, a fixed depth or a sinusoid."""
    from cagetrack import messages as mm
    from cagetrack.modes import Mode
    from gcs.operator.fleet_link import open_fleet_link
    from gcs.operator.vehicle_ops import set_mode
    from gcs.station.relay import CageRelay

    try:
        kind, nums = parse_source(source)
        if then_mode is not None:
            Mode.parse(then_mode)
    except CagetrackError as exc:
        fail(str(exc))
        return
    cage_link: Any = None
    sent = 0
    with vehicle_session(listen, vehicle, wait_s) as (link, _):
        # as the ground station node relays: a non-finite reading is refused, with a message
        relay = CageRelay(vehicle, lambda msg: link.send(msg, vehicle),
                          lambda why: err_console.print(why, markup=False))
        if kind == "relay":
            try:
                cage_link = open_fleet_link(cage)
            except CagetrackError as exc:
                fail(str(exc), "is another ground station relaying already? stop it or use --cage")
        t_end = time.monotonic() + seconds if seconds > 0 else math.inf
        veh_t, veh_wall = 0.0, time.monotonic()
        next_send = time.monotonic()
        try:
            while time.monotonic() < t_end:
                m = link.recv(0.01)
                if m is not None and m.get_srcSystem() == vehicle and m.get_type() == "ATTITUDE":
                    veh_t, veh_wall = m.time_boot_ms / 1e3, time.monotonic()
                if cage_link is not None:  # relay
                    c = cage_link.recv(0.01)
                    if c is not None and relay.feed(c):
                        sent += 1
                elif time.monotonic() >= next_send:
                    next_send += 1.0 / rate_hz
                    t = veh_t + (time.monotonic() - veh_wall)  # the vehicle's clock, now
                    if kind == "fixed":
                        depth, rate = nums[0], 0.0
                    else:
                        mean, amp, period = nums
                        w = 2 * math.pi / period
                        depth, rate = mean + amp * math.sin(w * t), amp * w * math.cos(w * t)
                    link.send(mm.setpoint_msg(vehicle, depth, rate, t), vehicle)
                    sent += 1
                if then_mode is not None and sent >= 4:
                    label = set_mode(link, vehicle, then_mode)
                    console.print(f"vehicle {vehicle}: mode {label} (accepted)")
                    then_mode = None
        except KeyboardInterrupt:
            pass
        finally:
            if cage_link is not None:
                cage_link.close()
    console.print(f"{sent} setpoints sent to vehicle {vehicle} ({source})")
