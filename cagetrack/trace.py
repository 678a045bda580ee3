"""The truth of a run, one row per control step: one trace type with one column list.

Two producers fill it: the in-process simulation (``cagetrack sim --out``,
``cagetrack.app.simulate``, preallocated with :func:`allocate_columns`) and the sim bridge
process (``cagetrack sim-bridge --trace``, a step at a time with :class:`TraceBuilder`). Both
write the same CSV (:data:`TRACE_COLUMNS`, in that order); ``planes_rad[k]`` is the command
held over step k.

A producer does not know every column: the sim bridge does not see the vehicle's internals
(:data:`VEHICLE_COLUMNS`), the in-process loop has no link whose latency it could time
(``sp_to_planes_s``). Such columns are listed in :attr:`Trace.unknown`; their arrays hold
the fill value (NaN, ``""`` for ``mode``, False for the flags) and their CSV cells are
empty (a known ``mode`` is never empty). A NaN in a known column is a value the producer
had (``command_m`` of a step whose controller aims at no depth, ``sp_to_planes_s`` of a step
without a reply) and is written ``nan``.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from cagetrack.errors import CagetrackError
from cagetrack.events import Event
from cagetrack.metrics import TrackingMetrics, handoff_time_s, tracking_metrics

#: The columns of every trace, in CSV order (the in-process trace's historical order first).
TRACE_COLUMNS: tuple[str, ...] = (
    "t_s", "depth_m", "command_m", "cage_m", "planes_rad", "mode", "error_m",
    "pitch_rad", "pitch_rate_rad_s", "heave_m_s", "depth_rate_m_s", "saturated",
    "xcom1", "xcom2", "meas_depth_m", "meas_pitch_rad", "meas_pitch_rate_rad_s",
    "meas_depth_rate_m_s", "late", "sp_to_planes_s", "faults",
)
#: The vehicle agent's internals: only a producer that runs the vehicle in process knows them.
VEHICLE_COLUMNS: tuple[str, ...] = ("command_m", "mode", "saturated", "xcom1", "xcom2")
#: Columns of text (one string per step).
TEXT_COLUMNS: tuple[str, ...] = ("mode", "faults")
#: Columns of flags (bool per step, ``0``/``1`` in the CSV).
FLAG_COLUMNS: tuple[str, ...] = ("saturated", "late")
#: Float columns where NaN is a value (see the module docstring); the others must be finite in a CSV read.
NAN_COLUMNS: tuple[str, ...] = ("command_m", "xcom1", "xcom2", "sp_to_planes_s",
                                # a faulted sensor sent NaN, or its frame was withheld (sim_bridge.faults)
                                "meas_depth_m", "meas_pitch_rad", "meas_pitch_rate_rad_s", "meas_depth_rate_m_s")
#: The columns every producer knows: the plant's true states and the cage, t and the planes.
TRUTH_COLUMNS: tuple[str, ...] = ("t_s", "depth_m", "cage_m", "planes_rad", "error_m", "pitch_rad",
                                  "pitch_rate_rad_s", "heave_m_s", "depth_rate_m_s")

Column = NDArray[np.float64] | NDArray[np.bool_] | NDArray[np.object_]


class TraceFileError(CagetrackError):
    """A trace CSV that cannot be read: missing, unknown columns, a cell that is not a value."""


def fill_value(column: str) -> float | bool | str:
    """What an unknown column's array holds: ``""`` for text, False for flags, NaN else."""
    if column in TEXT_COLUMNS:
        return ""
    if column in FLAG_COLUMNS:
        return False
    return float("nan")


def _dtype(column: str) -> type[np.generic]:
    if column in TEXT_COLUMNS:
        return np.object_
    if column in FLAG_COLUMNS:
        return np.bool_
    return np.float64


def allocate_columns(n: int, unknown: Iterable[str] = ()) -> dict[str, Column]:
    """Every column as an array of shape (n,): zeros (empty strings, False), the fill value where unknown.

    For producers that know the length beforehand and write step k into index k.
    """
    unknown = frozenset(unknown)
    _check_names(unknown, "unknown column")
    cols: dict[str, Column] = {}
    for c in TRACE_COLUMNS:
        value = fill_value(c) if c in unknown else "" if c in TEXT_COLUMNS else 0
        cols[c] = np.full(n, value, dtype=_dtype(c))
    return cols


def _check_names(names: Iterable[str], what: str) -> None:
    bad = sorted(set(names) - set(TRACE_COLUMNS))
    if bad:
        raise CagetrackError(f"{what}(s) {', '.join(bad)}: not among the trace columns {', '.join(TRACE_COLUMNS)}")


