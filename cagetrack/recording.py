"""Recordings read back as per-vehicle time series: the one reader of every recorded run.

Three kinds of file:

- the ground station's ``.tlog`` (MAVProxy's format: an 8-byte big-endian timestamp in
  microseconds, then the raw MAVLink frame), read with pymavlink's ``mavutil`` (its
  ``mavlogfile``): :func:`read_frames` gives the frames, :func:`read_tlogs` the series;
- the vehicle's own log (``cagetrack agent --log``, the columns of
  ``vehicle_agent/onboard_log.py``) and
- the trace CSV of ``cagetrack sim --out``, both read by :func:`read_csv_log`.

Each gives a :class:`VehicleSeries`: arrays of shape (n,) on the vehicle's own time stamps.
The rules the consumers (mission judge, run report, identification) rely on:

- Time is the vehicle's: each message's own stamp (``time_boot_ms``; SERVO_OUTPUT_RAW's
  ``time_usec`` rounded to ms), never the arrival time. Messages without a stamp
  (HEARTBEAT, STATUSTEXT) take the latest ATTITUDE stamp of the same vehicle in the same
  file; before the first ATTITUDE of a file they have no time and are only counted.
- A sample recorded twice (the same vehicle, quantity and stamp, in one file or in the
  files of a restarted ground station) counts once: the first record is kept. An event
  recorded twice (the same text at the same time) counts once.
- The cage sensor (system id 100) does not say whose cage it is: its depth goes, as
  received, to every vehicle of the recording.
- Nothing is filled in: a quantity not received at a stamp is NaN there and
  ``received[name]`` is False (a NaN that was received is True: the consumers refuse it).
"""

from __future__ import annotations

import csv
import math
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError
from cagetrack.modes import Mode

#: The numeric quantities of a :class:`VehicleSeries` (each an array of shape (n,)).
QUANTITIES = ("depth_m", "depth_rate_m_s", "pitch_rad", "pitch_rate_rad_s", "planes_rad", "servo_planes_rad",
              "cage_depth_m")
#: Sensor columns of a CSV log; ``meas_<name>`` is the sensor's reading, ``<name>`` the plant's truth.
SENSOR_COLUMNS = ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s")


class RecordingError(CagetrackError):
    """A recording cannot be read, or does not hold what is asked of it (the message says why)."""


@dataclass(frozen=True)
class Event:
    """A STATUSTEXT of the vehicle: its (assembled) text at vehicle time ``t_s``.

    ``file`` is the index of the recording it came from; ``severity`` the MAVLink severity.
    """

    t_s: float
    text: str
    severity: int = 6
    file: int = 0


