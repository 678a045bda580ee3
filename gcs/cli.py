"""The ``cagetrack`` command line."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from cagetrack.errors import CagetrackError

app = typer.Typer(help="cagetrack: bring an AUV home into a heaving recovery cage.",
                  no_args_is_help=True, add_completion=False)
console = Console()
err_console = Console(stderr=True)


def _register_gcs() -> None:
    from gcs.operator import gcs_app

    app.add_typer(gcs_app, name="gcs")


_register_gcs()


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


@app.command()
def report(
    out_dir: Path = typer.Option(Path("docs"), "--out-dir",  # noqa: B008 (typer's idiom)
                                 help="where thesis-reproduction.md and img/ go"),
    with_envelope: bool = typer.Option(True, "--envelope/--no-envelope",  # noqa: B008
                                       help="compute the tracking envelope (about a minute)"),
) -> None:
    """Run every bundled scenario and write the thesis-reproduction report with its plots."""
    from gcs.report import build_report

    try:
        path = build_report(out_dir, with_envelope=with_envelope,
                            progress=lambda msg: err_console.print(f"[dim]{msg}[/]"))
    except CagetrackError as exc:
        _fail(str(exc))
        return
    except OSError as exc:
        _fail(f"cannot write the report to {out_dir}: {exc}")
        return
    console.print(f"report written to {path} (plots in {path.parent / 'img'})")


def main() -> None:
    """Console entry point."""
    app()


if __name__ == "__main__":
    main()
