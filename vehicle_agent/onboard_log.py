"""The vehicle's own log: every control step's sensor readings and planes command, as CSV.

Written on the vehicle, so it holds every step whatever the ground link drops (the
ground station's ``.tlog`` only holds what reached it, at the telemetry rate). The columns
are those of the in-process trace's sensor columns, so ``cagetrack ident VEHICLE.csv``
reads it as it reads ``cagetrack sim --out`` (``cagetrack.ident.read_run_log``):

``t_s, meas_depth_m, meas_pitch_rad, meas_pitch_rate_rad_s, meas_depth_rate_m_s,
planes_rad, mode, command_m``

``planes_rad`` is what went to the actuator at that step (the controller's command plus
any test signal, clipped); ``command_m`` is the depth command (empty when the mode has
none). A log file is created exclusively: an existing file is never written over.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from cagetrack.errors import CagetrackError
from cagetrack.modes import Mode
from cagetrack.node import Every
from vehicle_agent.context import SensorSample

COLUMNS = ("t_s", "meas_depth_m", "meas_pitch_rad", "meas_pitch_rate_rad_s", "meas_depth_rate_m_s",
           "planes_rad", "mode", "command_m")


class OnboardLog:
    """Append-only CSV of the vehicle's control steps.

    Parameters
    ----------
    path : str or Path
        Must not exist yet; its directory is created.
    flush_s : float
        Wall-clock period of flushes to the OS (a crash loses at most this much).

    Raises
    ------
    CagetrackError
        The file exists already, or cannot be created.
    """

    def __init__(self, path: str | Path, flush_s: float = 0.5) -> None:
        self.path = Path(path)
        try:
            # apart from the open: mkdir under a regular file raises FileExistsError too
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CagetrackError(f"cannot create vehicle log {self.path}: {exc}") from exc
        try:
            self._fh = open(self.path, "x", newline="")
        except FileExistsError:
            raise CagetrackError(f"vehicle log {self.path} exists already; it is never written over: "
                                 "give a new path") from None
        except OSError as exc:
            raise CagetrackError(f"cannot create vehicle log {self.path}: {exc}") from exc
        self._csv = csv.writer(self._fh)
        self._csv.writerow(COLUMNS)
        self._flush = Every(flush_s)
        self._flush.due()
        self.rows = 0

    def write(self, sample: SensorSample, planes_rad: float, mode: Mode, command_m: float | None) -> None:
        """One control step: what was sensed at ``sample.t_s`` and the planes sent for it."""
        # repr of a float round-trips exactly (float() first: a numpy scalar's repr does not parse)
        values = (sample.t_s, sample.depth_m, sample.pitch_rad, sample.pitch_rate_rad_s,
                  sample.depth_rate_m_s, planes_rad)
        command = "" if command_m is None or not math.isfinite(command_m) else repr(float(command_m))
        self._csv.writerow([*(repr(float(v)) for v in values), mode.label, command])
        self.rows += 1
        if self._flush.due():
            self._fh.flush()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()