@dataclass
class VehicleSeries:
    """One vehicle's recorded time series.

    Every array has shape (n,) and follows ``t_s`` (vehicle time, s, increasing, each stamp
    once). A quantity not received at a stamp is NaN there, with ``received[name]`` False.

    Attributes
    ----------
    sysid : int
        The vehicle's MAVLink system id.
    files : list of Path
        The recordings read, in order.
    t_s : ndarray, shape (n,)
    depth_m, depth_rate_m_s : ndarray, shape (n,)
        Depth and depth rate (LOCAL_POSITION_NED ``z``, ``vz``; NED, positive down).
    pitch_rad, pitch_rate_rad_s : ndarray, shape (n,)
        ATTITUDE ``pitch``, ``pitchspeed``.
    planes_rad : ndarray, shape (n,)
        The planes command (NAMED_VALUE_FLOAT ``PLANES``; a CSV's ``planes_rad``).
    servo_planes_rad : ndarray, shape (n,)
        The planes from SERVO_OUTPUT_RAW ``servo1_raw`` (1 us steps: 0.002 rad resolution).
    cage_depth_m : ndarray, shape (n,)
        The cage sensor's depth as received (LOCAL_POSITION_NED of system 100; a trace's ``cage_m``).
    mode : ndarray of str, shape (n,)
        The vehicle's mode label (HEARTBEAT ``custom_mode``; a CSV's ``mode``); "" where none.
    received : dict of str to ndarray of bool, shape (n,)
        Per quantity (and ``mode``): whether it was recorded at that stamp.
    source : ndarray of int, shape (n,)
        Index (in :attr:`files`) of the recording the vehicle's depth at that stamp came from
        (the first one that held it), else of the first record of that stamp.
    events : list of Event
        STATUSTEXT events, sorted by time.
    heartbeats : list of int
        Vehicle heartbeats per recording.
    frames : list of int
        MAVLink frames per recording (all sources; a CSV: its rows).
    measured : bool
        The values are sensor readings (False: a trace's true plant states).
    """

    sysid: int
    files: list[Path]
    t_s: np.ndarray
    depth_m: np.ndarray
    depth_rate_m_s: np.ndarray
    pitch_rad: np.ndarray
    pitch_rate_rad_s: np.ndarray
    planes_rad: np.ndarray
    servo_planes_rad: np.ndarray
    cage_depth_m: np.ndarray
    mode: np.ndarray
    received: dict[str, np.ndarray]
    source: np.ndarray
    events: list[Event] = field(default_factory=list)
    heartbeats: list[int] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)
    measured: bool = True

    @property
    def n(self) -> int:
        """Number of stamps."""
        return int(self.t_s.size)

    def count(self, name: str) -> int:
        """How many stamps have ``name`` recorded."""
        return int(np.count_nonzero(self.received[name]))

    def steps(self, *names: str) -> np.ndarray:
        """Mask, shape (n,), of the stamps at which every quantity in ``names`` was recorded."""
        mask = np.ones(self.n, dtype=bool)
        for name in names:
            mask &= self.received[name]
        return mask

    @property
    def planes_channel(self) -> str:
        """``planes_rad`` when the planes command was recorded, else ``servo_planes_rad``."""
        return "planes_rad" if self.count("planes_rad") else "servo_planes_rad"


def read_frames(path: str | Path) -> Iterator[tuple[float, Any]]:
    """(arrival time s since the epoch, message) of every frame of a ``.tlog``, read with pymavlink's mavutil.

    Frames that do not decode (bad CRC, garbage, ids outside ``common``) are skipped. A
    record cut short by a crash ends the iteration (everything before it is returned).

    Raises
    ------
    RecordingError
        The file is missing.
    """
    from pymavlink import mavutil

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"no telemetry log at {path}: give the path of a .tlog written by the ground station")
    conn = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    try:
        while True:
            msg = conn.recv_msg()
            if msg is None:
                return
            if msg.get_type() in ("BAD_DATA", "UNKNOWN"):
                continue
            yield float(getattr(msg, "_timestamp", 0.0)), msg
    finally:
        conn.close()


def heartbeat_vehicles(frames: Iterable[tuple[float, Any]]) -> list[int]:
    """System ids, sorted, that sent a vehicle's HEARTBEAT (an autopilot other than MAV_AUTOPILOT_INVALID).

    The ground station, the cage sensor and the simulator send ``MAV_AUTOPILOT_INVALID``.
    """
    return sorted({m.get_srcSystem() for _t, m in frames
                   if m.get_type() == "HEARTBEAT" and m.autopilot != 8
                   and m.get_srcSystem() not in (mm.CAGE_SYSID, mm.GCS_SYSID)})


