"""The ``cagetrack`` command line: the one composition root.

It wires the apps (``vehicle_agent``, ``sim_bridge``, ``gcs``), which never import each other,
and imports each lazily inside its command, so a sub-command loads only what it runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from cagetrack.errors import CagetrackError
from gcs.commands import gcs_app
from gcs.console import console, err_console, fail, metrics_table

app = typer.Typer(help="cagetrack: bring an AUV home into a heaving recovery cage.",
                  no_args_is_help=True, add_completion=False)
app.add_typer(gcs_app, name="gcs")


@app.command()
def sim(
    scenario: str = typer.Argument(..., help="scenario name (sea-trial, fig10, ...) or path to a TOML file"),
    out: Path | None = typer.Option(None, "--out", help="write the time series to this CSV file"),
) -> None:
    """Run a scenario in process and print its tracking metrics."""
    from cagetrack.app.simulate import run_scenario

    try:
        trace = run_scenario(scenario)
    except CagetrackError as exc:
        fail(str(exc), "list the bundled scenarios with: cagetrack scenarios")
        return
    sc = trace.scenario
    if sc.faults:
        err_console.print(f"note: {len(sc.faults)} [[faults]] not applied in process; the sim bridge applies them "
                          "(cagetrack demo, cagetrack sim-bridge)", markup=False)
    console.print(metrics_table(f"{sc.name}: {sc.title}", trace.metrics().rows()))
    if out is not None:
        trace.write_csv(out)
        console.print(f"trace written to {out} ({trace.t_s.size} rows)")


def _overrides(**kw: str | None) -> dict[str, str]:
    return {k: v for k, v in kw.items() if v}


STATE_DIR_HELP = "keep the signing key and timestamps here (a key there turns signing on; docs/security.md)"
SIGNING_KEY_HELP = "sign with this key file (cagetrack gcs signing keygen) from the start"

LINK_HELP = ("transport: udp:HOST:PORT (ground P, cage P+1, HIL P+10) or zenoh:ENDPOINT "
             "(e.g. zenoh:tcp/127.0.0.1:7447)")


@app.command("sim-bridge")
def sim_bridge_cmd(
    scenario: str = typer.Argument("sea-trial", help="scenario name or path"),
    link: str = typer.Option("udp:127.0.0.1:14550", "--link", help=LINK_HELP),
    realtime: bool = typer.Option(False, "--realtime", help="wall clock at 8 Hz instead of lockstep"),
    trace: Path | None = typer.Option(None, "--trace", help="write the trace CSV here"),
    sysid: int = typer.Option(1, "--sysid", help="vehicle system id"),
    hil: str | None = typer.Option(None, "--hil", help="override the HIL link (e.g. udpout:127.0.0.1:14560)"),
    cage: str | None = typer.Option(None, "--cage", help="override the cage-sensor link"),
    peer_timeout: float = typer.Option(15.0, "--peer-timeout",
                                       help="abort when the vehicle is silent this long (s)"),
    control: str | None = typer.Option(None, "--control", help="override the fault-injection control link "
                                       "(e.g. udpin:127.0.0.1:14562)"),
    state_dir: Path | None = typer.Option(None, "--state-dir", help=STATE_DIR_HELP),
    signing_key: Path | None = typer.Option(None, "--signing-key", help=SIGNING_KEY_HELP),
    verbose: bool = typer.Option(False, "-v"),
) -> None:
    """The sim bridge: plant, sensors and cage over the HIL link (PX4 HIL pattern)."""
    from cagetrack.node import setup_logging
    from sim_bridge.node import serve

    setup_logging("sim-bridge", verbose)
    try:
        code = serve(link, scenario, not realtime, trace, sysid, _overrides(hil=hil, cage=cage, control=control),
                     peer_timeout, state_dir, signing_key)
    except CagetrackError as exc:
        fail(str(exc))
        return
    raise typer.Exit(code)


@app.command("inject-failure")
def inject_failure_cmd(
    unit: str = typer.Argument(..., metavar="UNIT",
                               help="depth | pitch-rate | pitch | depth-rate | time | link (or a FAILURE_UNIT)"),
    failure_type: str = typer.Argument(..., metavar="TYPE",
                                       help="ok | off | stuck | garbage | wrong | slow | delayed | intermittent "
                                       "(or a FAILURE_TYPE)"),
    instance: str = typer.Option("0", "--instance", help="link unit: hil | cage (param3)"),
    value: float = typer.Option(float("nan"), "--value",
                                help="param4: bias (wrong), time jump s (time wrong), latency s (link delayed), "
                                "loss share (link intermittent)"),
    link: str = typer.Option("udp:127.0.0.1:14550", "--link", help=LINK_HELP + "; control link P+12"),
    control: str | None = typer.Option(None, "--control", help="override the control link (e.g. "
                                       "udpout:127.0.0.1:14562)"),
    sysid: int = typer.Option(1, "--sysid", help="vehicle system id"),
    timeout: float = typer.Option(5.0, "--timeout", help="wait this long for the COMMAND_ACK (s)"),
) -> None:
    """Start (or, with TYPE ok, clear) a fault in a running sim bridge: MAV_CMD_INJECT_FAILURE
    (docs/fault-injection.md). Exit 0 when ACCEPTED, 1 otherwise."""
    from gcs.operator.inject import inject_failure

    try:
        result = inject_failure(link, unit, failure_type, instance, value, sysid, timeout, control)
    except CagetrackError as exc:
        fail(str(exc))
        return
    (console if result == "ACCEPTED" else err_console).print(f"INJECT_FAILURE {unit} {failure_type}: {result}")
    raise typer.Exit(0 if result == "ACCEPTED" else 1)


@app.command("agent")
def agent_cmd(
    link: str = typer.Option("udp:127.0.0.1:14550", "--link", help=LINK_HELP),
    scenario: str | None = typer.Option(None, "--scenario",
                                        help="configure as this scenario (params, start mode)"),
    realtime: bool = typer.Option(False, "--realtime",
                                  help="step on every sensor step, never wait for setpoints"),
    mode: str | None = typer.Option(None, "--mode", help="mode to enter at the first sensor step"),
    sysid: int = typer.Option(1, "--sysid", help="this vehicle's system id"),
    hil: str | None = typer.Option(None, "--hil", help="override the HIL link (e.g. udpin:127.0.0.1:14560)"),
    ground: str | None = typer.Option(None, "--ground",
                                      help="override the ground link (e.g. udpout:127.0.0.1:14550)"),
    peer_timeout: float = typer.Option(10.0, "--peer-timeout",
                                       help="exit when the sim is silent this long (s)"),
    startup_timeout: float = typer.Option(60.0, "--startup-timeout",
                                          help="exit if no sensor data this long (s)"),
    log: Path | None = typer.Option(None, "--log", help="write the vehicle's own log (CSV, every step; "
                                    "`cagetrack ident` reads it); must not exist"),
    state_dir: Path | None = typer.Option(None, "--state-dir", help=STATE_DIR_HELP),
    signing_key: Path | None = typer.Option(None, "--signing-key", help=SIGNING_KEY_HELP),
    verbose: bool = typer.Option(False, "-v"),
) -> None:
    """The vehicle agent: modes and controllers behind MAVLink."""
    from cagetrack.node import setup_logging
    from vehicle_agent.node import serve

    setup_logging("agent", verbose)
    try:
        code = serve(link, scenario, not realtime, sysid, _overrides(hil=hil, ground=ground), peer_timeout,
                     startup_timeout, mode, log, state_dir, signing_key)
    except CagetrackError as exc:
        fail(str(exc))
        return
    raise typer.Exit(code)


@app.command("router")
def router_cmd(
    listen: list[str] = typer.Option([], "--listen", help="endpoint to listen on, e.g. tcp/127.0.0.1:7447"),
    config: Path | None = typer.Option(None, "--config", help="Zenoh JSON5 config (docs/zenoh-router.json5)"),
    security_log: bool = typer.Option(True, "--security-log/--no-security-log",
                                      help="with TLS or access control: log refused TLS connections and ACL "
                                           "denials (reads zenoh's ACL trace)"),
) -> None:
    """A Zenoh router for several hosts: every process then connects with zenoh:tcp/HOST:PORT?listen=0."""
    from cagetrack.link import run_router
    from cagetrack.node import StopFlag, setup_logging

    setup_logging("router")
    if not listen and config is None:
        fail("give --listen ENDPOINT or --config FILE")
    stop = StopFlag()
    stop.install()
    try:
        run_router(tuple(listen), str(config) if config else None, stop, security_log)
    except CagetrackError as exc:
        fail(str(exc))


@app.command("certs")
def certs_cmd(
    out_dir: Path = typer.Argument(..., help="deployment folder: DIR/ca/ and one DIR/ROLE/ per name"),
    names: str = typer.Option("router,vehicle,gcs,sim", "--names",
                              help="comma-separated roles: each certificate's common name (what the router's ACL "
                                   "matches)"),
    host: list[str] = typer.Option([], "--host", help="extra host name or IP address for every certificate's "
                                                     "subject alternative names (e.g. the router's host); "
                                                     "localhost, 127.0.0.1 and ::1 are always there"),
    days: int = typer.Option(365, "--days", help="validity in days"),
    force: bool = typer.Option(False, "--force", help="overwrite existing files"),
) -> None:
    """Make the deployment's Zenoh TLS certificates: a CA and, per role, a key and a certificate signed by it."""
    from cagetrack.certs import CERTS_ENV, make_deployment

    try:
        written = make_deployment(out_dir, [n for n in names.split(",") if n.strip()], host, days, force)
    except CagetrackError as exc:
        fail(str(exc))
        return
    console.print(f"{len(written)} files written under {out_dir} (mode 0600); keep {out_dir / 'ca' / 'ca-key.pem'} "
                  "off the vehicles", markup=False)
    console.print(f"each process: {CERTS_ENV}={out_dir}/ROLE (or {out_dir}) with --link zenoh:tls/HOST:PORT",
                  markup=False)


