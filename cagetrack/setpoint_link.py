"""The cage-setpoint path's truth impairment: a latency and a loss on the cage readings.

``[link] setpoint_latency_s``, ``setpoint_loss`` and ``seed`` of a scenario act here, at the
one place both runs share: where the cage's reading leaves the simulated cage sensor (the
in-process loop's setpoint, the sim bridge's cage link to the ground station). A reading
keeps its own stamp (when the cage was measured), so a vehicle can tell its age; it is
released at the first step at or after ``stamp + latency`` (sim time, so lockstep and
faster-than-real-time runs see the same delay), or dropped with probability ``loss``.
"""

from __future__ import annotations

from collections import deque
from typing import Generic, TypeVar

import numpy as np

from cagetrack.errors import OutOfRangeError, require_finite

T = TypeVar("T")

#: Times closer than this count as the same instant (steps are multiples of 0.125 s).
_EPS_S = 1e-9


class SetpointDelay(Generic[T]):
    """A sim-time delay line with random loss for readings stamped at their measurement time.

    Parameters
    ----------
    latency_s : float
        Delay from a reading's stamp to its release (>= 0).
    loss : float
        Probability in [0, 1] that a reading is dropped (one draw per reading, seeded).
    seed : int
    """

    def __init__(self, latency_s: float = 0.0, loss: float = 0.0, seed: int = 0) -> None:
        require_finite(latency_s=latency_s, loss=loss)
        if latency_s < 0 or not 0.0 <= loss <= 1.0:
            raise OutOfRangeError(f"setpoint latency must be >= 0 s and loss in [0, 1], got {latency_s}, {loss}")
        self.latency_s = latency_s
        self.loss = loss
        self.rng = np.random.default_rng(seed)
        self._held: deque[tuple[float, T]] = deque()
        self.dropped = 0

    def offer(self, stamp_s: float, reading: T) -> None:
        """A reading measured at ``stamp_s`` (non-decreasing) enters the path."""
        if self.loss > 0.0 and self.rng.random() < self.loss:
            self.dropped += 1
            return
        self._held.append((stamp_s + self.latency_s, reading))

    def due(self, t_s: float) -> list[T]:
        """The readings released by ``t_s``, oldest first."""
        out = []
        while self._held and self._held[0][0] <= t_s + _EPS_S:
            out.append(self._held.popleft()[1])
        return out