def samples_of(msg: Any) -> list[tuple[str, int, float]]:
    """The stamped quantities of one vehicle message, as ``(quantity, stamp ms, value)``; [] for others.

    The one mapping of messages to :data:`QUANTITIES` (``docs/protocol.md``): ATTITUDE
    (``pitch_rad``, ``pitch_rate_rad_s``), LOCAL_POSITION_NED (``depth_m``, ``depth_rate_m_s``),
    NAMED_VALUE_FLOAT ``PLANES`` (``planes_rad``), SERVO_OUTPUT_RAW (``servo_planes_rad``).
    """
    kind = msg.get_type()
    if kind == "ATTITUDE":
        t_ms = int(msg.time_boot_ms)
        return [("pitch_rad", t_ms, float(msg.pitch)), ("pitch_rate_rad_s", t_ms, float(msg.pitchspeed))]
    if kind == "LOCAL_POSITION_NED":
        t_ms = int(msg.time_boot_ms)
        return [("depth_m", t_ms, float(msg.z)), ("depth_rate_m_s", t_ms, float(msg.vz))]
    if kind == "NAMED_VALUE_FLOAT" and mm.text_of(msg) == "PLANES":
        return [("planes_rad", int(msg.time_boot_ms), float(msg.value))]
    if kind == "SERVO_OUTPUT_RAW":
        return [("servo_planes_rad", int(round(msg.time_usec / 1000.0)), mm.servo_us_to_planes(msg.servo1_raw))]
    return []


class _Builder:
    """One vehicle's samples while the recordings are read (first record of a stamp kept)."""

    def __init__(self, sysid: int, n_files: int) -> None:
        self.sysid = sysid
        self.values: dict[str, dict[int, float]] = {q: {} for q in QUANTITIES if q != "cage_depth_m"}
        self.mode: dict[int, str] = {}
        self.first_file: dict[int, int] = {}
        self.depth_file: dict[int, int] = {}
        self.events: list[Event] = []
        self.heartbeats = [0] * n_files

    def put(self, name: str, t_ms: int, value: float, file: int) -> None:
        self.values[name].setdefault(t_ms, value)
        self.first_file.setdefault(t_ms, file)
        if name == "depth_m":
            self.depth_file.setdefault(t_ms, file)

    def event(self, t_ms: int, text: str, severity: int, file: int) -> None:
        t_s = t_ms / 1e3
        if not any(e.text == text and abs(e.t_s - t_s) < 1e-9 for e in self.events):
            self.events.append(Event(t_s, text, severity, file))

    def build(self, files: list[Path], frames: list[int], cage: dict[int, float]) -> VehicleSeries:
        stamps = sorted(set(self.first_file) | set(cage) | set(self.mode))
        t_s = np.array(stamps, dtype=float) / 1e3
        cols: dict[str, np.ndarray] = {}
        received: dict[str, np.ndarray] = {}
        for name in QUANTITIES:
            got = cage if name == "cage_depth_m" else self.values[name]
            received[name] = np.array([t in got for t in stamps], dtype=bool)
            cols[name] = np.array([got.get(t, math.nan) for t in stamps], dtype=float)
        received["mode"] = np.array([t in self.mode for t in stamps], dtype=bool)
        mode = np.array([self.mode.get(t, "") for t in stamps], dtype=object)
        source = np.array([self.depth_file.get(t, self.first_file.get(t, 0)) for t in stamps], dtype=int)
        events = sorted(self.events, key=lambda e: e.t_s)
        return VehicleSeries(self.sysid, list(files), t_s, mode=mode, received=received, source=source,
                             events=events, heartbeats=list(self.heartbeats), frames=list(frames),
                             **cast("dict[str, Any]", cols))


@dataclass
class Recording:
    """Every vehicle of one or more ``.tlog`` files read together (:func:`read_tlogs`)."""

    files: list[Path]
    frames: list[int]
    vehicles: dict[int, VehicleSeries]
    _cage: dict[int, float] = field(default_factory=dict, repr=False)

    def vehicle(self, sysid: int = mm.VEHICLE_SYSID) -> VehicleSeries:
        """The series of vehicle ``sysid``; one without vehicle samples if it sent nothing."""
        if sysid in self.vehicles:
            return self.vehicles[sysid]
        return _Builder(sysid, len(self.files)).build(self.files, self.frames, self._cage)