@app.command()
def demo(
    transport: str = typer.Option("zenoh", "--transport", help="zenoh (peer on loopback) or udp"),
    realtime: bool = typer.Option(False, "--realtime", help="wall clock (150 s) instead of lockstep"),
    runs: Path = typer.Option(Path("runs"), "--runs", help="where the trace, events and .tlog go"),
    scenario: str = typer.Option("sea-trial", "--scenario", help="scenario to fly"),
    signing: bool = typer.Option(False, "--signing", help="fly signed: a new key for the run, every link "
                                 "MAVLink 2 signed (docs/security.md)"),
    vehicles: int = typer.Option(1, "--vehicles", help="fly a fleet: N agents, each with its own sim bridge, "
                                 "against one ground station and dashboard (zenoh)"),
) -> None:
    """The main job: the three processes on loopback fly the sea-trial mission over MAVLink."""
    from gcs.station.demo import run_demo

    try:
        result = run_demo(transport, realtime, runs, scenario, signing, vehicles)
    except CagetrackError as exc:
        fail(str(exc))
        return
    console.print(metrics_table(result.title, result.rows))
    for line in result.notes:
        console.print(line)
    raise typer.Exit(result.exit_code)


@app.command("mission-check")
def mission_check(
    scenario: str = typer.Argument(..., help="scenario name or path to a TOML file with an [expect] table"),
    out: Path = typer.Option(Path("runs/mission"), "--out",
                             help="results folder: metrics.json, trace.csv, report.md, mission.rrd"),
    rrd: bool = typer.Option(True, "--rrd/--no-rrd", help="also write a Rerun recording"),
) -> None:
    """Fly a scenario (in process) and judge it by its [expect] criteria: exit 1 if it fails."""
    from cagetrack.app.simulate import run_scenario
    from cagetrack.scenario import load_scenario
    from gcs.station.judge import judge, parse_expect, write_results

    try:
        sc = load_scenario(scenario)
        source = str(sc.path or sc.name)
        parse_expect(sc.expect, source)  # refuse a scenario with nothing to judge before flying
        trace = run_scenario(sc)
        verdicts = judge(trace.metrics(), sc.expect, source)
        doc = write_results(trace, verdicts, out, rrd=rrd)
    except CagetrackError as exc:
        fail(str(exc), "criteria go in the scenario's [expect] table; see gcs/station/judge.py")
        return
    console.print(metrics_table(f"{sc.name}: {sc.title}", trace.metrics().rows()))
    for v in verdicts:
        console.print(("[green]" if v.passed else "[bold red]") + v.text() + "[/]")
    console.print(f"results in {out}/ (metrics.json, trace.csv, report.md{', mission.rrd' if rrd else ''})")
    if not doc["passed"]:
        err_console.print(f"[bold red]mission {sc.name} FAILED its criteria[/]")
        raise typer.Exit(1)
    console.print(f"[bold green]mission {sc.name} passed its criteria[/]")


