"""The cage depth the vehicle tracks, from relayed setpoints, through gaps.

Setpoints arrive from the ground station with the time they were measured. When the
newest is older than the stale limit, the target is predicted with the controller's own
internal model of the cage (a sinusoid of the design period): mean and phase are fitted by
least squares to the last period of setpoints (:func:`sine_fit_windows`, written for arrays: the
Monte Carlo batch fits many missions' windows with it, the single vehicle its one), then
propagated. Pure: time comes in.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cagetrack.errors import require_finite


@dataclass(frozen=True)
class CageSetpoint:
    """A cage-depth setpoint: depth (m, down positive), its rate, when it was measured."""

    depth_m: float
    rate_m_s: float
    stamp_s: float

    def __post_init__(self) -> None:
        require_finite(depth_m=self.depth_m, rate_m_s=self.rate_m_s, stamp_s=self.stamp_s)


def sine_fit_windows(t_s: np.ndarray, z_m: np.ndarray, valid: np.ndarray, row: np.ndarray, lo: np.ndarray,
                     hi: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares ``mean + a cos(w t) + b sin(w t)`` (``w = 2 pi / period_s``) over windows of readings.

    Window j is row ``row[j]``'s valid readings ``lo[j] .. hi[j]`` (``hi[j]`` valid: the newest). With fewer
    than 3 readings, or spanning less than a quarter period, the fit holds the newest depth (``a = b = 0``).
    The normal equations' sums are differences of running sums along the rows (so a row's many windows cost
    one pass), solved per window.

    Parameters
    ----------
    t_s : ndarray, shape (r, n) or (1, n)
        The readings' stamps (non-decreasing along a row); one row: the same stamps for every row.
    z_m : ndarray, shape (r, n)
        The readings' depths.
    valid : ndarray of bool, shape (r, n)
        Which readings exist (a lost one is False).
    row, lo, hi : ndarray of int, shape (k,)
        Each window's row, first and last index (``lo <= hi``).
    period_s : float

    Returns
    -------
    mean_m, a_m, b_m : ndarray, shape (k,)
    """
    omega = 2.0 * math.pi / period_s
    n = z_m.shape[1]
    v = valid.astype(float)
    c = np.cos(omega * t_s)
    sn = np.sin(omega * t_s)
    zv = np.where(valid, z_m, 0.0)  # a lost reading's depth (even NaN) takes no part
    running = np.zeros((v.shape[0], n + 1))
    sums = np.empty((9, row.size))
    # the nine columns made one at a time (a batch's rows are many): reading, or reading times these factors
    for q, (base, factor) in enumerate(((v, None), (v, c), (v, sn), (v, c * c), (v, c * sn), (v, sn * sn),
                                        (zv, None), (zv, c), (zv, sn))):
        np.cumsum(base if factor is None else factor * base, axis=1, out=running[:, 1:])
        sums[q] = running[row, hi + 1] - running[row, lo]
    # the first valid reading at or after each window's start: the window's span
    first = np.where(valid, np.arange(n), n)
    first = np.minimum.accumulate(first[:, ::-1], axis=1)[:, ::-1]
    t_row = row if t_s.shape[0] > 1 else np.zeros_like(row)
    span_s = t_s[t_row, hi] - t_s[t_row, np.minimum(first[row, lo], n - 1)]
    count = np.rint(sums[0])
    fit = (count >= 3) & (span_s >= 0.25 * period_s)
    mean = z_m[row, hi].astype(float)
    a = np.zeros(row.size)
    b = np.zeros(row.size)
    if np.any(fit):
        s = sums[:, fit]
        gram = np.stack([np.stack([s[0], s[1], s[2]], -1), np.stack([s[1], s[3], s[4]], -1),
                         np.stack([s[2], s[4], s[5]], -1)], -2)  # (k', 3, 3)
        coef = np.linalg.solve(gram, np.stack([s[6], s[7], s[8]], -1)[:, :, None])[:, :, 0]
        mean[fit], a[fit], b[fit] = coef[:, 0], coef[:, 1], coef[:, 2]
    return mean, a, b