def read_tlogs(paths: Iterable[str | Path]) -> Recording:
    """Read ``.tlog`` files (one ground station's recordings, oldest first) as per-vehicle series.

    Each message's own stamp places it (see the module's rules); a sample in several files
    counts once, the first file's kept (:attr:`VehicleSeries.source`).

    Raises
    ------
    RecordingError
        No file, a missing file, or one pymavlink cannot read.
    """
    files = [Path(p) for p in paths]
    if not files:
        raise RecordingError("no .tlog recording given")
    builders: dict[int, _Builder] = {}
    cage: dict[int, float] = {}
    frames: list[int] = []
    for i, path in enumerate(files):
        n = 0
        attitude_ms: dict[int, int] = {}  # latest ATTITUDE stamp per vehicle in this file
        texts = mm.StatusTextAssembler()  # per sender, MAVLink 2 id/chunk_seq
        try:
            for _t, msg in read_frames(path):
                n += 1
                src = msg.get_srcSystem()
                kind = msg.get_type()
                if src == mm.CAGE_SYSID:
                    if kind == "LOCAL_POSITION_NED":
                        cage.setdefault(int(msg.time_boot_ms), float(msg.z))
                    continue
                if src == mm.GCS_SYSID:
                    continue
                b = builders.get(src)
                if b is None:
                    b = builders[src] = _Builder(src, len(files))
                samples = samples_of(msg)
                if samples:
                    for name, t_ms, value in samples:
                        b.put(name, t_ms, value, i)
                    if kind == "ATTITUDE":
                        attitude_ms[src] = samples[0][1]
                if kind == "HEARTBEAT":
                    b.heartbeats[i] += 1
                    if msg.autopilot != 8 and src in attitude_ms:
                        try:
                            b.mode.setdefault(attitude_ms[src], Mode(int(msg.custom_mode)).label)
                        except ValueError:
                            pass  # a mode this version does not know: not a mode sample
                elif kind == "STATUSTEXT" and src in attitude_ms:
                    for st in texts.add(msg):
                        b.event(attitude_ms[src], st.text, st.severity, i)
            for st in texts.flush():  # a text cut off by the end of the recording, as far as it got
                if st.sysid in builders and st.sysid in attitude_ms:
                    builders[st.sysid].event(attitude_ms[st.sysid], st.text, st.severity, i)
        except (OSError, ValueError, struct.error) as exc:
            if isinstance(exc, CagetrackError):
                raise
            raise RecordingError(f"cannot read MAVLink log {path}: {exc}") from exc
        frames.append(n)
    vehicles = {s: b.build(files, frames, cage) for s, b in sorted(builders.items())}
    return Recording(files, frames, vehicles, cage)


