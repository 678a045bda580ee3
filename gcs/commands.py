"""``cagetrack gcs ...``: the ground station as its own process."""

from __future__ import annotations

from pathlib import Path

import typer

from cagetrack.errors import CagetrackError

gcs_app = typer.Typer(help="The ground station: relays the cage depth, commands the vehicle, records.",
                      no_args_is_help=True, add_completion=False)


@gcs_app.command("run")
def run(
    link: str = typer.Option("udp:127.0.0.1:14550", "--link", help="udp:HOST:PORT or zenoh:ENDPOINT"),
    sysid: int = typer.Option(1, "--sysid", help="the vehicle's system id"),
    ground: str | None = typer.Option(None, "--ground",
                                      help="override the ground link (e.g. udpin:127.0.0.1:14550)"),
    cage: str | None = typer.Option(None, "--cage", help="override the cage-sensor link"),
    tlog: Path | None = typer.Option(None, "--tlog",
                                     help="record every frame here (.tlog, mavlogdump reads it)"),
    events: Path | None = typer.Option(None, "--events", help="write the JSON event lines here too"),
    commands: bool = typer.Option(True, "--commands/--no-commands", help="read operator commands on stdin"),
    peer_timeout: float = typer.Option(10.0, "--peer-timeout",
                                       help="exit when the vehicle is silent this long (s)"),
    dashboard: str | None = typer.Option(None, "--dashboard",
                                         help="Rerun dashboard: record (.rrd only), serve (browser), spawn (native)"),
    rrd: Path | None = typer.Option(None, "--rrd", help="the dashboard's recording (default: beside the .tlog)"),
    grpc_port: int = typer.Option(9876, "--grpc-port", help="rerun gRPC port (serve/spawn)"),
    web_port: int = typer.Option(9090, "--web-port", help="web viewer port (serve)"),
    verbose: bool = typer.Option(False, "-v"),
) -> None:
    """Run the ground station. Stdin commands: mode NAME, set-mode NAME, param-list, param-get NAME,
    param-set NAME VALUE, upload FILE, quit. Events go to stdout as JSON lines."""
    from cagetrack.node import setup_logging
    from gcs.cli import _fail
    from gcs.node import serve

    setup_logging("gcs", verbose)
    try:
        code = serve(link, sysid, {k: v for k, v in (("ground", ground), ("cage", cage)) if v}, tlog, events,
                     commands, peer_timeout, dashboard, rrd, grpc_port, web_port)
    except CagetrackError as exc:
        _fail(str(exc))
        return
    raise typer.Exit(code)


@gcs_app.command("mission")
def mission(path: Path = typer.Argument(..., help="QGC WPL 110 mission file")) -> None:
    """Check a mission file and print its items."""
    from gcs.cli import _fail, console
    from gcs.node import load_mission_file

    try:
        items = load_mission_file(path)
    except CagetrackError as exc:
        _fail(str(exc))
        return
    for i, it in enumerate(items):
        console.print(f"{i}: {it.kind} duration {it.duration_s:g} s depth {it.depth_m:g} m")
