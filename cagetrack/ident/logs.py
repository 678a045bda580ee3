"""Run logs for the identification, read through :mod:`cagetrack.recording` (the package's one I/O module)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cagetrack import recording
from cagetrack.ident.base import IdentificationError
from cagetrack.ident.prepare import RunLog


def run_log(series: recording.VehicleSeries, mask: np.ndarray | None = None) -> RunLog:
    """The identification's view of a recorded vehicle: the samples in ``mask`` (all if None).

    The planes are the recorded command (NAMED_VALUE_FLOAT ``PLANES``, a CSV's
    ``planes_rad``), or, when none was recorded, the servo output.
    """
    sel = np.ones(series.n, dtype=bool) if mask is None else mask
    return RunLog(t_s=series.t_s[sel], depth_m=series.depth_m[sel], pitch_rad=series.pitch_rad[sel],
                  pitch_rate_rad_s=series.pitch_rate_rad_s[sel], depth_rate_m_s=series.depth_rate_m_s[sel],
                  planes_rad=getattr(series, series.planes_channel)[sel], source=str(series.files[0]),
                  measured=series.measured)


def read_run_log(path: str | Path, use_measured: bool = True,
                 window_s: tuple[float | None, float | None] = (None, None)) -> RunLog:
    """Read a run: a trace CSV (``cagetrack sim --out``, the vehicle's own log of
    ``cagetrack agent --log``) or the ground station's ``.tlog``.

    A ``.tlog`` goes to :func:`read_tlog` (with ``window_s``, which lets it skip telemetry
    gaps outside the window; a CSV is read whole).

    Parameters
    ----------
    path : str or Path
    use_measured : bool
        Use the sensor columns (``meas_*``, with the scenario's noise) when the file has
        them; otherwise, or if False, the plant's true states.
    window_s : (float or None, float or None)
        The identification window (``.tlog`` only, see :func:`read_tlog`).

    Raises
    ------
    CagetrackError
        Missing or unreadable file, missing columns, non-numeric or non-finite values.
    """
    p = Path(path)
    if not p.is_file():
        raise IdentificationError(f"run log not found: {p}")
    if p.suffix == ".tlog":
        return read_tlog(p, window_s=window_s)
    if p.suffix == ".bin":
        raise IdentificationError(f"{p}: dataflash .bin logs are not read; give a MAVLink .tlog or the "
                                  "trace CSV of `cagetrack sim SCENARIO --out trace.csv`")
    try:
        series = recording.read_csv_log(p, use_measured=use_measured)
    except recording.RecordingError as exc:
        raise IdentificationError(str(exc)) from exc
    return run_log(series)


def read_tlog(path: str | Path, sysid: int = 1,
              window_s: tuple[float | None, float | None] = (None, None)) -> RunLog:
    """Read a run from a MAVLink telemetry log (``.tlog``, as MAVProxy or the ground station record).

    Standard messages from the vehicle ``sysid`` only, joined on their ``time_boot_ms``
    (:func:`cagetrack.recording.read_tlogs`): ATTITUDE (``pitch`` rad, ``pitchspeed``
    rad/s), LOCAL_POSITION_NED (``z`` depth m, ``vz`` depth rate m/s, NED so positive
    down), and the planes command from NAMED_VALUE_FLOAT ``PLANES`` (rad) or else
    SERVO_OUTPUT_RAW ``servo1_raw`` (``(raw - 1500) / 500`` rad; 1 us steps, i.e. 0.002 rad
    resolution). These are measurements: what the vehicle's sensors read.

    A sample seen twice (the same ``time_boot_ms``) counts once. Telemetry lost on the
    link leaves gaps; the identification needs evenly spaced samples, so a log with gaps
    is refused, naming them and the longest unbroken stretch, unless ``window_s`` lies
    inside one unbroken stretch: then that whole stretch is returned (the whole of it, so
    that the planes lag of :func:`prepare` still starts before the window).

    Raises
    ------
    IdentificationError
        Unreadable file, no sample with all three quantities, or gaps across the window.
    """
    p = Path(path)
    if not p.is_file():
        raise IdentificationError(f"run log not found: {p}")
    try:
        series = recording.read_tlogs([p]).vehicle(sysid)
    except recording.RecordingError as exc:
        raise IdentificationError(str(exc)) from exc
    planes = series.planes_channel
    both = series.steps("pitch_rad", "depth_m", planes)
    if not both.any():
        found = ", ".join(f"{k} {series.count(c)}" for k, c in (("ATTITUDE", "pitch_rad"),
                                                                ("LOCAL_POSITION_NED", "depth_m"),
                                                                ("planes", planes)))
        raise IdentificationError(f"{p}: no sample of vehicle {sysid} has attitude, depth and planes "
                                  f"together ({found} messages)")
    idx = np.nonzero(both)[0]
    try:
        keep = recording.unbroken_stretch(series.t_s[idx], window_s, p)
    except recording.RecordingError as exc:
        raise IdentificationError(str(exc)) from exc
    mask = np.zeros(series.n, dtype=bool)
    mask[idx[keep]] = True
    return run_log(series, mask)