def history_length(period_s: float) -> int:
    """Setpoints a :class:`CageTarget` of ``period_s`` keeps: four periods at 8 Hz, at least 16."""
    return max(16, int(4 * period_s * 8))


class CagePredictor(Protocol):
    """What the cage target may delegate to (vehicle_agent.estimators' cage estimator)."""

    @property
    def initialised(self) -> bool: ...

    def depth_at(self, t_s: float) -> float: ...


class CageTarget:
    """Holds recent setpoints and answers the target depth at any time.

    Parameters
    ----------
    period_s : float
        Cage period of the internal model.
    stale_s : float
        Age beyond which the newest setpoint is stale and the model predicts.
    """

    def __init__(self, period_s: float, stale_s: float = 1.0) -> None:
        require_finite(period_s=period_s, stale_s=stale_s)
        self.period_s = period_s
        self.stale_s = stale_s
        self._history: deque[CageSetpoint] = deque(maxlen=history_length(period_s))
        self._fit: tuple[float, float, float] | None = None
        #: When set (LAT_COMP), the target is this estimator's prediction to the asked instant, fresh or
        #: stale: the time-stamped readings carried to when the planes act.
        self.predictor: CagePredictor | None = None

    @property
    def latest(self) -> CageSetpoint | None:
        """The newest setpoint, or None before the first."""
        return self._history[-1] if self._history else None

    @property
    def history(self) -> tuple[CageSetpoint, ...]:
        """The setpoints kept, oldest first."""
        return tuple(self._history)

    def push(self, sp: CageSetpoint) -> bool:
        """Add a setpoint; an older-than-newest one is ignored (returns False)."""
        if self._history and sp.stamp_s <= self._history[-1].stamp_s:
            return False
        self._history.append(sp)
        self._fit = None
        return True

    def is_stale(self, t_s: float) -> bool:
        """Whether no setpoint is fresh at ``t_s``."""
        sp = self.latest
        return sp is None or t_s - sp.stamp_s > self.stale_s

    def depth_at(self, t_s: float) -> float | None:
        """Target depth at ``t_s``: the setpoint itself when fresh, else the model's."""
        sp = self.latest
        if sp is None:
            return None
        if self.predictor is not None and self.predictor.initialised:
            return self.predictor.depth_at(t_s)
        age = t_s - sp.stamp_s
        if age <= 1e-9:
            return sp.depth_m
        if age <= self.stale_s:
            return sp.depth_m + sp.rate_m_s * age
        return self._predict(t_s)

    def mean_depth_m(self) -> float | None:
        """The cage's mean depth fitted to the last period of setpoints (too few: the last); None before any."""
        if not self._history:
            return None
        return self._fitted()[0]

    def shift_time(self, delta_s: float) -> None:
        """Move every setpoint's stamp by ``delta_s`` (the vehicle's time was re-based)."""
        require_finite(delta_s=delta_s)
        self._history = deque((CageSetpoint(s.depth_m, s.rate_m_s, s.stamp_s + delta_s) for s in self._history),
                              maxlen=self._history.maxlen)
        self._fit = None

    def _fitted(self) -> tuple[float, float, float]:
        if self._fit is None:
            newest = self._history[-1].stamp_s
            window = [s for s in self._history if newest - s.stamp_s <= self.period_s]
            t = np.array([[s.stamp_s for s in window]])
            z = np.array([[s.depth_m for s in window]])
            one = np.zeros(1, dtype=int)
            mean, a, b = sine_fit_windows(t, z, np.ones(t.shape, dtype=bool), one, one, one + t.shape[1] - 1,
                                          self.period_s)
            self._fit = (float(mean[0]), float(a[0]), float(b[0]))
        return self._fit

    def _predict(self, t_s: float) -> float:
        omega = 2.0 * math.pi / self.period_s
        mean, a, b = self._fitted()
        return mean + a * math.cos(omega * t_s) + b * math.sin(omega * t_s)
