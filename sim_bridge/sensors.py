"""Sensors: the plant's state as the vehicle would measure it, with optional noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cagetrack.errors import OutOfRangeError, require_finite
from sim_bridge.plant import LinearPlant

#: Appendix A's noise sizes (ft, rad/s, rad, ft/s) converted to SI where they carry feet.
APPENDIX_A_NOISE = {"depth_m": 0.15 / 3.28, "pitch_rad": 0.04, "pitch_rate_rad_s": 0.02,
                    "depth_rate_m_s": 0.15 / 3.28}


@dataclass
class SensorReading:
    """Measured depth, pitch, pitch rate and depth rate (SI)."""

    depth_m: float
    pitch_rad: float
    pitch_rate_rad_s: float
    depth_rate_m_s: float


class SensorModel:
    """Zero-mean Gaussian noise on each channel (standard deviations in SI units)."""

    def __init__(self, noise: dict[str, float] | None = None, seed: int = 0) -> None:
        self.noise = {k: 0.0 for k in APPENDIX_A_NOISE}
        for name, sigma in (noise or {}).items():
            if name not in self.noise:
                raise OutOfRangeError(f"unknown sensor channel {name!r}; known: {', '.join(self.noise)}")
            require_finite(**{name: sigma})
            if sigma < 0:
                raise OutOfRangeError(f"noise on {name} must be non-negative")
            self.noise[name] = float(sigma)
        self.rng = np.random.default_rng(seed)

    def read(self, plant: LinearPlant) -> SensorReading:
        """One reading of the plant now."""
        x = plant.x
        n = self.noise
        r = self.rng
        def noisy(value: float, name: str) -> float:
            return float(value + r.normal(0.0, n[name])) if n[name] > 0 else float(value)
        return SensorReading(
            depth_m=noisy(x[3], "depth_m"),
            pitch_rad=noisy(x[2], "pitch_rad"),
            pitch_rate_rad_s=noisy(x[1], "pitch_rate_rad_s"),
            depth_rate_m_s=noisy(plant.depth_rate_m_s, "depth_rate_m_s"),
        )
