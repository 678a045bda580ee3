"""``cagetrack gcs ...``: the ground station's commands in one typer app.

The station process and mission flying (:mod:`gcs.station.commands`) and the operator's
commands to vehicles, recordings and reports (:mod:`gcs.operator.commands`).
"""

from __future__ import annotations

import typer

from gcs.operator.commands import operator_app
from gcs.station.commands import station_app

gcs_app = typer.Typer(help="The ground station: relays the cage depth, commands the vehicle, records.",
                      no_args_is_help=True, add_completion=False)
for part in (station_app, operator_app):
    gcs_app.registered_commands.extend(part.registered_commands)
    gcs_app.registered_groups.extend(part.registered_groups)
