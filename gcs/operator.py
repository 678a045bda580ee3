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

import signal
import socket
import sys
import time
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from cagetrack.errors import CagetrackError

gcs_app = typer.Typer(help="The ground station: record, dashboard, replay and report (operator commands).",
                      no_args_is_help=True, add_completion=False)
console = Console()
err_console = Console(stderr=True, soft_wrap=True)  # messages on one line each, greppable

DEFAULT_LISTEN = "udpin:127.0.0.1:14550"
VIEW_HELP = "record: .rrd only; serve: gRPC + web viewer on 127.0.0.1 (browser); spawn: native viewer"


def fail(message: str, hint: str = "") -> None:
    """Print an operator-facing error (and what to do) and exit 2."""
    err_console.print(f"[bold red]error:[/] {message}")
    if hint:
        err_console.print(f"[dim]{hint}[/]")
    raise typer.Exit(2)


def _check_loopback_udp(conn: str) -> None:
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
            duration_s: float, show_status: bool) -> None:
    from pymavlink import mavutil

    from gcs.recorder import Recorder

    _check_loopback_udp(listen)
    try:
        conn = mavutil.mavlink_connection(listen, source_system=255, source_component=190, dialect="common")
    except OSError as exc:
        fail(f"cannot listen on {listen}: {exc}", "is another ground station already bound to that port? "
             "stop it or choose another port")
        return
    try:
        rec = Recorder(out_dir, prefix, view, grpc_port, web_port)
    except CagetrackError as exc:
        conn.close()
        fail(str(exc), "pick another --out-dir or --prefix, or another --view")
        return
    except OSError as exc:
        conn.close()
        fail(f"cannot open the recording in {out_dir}: {exc}", "check the directory exists and is writable")
        return
    if hasattr(conn, "port"):  # a burst of telemetry from a fleet must not overflow the socket
        conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    stopping = {"flag": False}

    def _stop(_signum: int, _frame: object) -> None:
        stopping["flag"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    err_console.print(f"recording to {rec.tlog.path}" + (f" and {rec.rrd_path}" if rec.rrd_path else ""))
    if rec.dashboard is not None and rec.dashboard.web_url:
        err_console.print(f"dashboard in the browser: {rec.dashboard.web_url}")
    sys.stderr.flush()
    t_end = time.monotonic() + duration_s if duration_s > 0 else float("inf")
    last_status = 0.0
    try:
        while not stopping["flag"] and time.monotonic() < t_end:
            msg = conn.recv_match(blocking=True, timeout=0.2)
            if msg is not None:
                rec.frame(msg)
            if show_status and time.monotonic() - last_status > 2.0:
                last_status = time.monotonic()
                console.print(status_table(rec.fleet))
    finally:
        conn.close()
        rec.close()
    console.print(status_table(rec.fleet))
    console.print(f"recorded {rec.tlog.records} frames to {rec.tlog.path}")


@gcs_app.command()
def record(
    listen: str = typer.Option(DEFAULT_LISTEN, "--listen", help="where vehicles send telemetry (udpin:HOST:PORT)"),
    out_dir: Path = typer.Option(Path("runs"), "--out-dir", help="where the .tlog and .rrd go"),
    prefix: str = typer.Option("gcs", "--prefix", help="file-name prefix of the recording"),
    view: str = typer.Option("record", "--view", help=VIEW_HELP),
    grpc_port: int = typer.Option(9876, "--grpc-port", help="rerun gRPC port (serve/spawn)"),
    web_port: int = typer.Option(9090, "--web-port", help="web viewer HTTP port (serve)"),
    duration_s: float = typer.Option(0.0, "--duration", help="stop after this many seconds (0: until Ctrl-C)"),
    status: bool = typer.Option(False, "--status/--no-status", help="print the vehicle table every 2 s"),
) -> None:
    """Record every frame from the vehicles (.tlog) and the dashboard (.rrd) until Ctrl-C."""
    _record(listen, out_dir, prefix, view, grpc_port, web_port, duration_s, status)


@gcs_app.command()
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


@gcs_app.command()
def replay(
    tlog: Path = typer.Argument(..., help="a .tlog written by the ground station"),
    out: Path | None = typer.Option(None, "--out", help="the .rrd to write (default: beside the log, -replay.rrd)"),
    view: str = typer.Option("record", "--view", help=VIEW_HELP),
    grpc_port: int = typer.Option(9876, "--grpc-port"),
    web_port: int = typer.Option(9090, "--web-port"),
    hold_s: float = typer.Option(0.0, "--hold", help="keep serving this many seconds after the replay"),
) -> None:
    """Replay a recorded .tlog into a dashboard recording (and a viewer)."""
    from gcs.dashboard import Dashboard
    from gcs.telemetry import Fleet
    from gcs.tlog import read_tlog

    out = out or tlog.with_name(tlog.stem + "-replay.rrd")
    try:
        frames = list(read_tlog(tlog))
        dash = Dashboard(out, view, grpc_port, web_port)
    except CagetrackError as exc:
        fail(str(exc))
        return
    fleet = Fleet()
    vehicles = {m.get_srcSystem() for _t, m in frames if m.get_type() == "HEARTBEAT" and m.autopilot != 8}
    owner = next(iter(vehicles)) if len(vehicles) == 1 else None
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


@gcs_app.command()
def report(
    recording: Path = typer.Argument(..., help="a .tlog or .rrd recorded by the ground station"),
    out_dir: Path | None = typer.Option(None, "--out-dir", help="where the Markdown and PNGs go (default: beside it)"),
) -> None:
    """Write a Markdown report (PNG plots, metrics table) of a recorded mission."""
    from gcs.runreport import load_run, metrics_rows, write_report

    try:
        path = write_report(recording, out_dir)
        runs = load_run(recording)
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