@dataclass(eq=False)
class Trace:
    """Time series of a run, one row per control step; ``planes_rad[k]`` is held over step k.

    Every column has shape (n,). ``depth_m`` ... ``depth_rate_m_s`` are the plant's true
    states (``pitch_rate_rad_s`` = x[1], ``pitch_rad`` = x[2], ``heave_m_s`` = x[0]);
    ``error_m`` is the vehicle's depth minus the cage's; ``command_m`` is the depth the
    active controller aimed at; ``mode`` its label; ``saturated`` the controller's flag;
    ``xcom1``, ``xcom2`` the error-space compensator's states (0 when it is not running);
    the ``meas_*`` columns are what the vehicle's sensors read (with the scenario's noise),
    i.e. what an onboard log would hold; ``late`` marks a real-time step whose reply did not
    come in time (planes held), ``sp_to_planes_s`` the wall time from sending the step's
    sensor data to the reply (NaN without a reply); ``faults`` the faults acting at the step
    (:meth:`cagetrack.faults.Fault.label`, space-separated; ``none``), as the sim bridge applied them.

    Attributes
    ----------
    unknown : frozenset of str
        Columns the producer did not know (see the module docstring).
    events : list of Event
        The vehicle's events, for producers that ran the vehicle (none in a CSV).
    """

    t_s: NDArray[np.float64]
    depth_m: NDArray[np.float64]
    command_m: NDArray[np.float64]
    cage_m: NDArray[np.float64]
    planes_rad: NDArray[np.float64]
    mode: NDArray[np.object_]
    error_m: NDArray[np.float64]
    pitch_rad: NDArray[np.float64]
    pitch_rate_rad_s: NDArray[np.float64]
    heave_m_s: NDArray[np.float64]
    depth_rate_m_s: NDArray[np.float64]
    saturated: NDArray[np.bool_]
    xcom1: NDArray[np.float64]
    xcom2: NDArray[np.float64]
    meas_depth_m: NDArray[np.float64]
    meas_pitch_rad: NDArray[np.float64]
    meas_pitch_rate_rad_s: NDArray[np.float64]
    meas_depth_rate_m_s: NDArray[np.float64]
    late: NDArray[np.bool_]
    sp_to_planes_s: NDArray[np.float64]
    faults: NDArray[np.object_]
    unknown: frozenset[str] = frozenset()
    events: list[Event] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.unknown = frozenset(self.unknown)
        _check_names(self.unknown, "unknown column")
        n = self.t_s.shape
        for c in TRACE_COLUMNS:
            shape = self[c].shape
            if len(shape) != 1 or shape != n:
                raise CagetrackError(f"trace column {c} has shape {shape}, t_s {n}: every column must be (n,)")
        for c in TEXT_COLUMNS:
            # an empty text is how an unknown column is written: a known one must say something
            if c not in self.unknown and any(v == "" for v in self[c]):
                raise CagetrackError(f"trace column {c} is known but empty at a step: give a text or list it unknown")

    def __getitem__(self, column: str) -> Column:
        """One column by name (``trace["depth_m"]`` is ``trace.depth_m``)."""
        if column not in TRACE_COLUMNS:
            raise KeyError(column)
        arr: Column = getattr(self, column)
        return arr

    def __len__(self) -> int:
        """The number of steps n."""
        return int(self.t_s.size)

    @property
    def handoff_s(self) -> float | None:
        """Time of the first hand-off event, if any."""
        return handoff_time_s(self.events)

    def metrics(self, saturated: NDArray[np.bool_] | None = None,
                handoff_s: float | None = None) -> TrackingMetrics:
        """Tracking metrics of the run.

        Parameters
        ----------
        saturated : ndarray of bool, shape (n,), optional
            Instead of the ``saturated`` column; needed when the producer did not know it
            (e.g. the sim bridge's trace with the planes at their limit).
        handoff_s : float, optional
            The hand-off time when the trace has no events (e.g. from the ground station's).

        Raises
        ------
        CagetrackError
            ``saturated`` not given and not known, or an empty trace.
        """
        if saturated is None:
            if "saturated" in self.unknown:
                raise CagetrackError("the trace does not know when the planes were saturated: pass saturated=")
            saturated = self.saturated
        if len(self) == 0:
            raise CagetrackError("an empty trace has no metrics")
        return tracking_metrics(self.t_s, self.error_m, saturated,
                                handoff_s if handoff_s is not None else self.handoff_s)

    def _texts(self, column: str) -> list[str]:
        """One column's CSV cells."""
        n = len(self)
        if column in self.unknown:
            return [""] * n
        arr = self[column]
        if column in TEXT_COLUMNS:
            return [str(v) for v in arr]
        if column in FLAG_COLUMNS:
            return ["1" if v else "0" for v in arr]
        # repr is the shortest text that reads back to the same float
        return [repr(float(v)) for v in arr]

    def write_csv(self, path: str | Path) -> None:
        """Write the trace with a header row (columns :data:`TRACE_COLUMNS`; floats as repr, exact)."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(TRACE_COLUMNS)
            w.writerows(zip(*(self._texts(c) for c in TRACE_COLUMNS), strict=True))

    @staticmethod
    def read_csv(path: str | Path) -> Trace:
        """Read a trace CSV written by :meth:`write_csv` (exactly: ``read_csv(p)`` equals the trace written).

        Columns are found by name in the header; a column the file lacks (an older file) or
        whose cells are all empty is unknown. Events are not in the CSV. With no rows,
        which columns were unknown cannot be told: only the missing ones are.

        Raises
        ------
        TraceFileError
            Missing or unreadable file, a header naming a column that is not a trace column
            or naming one twice, no ``t_s``, a short row, a cell that is not a value, a
            column empty only in part, a non-finite value where NaN is not a value.
        """
        p = Path(path)
        try:
            with open(p, newline="") as fh:
                rows = list(csv.reader(fh))
        except (OSError, UnicodeDecodeError) as exc:
            raise TraceFileError(f"cannot read trace {p}: {exc}") from exc
        if not rows:
            raise TraceFileError(f"{p}: empty file, no header")
        header, body = rows[0], rows[1:]
        bad = [h for h in header if h not in TRACE_COLUMNS]
        if bad:
            raise TraceFileError(f"{p}: column(s) {', '.join(bad)} are not trace columns")
        if len(set(header)) != len(header) or "t_s" not in header:
            raise TraceFileError(f"{p}: the header must name each column once, t_s among them: {header}")
        for lineno, r in enumerate(body, start=2):
            if len(r) != len(header):
                raise TraceFileError(f"{p}: row {lineno} has {len(r)} cells, the header {len(header)}")
        unknown = set(TRACE_COLUMNS) - set(header)
        cols = allocate_columns(len(body), unknown)
        for j, c in enumerate(header):
            cells = [r[j] for r in body]
            empty = [cell == "" for cell in cells]
            if body and all(empty):
                unknown.add(c)
                cols[c] = np.full(len(body), fill_value(c), dtype=_dtype(c))
                continue
            if any(empty):
                raise TraceFileError(f"{p}: column {c} is empty in row {empty.index(True) + 2} only")
            cols[c] = _parse(p, c, cells)
        return Trace(**cols, unknown=frozenset(unknown))  # type: ignore[arg-type]


def _parse(path: Path, column: str, cells: list[str]) -> Column:
    """One known column's cells as its array, refusing what is not a value of it."""
    if column in TEXT_COLUMNS:
        return np.array(cells, dtype=np.object_)
    if column in FLAG_COLUMNS:
        for k, cell in enumerate(cells):
            if cell not in ("0", "1"):
                raise TraceFileError(f"{path}: row {k + 2} column {column}: not 0 or 1 ({cell!r})")
        return np.array([cell == "1" for cell in cells], dtype=np.bool_)
    values = np.empty(len(cells))
    for k, cell in enumerate(cells):
        try:
            values[k] = float(cell)
        except ValueError:
            raise TraceFileError(f"{path}: row {k + 2} column {column}: not a number ({cell!r})") from None
    if column not in NAN_COLUMNS and not np.all(np.isfinite(values)):
        k = int(np.nonzero(~np.isfinite(values))[0][0])
        raise TraceFileError(f"{path}: row {k + 2} column {column}: must be finite ({cells[k]!r})")
    return values


