"""The one console and the one error exit of every ``cagetrack`` command."""

from __future__ import annotations

import sys
from typing import NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

# Tables stay readable when the output is a pipe or a log (no terminal: 80 columns otherwise).
console = Console(width=None if sys.stdout.isatty() else 160)
err_console = Console(stderr=True, soft_wrap=True)  # messages on one line each, greppable


def fail(message: str, hint: str = "") -> NoReturn:
    """Print an operator-facing error (and what to do) and exit 2; every command's one way out."""
    # escape: messages quote TOML tables like [expect], which rich would take for markup
    err_console.print(f"[bold red]error:[/] {escape(message)}")
    if hint:
        err_console.print(f"[dim]{escape(hint)}[/]")
    raise typer.Exit(2)


def metrics_table(title: str, rows: list[tuple[str, str]]) -> Table:
    """A two-column rich table of metric rows."""
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for label, value in rows:
        table.add_row(label, value)
    return table