@app.command()
def ident(
    log: Annotated[Path, typer.Argument(
        help="trace CSV of `cagetrack sim SCENARIO --out x.csv`, or a MAVLink .tlog (the gcs's flight.tlog)")],
    window: Annotated[str, typer.Option("--window", help="START:END, seconds (either may be empty)")] = "",
    coeffs: Annotated[str, typer.Option(
        "--coeffs", help="base coefficients (name or TOML path): the fixed m, Zw_dot, Iyy, Mq_dot, Zdpl, "
                         "Mdpl, Mtheta, cross terms and U")] = "aries",
    out: Annotated[Path | None, typer.Option("--out", help="write the identified coefficients here")] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="write a Figure 9 style PNG here")] = None,
    method: Annotated[str, typer.Option(
        "--method", help="output-error (exact ZOH model, default) or thesis (eq 46/49 as printed)")
    ] = "output-error",
    planes_lag: Annotated[str, typer.Option(
        "--planes-lag", help="Appendix C planes lag tau per sample, or 'none'")] = "0.5",
    kinematics: Annotated[str, typer.Option(
        "--kinematics", help="heave from depth rate: linear (eq 36, the simulator) or eq35")] = "linear",
    true_states: Annotated[bool, typer.Option(
        "--true-states", help="use the trace's true states instead of its sensor columns")] = False,
) -> None:
    """Identify Zw, Zq, Mw, Mq from a logged run (thesis IV.B) and write a coefficients file."""
    from cagetrack import ident as idm
    from cagetrack.vehicle import load_coefficients, save_coefficients

    try:
        base = load_coefficients(coeffs)
        window_s = idm.parse_window(window) if window else (None, None)
        tau = None if planes_lag.strip().lower() == "none" else float(planes_lag)
        run = idm.read_run_log(log, use_measured=not true_states, window_s=window_s)
        name = f"{base.name} identified from {log.name}"
        result = idm.identify(run, base, window_s, tau, kinematics, method, name)
    except (idm.IllConditionedError, idm.ModelMismatchError) as exc:
        fail(f"refused: {exc}")
        return
    except (CagetrackError, ValueError) as exc:
        fail(str(exc), "usage: cagetrack ident TRACE.csv [--window 20:600] [--coeffs aries] [--out x.toml]")
        return
    d = result.data
    th = result.thesis
    oe = result.output_error
    table = Table(title=f"identified from {log} ({'sensor' if run.measured else 'true'} columns), "
                        f"window {d.window_s[0]:g}:{d.window_s[1]:g} s, {d.n} samples")
    table.add_column("parameter")
    table.add_column("base", justify="right")
    if oe is not None:
        table.add_column("output error (+- 1 sigma)", justify="right")
    table.add_column("thesis eq 46/49", justify="right")
    for k in idm.ESTIMATED:
        row = [k, f"{getattr(base, k):.1f}"]
        if oe is not None:
            row.append(f"{getattr(oe, k):.1f} +- {oe.std_error[k]:.1f}")
        row.append(f"{getattr(th, k):.1f}")
        table.add_row(*row)
    console.print(table)
    console.print(f"thesis heave fit: cond(H) {th.heave.cond_H:.3g} (cond(H'H) {th.heave.cond_HtH:.3g}), "
                  f"relative error {th.heave.rel_error_pct:.1f} %")
    console.print(f"thesis pitch fit: cond(H) {th.pitch.cond_H:.3g} (cond(H'H) {th.pitch.cond_HtH:.3g}), "
                  f"relative error {th.pitch.rel_error_pct:.1f} %")
    if oe is not None:
        rel = ", ".join(f"{k} {v:.1f} %" for k, v in oe.rel_error_pct.items())
        console.print(f"output-error fit: cond(J) {oe.cond_J:.3g}, relative error {rel}")
        for k in oe.poorly_determined:
            err_console.print(f"[yellow]warning:[/] {k} is poorly determined "
                              f"(+- {100 * oe.std_error[k] / abs(getattr(oe, k)):.0f} % one sigma); "
                              "a longer or livelier run narrows it")
    console.print(f"coefficients from: {result.method}")
    if out is not None:
        try:
            save_coefficients(result.coefficients, out, source=f"cagetrack ident {log} ({result.method})")
        except OSError as exc:
            fail(f"cannot write {out}: {exc}")
            return
        console.print(f"identified coefficients written to {out}")
    if plot is not None:
        from gcs.recordings.ident_plot import plot_identification

        try:
            plot_identification(result, plot)
        except OSError as exc:
            fail(f"cannot write {plot}: {exc}")
            return
        console.print(f"plot written to {plot}")


