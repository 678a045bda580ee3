"""Cage motion: the thesis's sinusoid about a mean depth."""

from __future__ import annotations

import math
from dataclasses import dataclass

from cagetrack.errors import OutOfRangeError, require_finite


@dataclass(frozen=True)
class CageMotion:
    """Cage depth ``mean + amplitude sin(2 pi t / period + phase)`` (m, down positive)."""

    mean_m: float = 3.0
    amplitude_m: float = 0.5
    period_s: float = 20.0
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        require_finite(mean_m=self.mean_m, amplitude_m=self.amplitude_m, period_s=self.period_s,
                       phase_rad=self.phase_rad)
        if self.period_s <= 0 or self.amplitude_m < 0:
            raise OutOfRangeError("cage period must be positive and amplitude non-negative")

    @property
    def omega_rad_s(self) -> float:
        """Angular frequency."""
        return 2.0 * math.pi / self.period_s

    def depth_m(self, t_s: float) -> float:
        """Cage depth at ``t_s``."""
        return self.mean_m + self.amplitude_m * math.sin(self.omega_rad_s * t_s + self.phase_rad)

    def rate_m_s(self, t_s: float) -> float:
        """Cage depth rate at ``t_s``."""
        w = self.omega_rad_s
        return self.amplitude_m * w * math.cos(w * t_s + self.phase_rad)