def read_csv_log(path: str | Path, use_measured: bool = True, sysid: int = mm.VEHICLE_SYSID) -> VehicleSeries:
    """Read the vehicle's own log or a trace CSV (``cagetrack sim --out``) as one vehicle's series.

    Columns: ``t_s``, ``planes_rad`` and the sensor columns ``meas_depth_m, meas_pitch_rad,
    meas_pitch_rate_rad_s, meas_depth_rate_m_s`` (the vehicle's log; a trace has them too)
    or, without them or with ``use_measured=False``, the plant's ``depth_m, pitch_rad,
    pitch_rate_rad_s, depth_rate_m_s`` (a trace). ``cage_m`` and ``mode`` are read when
    present. Every row is a sample (received); non-finite values are kept for the consumer
    to refuse. The rows are streamed: hours of 8 Hz data would not fit as lists of strings.

    Raises
    ------
    RecordingError
        Missing or unreadable file, no rows, missing columns, a non-numeric cell.
    """
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"run log not found: {p}")
    try:
        with open(p, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise RecordingError(f"{p}: empty file")
            measured = use_measured and all(f"meas_{c}" in header for c in SENSOR_COLUMNS)
            names = {"t_s": "t_s", "planes_rad": "planes_rad"}
            names.update({c: (f"meas_{c}" if measured else c) for c in SENSOR_COLUMNS})
            missing = [v for v in names.values() if v not in header]
            if missing:
                raise RecordingError(f"{p}: missing column(s) {', '.join(missing)}")
            if "cage_m" in header:
                names["cage_depth_m"] = "cage_m"
            index = {key: header.index(col) for key, col in names.items()}
            mode_col = header.index("mode") if "mode" in header else None
            values: dict[str, list[float]] = {key: [] for key in names}
            modes: list[str] = []
            for lineno, row in enumerate(reader, start=2):
                for key, j in index.items():
                    try:
                        values[key].append(float(row[j]))
                    except (IndexError, ValueError):
                        cell = row[j] if j < len(row) else "missing"
                        raise RecordingError(
                            f"{p}: row {lineno} column {names[key]}: not a number ({cell!r})") from None
                if mode_col is not None:
                    modes.append(row[mode_col] if mode_col < len(row) else "")
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"cannot read run log {p}: {exc}") from exc
    if not values["t_s"]:
        raise RecordingError(f"{p}: no data rows")
    n = len(values["t_s"])
    cols = {key: np.asarray(v, dtype=float) for key, v in values.items()}
    received = {q: np.full(n, q in cols) for q in QUANTITIES}
    received["mode"] = np.full(n, mode_col is not None)
    arrays = {q: cols.get(q, np.full(n, math.nan)) for q in QUANTITIES}
    mode = np.array(modes if mode_col is not None else [""] * n, dtype=object)
    return VehicleSeries(sysid, [p], cols["t_s"], mode=mode, received=received, source=np.zeros(n, dtype=int),
                         frames=[n], measured=measured, **cast("dict[str, Any]", arrays))


def unbroken_stretch(t_s: np.ndarray, window_s: tuple[float | None, float | None], what: str | Path) -> np.ndarray:
    """Mask, shape (n,), of the samples to keep: all of them, or the gap-free stretch holding the window.

    Telemetry lost on the link leaves gaps (a spacing over 1.5 times the median). Samples
    that must be evenly spaced over ``window_s`` (None: the first or last sample) come from
    the one unbroken stretch holding the window, the whole of it (so that filters started
    before the window see its start).

    Raises
    ------
    RecordingError
        The window crosses a gap: the message names the gaps and the longest unbroken stretch.
    """
    t = np.asarray(t_s, dtype=float)
    if t.size < 3:
        return np.ones(t.size, dtype=bool)
    dt = np.diff(t)
    step = float(np.median(dt))
    gaps = np.nonzero(dt > 1.5 * step)[0]  # a gap after sample i
    if gaps.size == 0:
        return np.ones(t.size, dtype=bool)
    edges = np.concatenate([[0], gaps + 1, [t.size]])
    stretches = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]  # [a, b)
    start = t[0] if window_s[0] is None else window_s[0]
    end = t[-1] if window_s[1] is None else window_s[1]
    tol = 0.5 * step
    for a, b in stretches:
        if start >= t[a] - tol and end <= t[b - 1] + tol:
            mask = np.zeros(t.size, dtype=bool)
            mask[a:b] = True
            return mask
    missing = int(round(float(np.sum(dt[gaps] / step - 1.0))))
    first = int(gaps[0])
    a, b = max(stretches, key=lambda s: t[s[1] - 1] - t[s[0]])
    raise RecordingError(
        f"{what}: about {missing} telemetry sample(s) missing in {gaps.size} gap(s), the first between "
        f"t = {t[first]:g} and {t[first + 1]:g} s; the samples must be evenly spaced over the "
        f"window. Longest unbroken stretch: {t[a]:g} to {t[b - 1]:g} s (give it as the window, "
        f"e.g. --window {t[a] + 10.0:g}:{t[b - 1]:g})")
