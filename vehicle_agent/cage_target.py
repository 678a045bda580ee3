"""The cage depth the vehicle tracks, from relayed setpoints, through gaps.

Setpoints arrive from the ground station with the time they were measured. When the
newest is older than the stale limit, the target is predicted with the controller's own
internal model of the cage (a sinusoid of the design period): mean and phase are fitted by
least squares to the last period of setpoints, then propagated. Pure: time comes in.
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
        self._history: deque[CageSetpoint] = deque(maxlen=max(16, int(4 * period_s * 8)))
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
        omega = 2.0 * math.pi / self.period_s
        if self._fit is None:
            newest = self._history[-1].stamp_s
            window = [s for s in self._history if newest - s.stamp_s <= self.period_s]
            t = np.array([s.stamp_s for s in window])
            z = np.array([s.depth_m for s in window])
            if len(window) < 3 or np.ptp(t) < 0.25 * self.period_s:
                self._fit = (float(z[-1]), 0.0, 0.0)  # too little history: hold the last depth
            else:
                H = np.column_stack([np.ones_like(t), np.cos(omega * t), np.sin(omega * t)])
                coef, *_ = np.linalg.lstsq(H, z, rcond=None)
                self._fit = (float(coef[0]), float(coef[1]), float(coef[2]))
        return self._fit

    def _predict(self, t_s: float) -> float:
        omega = 2.0 * math.pi / self.period_s
        mean, a, b = self._fitted()
        return mean + a * math.cos(omega * t_s) + b * math.sin(omega * t_s)
