"""The ``cagetrack`` command line."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cagetrack.errors import CagetrackError

app = typer.Typer(help="cagetrack: bring an AUV home into a heaving recovery cage.",
                  no_args_is_help=True, add_completion=False)
console = Console()
err_console = Console(stderr=True)


def _fail(message: str, hint: str = "") -> None:
    err_console.print(f"[bold red]error:[/] {message}")
    if hint:
        err_console.print(f"[dim]{hint}[/]")
    raise typer.Exit(2)


def metrics_table(title: str, rows: list[tuple[str, str]]) -> Table:
    """A two-column rich table of metric rows."""
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for label, value in rows:
        table.add_row(label, value)
    return table


@app.command()
def sim(
    scenario: str = typer.Argument(..., help="scenario name (sea-trial, fig10, ...) or path to a TOML file"),
    out: Path | None = typer.Option(None, "--out", help="write the time series to this CSV file"),
) -> None:
    """Run a scenario in process and print its tracking metrics."""
    from sim_bridge.inprocess import run_scenario

    try:
        trace = run_scenario(scenario)
    except CagetrackError as exc:
        _fail(str(exc), "list the bundled scenarios with: cagetrack scenarios")
        return
    sc = trace.scenario
    console.print(metrics_table(f"{sc.name}: {sc.title}", trace.metrics().rows()))
    if out is not None:
        trace.write_csv(out)
        console.print(f"trace written to {out} ({trace.t_s.size} rows)")


@app.command()
def demo(
    out: Path = typer.Option(Path("runs/demo-trace.csv"), "--out", help="where the time series goes"),
) -> None:
    """The main job: fly the sea-trial mission (in process) and print the results."""
    out.parent.mkdir(parents=True, exist_ok=True)
    sim("sea-trial", out)


@app.command()
def ident(
    log: Annotated[Path, typer.Argument(help="trace CSV of `cagetrack sim SCENARIO --out x.csv`")],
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
        run = idm.read_run_log(log, use_measured=not true_states)
        name = f"{base.name} identified from {log.name}"
        result = idm.identify(run, base, window_s, tau, kinematics, method, name)
    except idm.IllConditionedError as exc:
        _fail(f"refused: {exc}")
        return
    except (CagetrackError, ValueError) as exc:
        _fail(str(exc), "usage: cagetrack ident TRACE.csv [--window 20:600] [--coeffs aries] [--out x.toml]")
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
            _fail(f"cannot write {out}: {exc}")
            return
        console.print(f"identified coefficients written to {out}")
    if plot is not None:
        from gcs.ident_plot import plot_identification

        try:
            plot_identification(result, plot)
        except OSError as exc:
            _fail(f"cannot write {plot}: {exc}")
            return
        console.print(f"plot written to {plot}")


@app.command()
def scenarios() -> None:
    """List the bundled scenarios."""
    from sim_bridge.scenario import list_scenarios, load_scenario

    table = Table(title="bundled scenarios")
    table.add_column("name")
    table.add_column("thesis")
    table.add_column("title")
    for path in list_scenarios():
        sc = load_scenario(path)
        table.add_row(sc.name, sc.thesis_figure, sc.title)
    console.print(table)


def main() -> None:
    """Console entry point."""
    app()


if __name__ == "__main__":
    main()
