"""Tracking metrics of a run, shared by the simulator table and the ground-station report."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

SETTLE_BAND_M = 0.01  # "zero error": |e| under 1 cm


class _TimedEvent(Protocol):
    @property
    def kind(self) -> str: ...

    @property
    def t_s(self) -> float: ...


@dataclass(frozen=True)
class TextEvent:
    """An event known only by its text (a STATUSTEXT): ``kind`` is the text's first word."""

    t_s: float
    text: str

    @property
    def kind(self) -> str:
        """``"handoff"`` for ``"handoff: depth hold -> ..."`` (the vehicle writes ``kind: detail``)."""
        return self.text.split(":", 1)[0].split(" ", 1)[0]


def handoff_time_s(events: Iterable[_TimedEvent]) -> float | None:
    """Time of the first ``handoff`` event (vehicle time, s), or None if there was none."""
    for ev in events:
        if ev.kind == "handoff":
            return ev.t_s
    return None


@dataclass(frozen=True)
class TrackingMetrics:
    """Figures of merit of one run (SI units).

    Attributes
    ----------
    rms_last40_m, peak_last40_m : float
        RMS and peak |error| over the last 40 s.
    settle_s : float or None
        Time from which |e| stays under 1 cm to the end; None if it never does.
    saturated_share : float
        Fraction of steps whose planes command was saturated.
    handoff_s : float or None
        Time of the hand-off to cage tracking, if any.
    """

    rms_last40_m: float
    peak_last40_m: float
    settle_s: float | None
    saturated_share: float
    handoff_s: float | None = None

    @property
    def settle_after_handoff_s(self) -> float | None:
        """settle_s counted from the hand-off."""
        if self.settle_s is None or self.handoff_s is None:
            return None
        return self.settle_s - self.handoff_s

    def rows(self) -> list[tuple[str, str]]:
        """(label, value) pairs for a table."""
        def fmt(v: float | None, unit: str) -> str:
            return "never" if v is None else f"{v:.3f} {unit}".rstrip()
        rows = [
            ("RMS error, last 40 s", f"{self.rms_last40_m * 100:.3f} cm"),
            ("peak error, last 40 s", f"{self.peak_last40_m * 100:.3f} cm"),
            ("|e| < 1 cm from", fmt(self.settle_s, "s")),
            ("time saturated", f"{self.saturated_share * 100:.1f} %"),
        ]
        if self.handoff_s is not None:
            rows.insert(0, ("handoff at", fmt(self.handoff_s, "s")))
            rows.insert(3, ("|e| < 1 cm after handoff", fmt(self.settle_after_handoff_s, "s")))
        return rows


def tracking_metrics(t_s: np.ndarray, error_m: np.ndarray, saturated: np.ndarray,
                     handoff_s: float | None = None, window_s: float = 40.0) -> TrackingMetrics:
    """Compute :class:`TrackingMetrics`.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
    error_m : ndarray, shape (n,)
        Vehicle depth minus cage depth.
    saturated : ndarray of bool, shape (n,)
    handoff_s : float, optional
    window_s : float
        Length of the final window for RMS and peak.
    """
    t_s = np.asarray(t_s, dtype=float)
    err = np.abs(np.asarray(error_m, dtype=float))
    if t_s.size == 0:
        raise ValueError("no samples to compute metrics from")
    last = t_s >= t_s[-1] - window_s + 1e-9
    outside = np.nonzero(err >= SETTLE_BAND_M)[0]
    if outside.size == 0:
        settle: float | None = float(t_s[0])
    elif outside[-1] == t_s.size - 1:
        settle = None
    else:
        settle = float(t_s[outside[-1] + 1])
    return TrackingMetrics(
        rms_last40_m=float(np.sqrt(np.mean(err[last] ** 2))),
        peak_last40_m=float(np.max(err[last])),
        settle_s=settle,
        saturated_share=float(np.mean(np.asarray(saturated, dtype=bool))),
        handoff_s=handoff_s,
    )


#: Planes within this of their limit count as saturated: the planes travel as float32 on the wire
#: (0.35 rad comes back as 0.3499999940), so an exact comparison misses a command held at the limit.
PLANES_LIMIT_TOL_RAD = 1e-6


def at_planes_limit(planes_rad: np.ndarray, limit_rad: float) -> np.ndarray:
    """Whether each planes angle, shape (n,), is at its limit, for a recording without the controller's flag.

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    at_limit: np.ndarray = np.abs(np.asarray(planes_rad, dtype=float)) >= limit_rad - PLANES_LIMIT_TOL_RAD
    return at_limit
