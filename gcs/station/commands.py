"""``cagetrack gcs ...``: the ground station as its own process."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import typer

from cagetrack.errors import CagetrackError
from gcs.console import console, err_console, fail

station_app = typer.Typer()


@station_app.command("run")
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
    faults: str | None = typer.Option(None, "--faults", help="apply this scenario's ground-link [[faults]] "
                                      "(docs/fault-injection.md)"),
    signing_key: Path | None = typer.Option(None, "--signing-key", help="sign and verify every frame with "
                                            "this key file (docs/security.md)"),
    verbose: bool = typer.Option(False, "-v"),
) -> None:
    """Run the ground station. Stdin commands: mode NAME, set-mode NAME, param-list, param-get NAME,
    param-set NAME VALUE, upload FILE, signing-setup, quit. Events go to stdout as JSON lines."""
    from cagetrack.node import setup_logging
    from gcs.station.node import serve

    setup_logging("gcs", verbose)
    try:
        code = serve(link, sysid, {k: v for k, v in (("ground", ground), ("cage", cage)) if v}, tlog, events,
                     commands, peer_timeout, dashboard, rrd, grpc_port, web_port, faults, signing_key)
    except CagetrackError as exc:
        fail(str(exc))
        return
    raise typer.Exit(code)


@station_app.command("mission")
def mission(path: Path = typer.Argument(..., help="QGC WPL 110 mission file or a bundled mission's name")) -> None:
    """Check a mission file and print its items."""
    from cagetrack.mission import find_mission, read_wpl

    try:
        items = read_wpl(find_mission(path))
    except CagetrackError as exc:
        fail(str(exc))
        return
    for i, it in enumerate(items):
        console.print(f"{i}: {it.kind} duration {it.duration_s:g} s depth {it.depth_m:g} m")


@station_app.command("fly")
def fly(
    scenario: str = typer.Argument(..., help="scenario name or TOML file with an [expect] table"),
    link: str = typer.Option("udp:127.0.0.1:14550", "--link", help="udp:HOST:PORT or zenoh:ENDPOINT"),
    out: Path = typer.Option(Path("runs/mission"), "--out",
                             help="results: flight-NN.tlog, events-NN.jsonl, metrics.json, report.md, ..."),
    sysid: int = typer.Option(1, "--sysid", help="the vehicle's system id"),
    timeout: float = typer.Option(600.0, "--timeout", help="give up after this long (s, wall)"),
    startup_timeout: float = typer.Option(120.0, "--startup-timeout",
                                          help="give up if no vehicle heartbeat this long (s)"),
    peer_timeout: float = typer.Option(10.0, "--peer-timeout", help="vehicle silent this long: lost (s)"),
    ready_file: Path | None = typer.Option(None, "--ready-file",
                                           help="written once the links are open, removed at exit"),
    rrd: bool = typer.Option(True, "--rrd/--no-rrd", help="also write a Rerun recording"),
    verbose: bool = typer.Option(False, "-v"),
) -> None:
    """Fly a mission as the ground station and judge it by the scenario's [expect] criteria
    on what was recorded. Exit 0 pass, 1 failed criteria, 2 bad input, 3 no mission to judge."""
    from cagetrack.node import setup_logging
    from gcs.station.fly import fly_and_judge

    setup_logging("gcs", verbose)
    try:
        code, doc = fly_and_judge(link, scenario, out, rrd=rrd, sysid=sysid, timeout_s=timeout,
                                  startup_timeout_s=startup_timeout, peer_timeout_s=peer_timeout,
                                  ready_file=ready_file)
    except CagetrackError as exc:
        fail(str(exc), "criteria go in the scenario's [expect] table; see gcs/station/judge.py")
        return
    if doc is None:
        err_console.print(f"[bold red]no mission to judge (exit {code}); recordings in {out}/[/]")
        raise typer.Exit(code)
    for c in doc["criteria"]:
        ok = c["passed"]
        console.print(("[green]" if ok else "[bold red]") + f"{c['metric']} = {c['measured']} "
                      f"(limit {c['limit']}): {'pass' if ok else 'FAIL'}[/]")
    console.print(f"{doc['steps_recorded']} of {doc['steps_flown']} steps recorded; gaps {doc['gaps_s']}; "
                  f"results in {out}/")
    if code:
        err_console.print(f"[bold red]mission {doc['scenario']} FAILED its criteria[/]")
    else:
        console.print(f"[bold green]mission {doc['scenario']} passed its criteria[/]")
    raise typer.Exit(code)


@station_app.command("check-restart")
def check_restart_cmd(
    out: Path = typer.Argument(..., help="the mission runner's results folder"),
    scenario: str = typer.Option("sea-trial", "--scenario", help="the scenario flown"),
    trace: Path | None = typer.Option(None, "--trace", help="the sim bridge's trace CSV (vehicle side)"),
    min_gap: float = typer.Option(10.0, "--min-gap", help="vehicle time the station must have missed (s)"),
) -> None:
    """Check what a ground-station restart left: two readable recordings around a gap, the
    vehicle picked up again, and (with --trace) the vehicle tracking on through the gap."""
    from gcs.station.fly import check_restart

    _report_check("check-restart", lambda: check_restart(out, scenario, trace, min_gap),
                  "restart: both recordings readable, vehicle picked up again, tracking held")


def _report_check(name: str, check: Callable[[], list[str]], passed: str) -> None:
    """Run a post-mission check: each failure in red and exit 1, else ``passed``; bad input exits 2."""
    from cagetrack.node import setup_logging

    setup_logging(name)
    try:
        failures = check()
    except CagetrackError as exc:
        fail(str(exc))
        return
    for f in failures:
        err_console.print(f"[bold red]{f}[/]")
    if failures:
        raise typer.Exit(1)
    console.print(f"[bold green]{passed}[/]")


@station_app.command("check-failsafe")
def check_failsafe_cmd(
    out: Path = typer.Argument(..., help="the mission runner's results folder"),
    scenario: str = typer.Option(..., "--scenario", help="the scenario flown (sets FS_GCS_TIMEOUT)"),
    trace: Path = typer.Option(..., "--trace", help="the sim bridge's trace CSV (vehicle side truth)"),
    vehicle_log: Path = typer.Option(..., "--vehicle-log", help="the vehicle's own log (agent --log)"),
    min_gap: float = typer.Option(3.0, "--min-gap", help="vehicle time the station must have missed (s)"),
) -> None:
    """Check what a cut ground link left: a gap in the ground's recording, the vehicle's own log in
    SURFACE on time (FS_GCS_TIMEOUT), the ground seeing SURFACE after the link came back, and the
    true depth rising."""
    from gcs.station.fly import check_failsafe, recordings

    _report_check("check-failsafe", lambda: check_failsafe(recordings(out), scenario, trace, vehicle_log, min_gap),
                  "ground link cut: failsafe surfaced on time, both recordings show it, the vehicle rose")