@app.command()
def montecarlo(
    config: Annotated[Path | None, typer.Argument(
        help="sea-state table (TOML); default the bundled cagetrack/data/sea-states.toml")] = None,
    runs: Annotated[int, typer.Option("--runs", help="missions drawn and flown (each by every controller)")] = 100,
    seed: Annotated[int, typer.Option("--seed", help="the draws' seed: the same seed, the same missions")] = 0,
    json_out: Annotated[Path | None, typer.Option("--json", help="write per-run draws, figures and the summary "
                                                  "here")] = None,
    report_dir: Annotated[Path | None, typer.Option("--report", help="write montecarlo.json, summary.md, plots of "
                                                    "the typical and worst missions and their scenario files "
                                                    "here")] = None,
    jobs: Annotated[int, typer.Option("--jobs", help="processes flying missions in parallel")] = 1,
    who: Annotated[str, typer.Option("--controllers", help="who flies each mission, comma separated: product, "
                                     "thesis, oracle (cagetrack.oracle: perfect 3 s preview, the same planes "
                                     "limit)")] = "product,thesis,oracle",
    batch: Annotated[bool, typer.Option("--batch", help="fly the thesis's controller on arrays of missions "
                                        "(cagetrack.app.batch; implies --controllers thesis; a mission the arrays "
                                        "cannot fly exactly, e.g. a setpoint gap reaching the failsafe, is flown "
                                        "one by one)")] = False,
) -> None:
    """Fly missions drawn from a sea-state table with the product's and the thesis's controller and the oracle, and
    print the distribution of their tracking figures (docs/at-sea.md, Monte Carlo)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from cagetrack.app import montecarlo as mc

    if runs < 1:
        fail(f"--runs {runs}: at least one mission must be flown")
    if jobs < 1:
        fail(f"--jobs {jobs}: at least one process flies the missions")
    if seed < 0:
        fail(f"--seed {seed}: a seed is >= 0")
    try:
        table = mc.load_table(config)
    except CagetrackError as exc:
        fail(str(exc), f"the bundled table documents the format: {mc.DEFAULT_TABLE}")
    controllers = ["thesis"] if batch else [c.strip() for c in who.split(",") if c.strip()]
    try:
        mc.check_controllers(controllers)
    except CagetrackError as exc:
        fail(f"--controllers {who}: {exc}")
    # The batch's bar is redrawn by hand, not by rich's refresh thread: with no other thread running, its other
    # processes are forked with everything imported instead of spawned (~2 s of imports each).
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), console=err_console, transient=False, auto_refresh=not batch) as progress:
        task = progress.add_task(f"flying {len(controllers)} controllers", total=runs)

        def advance(_r: mc.RunResult) -> None:
            progress.advance(task)
            if batch:
                progress.refresh()

        try:
            results = mc.run_montecarlo(table, runs, seed, jobs, advance, controllers, batch)
        except CagetrackError as exc:
            fail(str(exc))
    doc = mc.result_doc(table, results, seed)
    summary = Table(title=f"{runs} missions from {table.path} (seed {seed}): the last {table.window_s:g} s, "
                          f"error from the truth")
    summary.add_column("figure")
    for c in doc["controllers"]:
        summary.add_column(c, justify="right")
    for label, cells in mc.summary_rows(doc["summary"], doc["controllers"]):
        summary.add_row(label, *cells)
    console.print(summary)
    for r in results:
        for who, why in r.errors.items():
            err_console.print(f"run {r.index}, {who}: {why}", markup=False)
    try:
        if json_out is not None:
            mc.write_json(doc, json_out)
            console.print(f"per-run draws and figures written to {json_out}")
        if report_dir is not None:
            md = mc.write_report(report_dir, table, results, seed, doc)
            console.print(f"report written to {md} (montecarlo.json, typical.png, worst.png, missions/)")
    except OSError as exc:
        fail(f"cannot write the results: {exc}")


@app.command()
def scenarios() -> None:
    """List the bundled scenarios."""
    from cagetrack.scenario import list_scenarios, load_scenario

    table = Table(title="bundled scenarios")
    table.add_column("name")
    table.add_column("thesis")
    table.add_column("title")
    for path in list_scenarios():
        sc = load_scenario(path)
        table.add_row(sc.name, sc.thesis_figure, sc.title)
    console.print(table)


@app.command()
def report(
    out_dir: Path = typer.Option(Path("docs"), "--out-dir",  # noqa: B008 (typer's idiom)
                                 help="where thesis-reproduction.md and img/ go"),
    with_envelope: bool = typer.Option(True, "--envelope/--no-envelope",  # noqa: B008
                                       help="compute the tracking envelope (about a minute)"),
) -> None:
    """Run every bundled scenario and write the thesis-reproduction report with its plots."""
    from cagetrack.app.report import build_report

    try:
        path = build_report(out_dir, with_envelope=with_envelope,
                            progress=lambda msg: err_console.print(f"[dim]{msg}[/]"))
    except CagetrackError as exc:
        fail(str(exc))
        return
    except OSError as exc:
        fail(f"cannot write the report to {out_dir}: {exc}")
        return
    console.print(f"report written to {path} (plots in {path.parent / 'img'})")


def main() -> None:
    """Console entry point."""
    app()


if __name__ == "__main__":
    main()