class TraceBuilder:
    """A trace a step at a time, for producers that do not know its length (the sim bridge).

    Parameters
    ----------
    unknown : iterable of str
        The columns this producer does not know; every :meth:`append` gives all the others.
    """

    def __init__(self, unknown: Iterable[str] = ()) -> None:
        self.unknown = frozenset(unknown)
        _check_names(self.unknown, "unknown column")
        self.columns = tuple(c for c in TRACE_COLUMNS if c not in self.unknown)
        self._column_set = frozenset(self.columns)  # append() checks every step's row against it
        self._rows: list[dict[str, float | bool | str]] = []

    def __len__(self) -> int:
        """The number of steps appended."""
        return len(self._rows)

    def append(self, **row: float | bool | str) -> None:
        """Add one step: a value for each known column, by name.

        Raises
        ------
        CagetrackError
            A known column missing, or a column that is unknown or not a trace column.
        """
        if row.keys() != self._column_set:
            missing = sorted(self._column_set - row.keys())
            extra = sorted(row.keys() - self._column_set)
            raise CagetrackError(f"trace row: missing {missing}, not expected {extra}")
        self._rows.append(row)

    def build(self, events: Iterable[Event] = ()) -> Trace:
        """The trace of the steps appended so far."""
        cols = allocate_columns(len(self._rows), self.unknown)
        for c in self.columns:
            cols[c] = np.array([r[c] for r in self._rows], dtype=_dtype(c))
        return Trace(**cols, unknown=self.unknown, events=list(events))  # type: ignore[arg-type]

