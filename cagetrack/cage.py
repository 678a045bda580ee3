"""Cage motion, the truth the sim flies: the thesis's sinusoid (optionally with a drifting
period) or an irregular heave drawn from a JONSWAP spectrum.

Every model offers ``mean_m``, ``amplitude_m`` (a bound on ``|depth - mean|``),
``depth_m(t_s)`` and ``rate_m_s(t_s)``, so every consumer (the sim bridge, the in-process
simulation, the reports) takes any of them (:data:`CageModel`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from cagetrack.errors import OutOfRangeError, require_finite

#: JONSWAP harmonics span [JONSWAP_BAND[0], JONSWAP_BAND[1]] times the peak frequency: below
#: 0.5 wp the spectrum holds ~exp(-20) of the energy, above 4 wp its w^-5 tail about 0.5 %.
JONSWAP_BAND = (0.5, 4.0)


@dataclass(frozen=True)
class CageMotion:
    """Cage depth ``mean + amplitude sin(phi(t) + phase)`` (m, down positive).

    With no drift ``phi(t) = 2 pi t / period`` (the thesis's cage, computed exactly as
    before). With ``period_drift_s_per_min = d`` the period changes linearly,
    ``T(t) = period + d t / 60``, and the phase is integrated so the depth stays continuous:
    ``phi(t) = 2 pi int_0^t dt' / T(t') = (2 pi / a) ln(1 + a t / period)``, ``a = d / 60``.
    """

    mean_m: float = 3.0
    amplitude_m: float = 0.5
    period_s: float = 20.0
    phase_rad: float = 0.0
    period_drift_s_per_min: float = 0.0

    def __post_init__(self) -> None:
        require_finite(mean_m=self.mean_m, amplitude_m=self.amplitude_m, period_s=self.period_s,
                       phase_rad=self.phase_rad, period_drift_s_per_min=self.period_drift_s_per_min)
        if self.period_s <= 0 or self.amplitude_m < 0:
            raise OutOfRangeError("cage period must be positive and amplitude non-negative")

    @property
    def omega_rad_s(self) -> float:
        """Angular frequency at t = 0."""
        return 2.0 * math.pi / self.period_s

    def period_at_s(self, t_s: float) -> float:
        """The period at ``t_s``; refused where a drift has taken it to zero or below."""
        period = self.period_s + self.period_drift_s_per_min * t_s / 60.0
        if period <= 0:
            raise OutOfRangeError(f"the drifting cage period reaches {period:g} s at t = {t_s:g} s")
        return period

    def _phase(self, t_s: float) -> float:
        a = self.period_drift_s_per_min / 60.0
        if a == 0.0:
            return self.omega_rad_s * t_s + self.phase_rad
        self.period_at_s(t_s)
        return 2.0 * math.pi / a * math.log1p(a * t_s / self.period_s) + self.phase_rad

    def depth_m(self, t_s: float) -> float:
        """Cage depth at ``t_s``."""
        return self.mean_m + self.amplitude_m * math.sin(self._phase(t_s))

    def rate_m_s(self, t_s: float) -> float:
        """Cage depth rate at ``t_s``."""
        if self.period_drift_s_per_min == 0.0:
            w = self.omega_rad_s
            return self.amplitude_m * w * math.cos(w * t_s + self.phase_rad)
        return self.amplitude_m * 2.0 * math.pi / self.period_at_s(t_s) * math.cos(self._phase(t_s))


def jonswap_spectrum(omega_rad_s: np.ndarray, hs_m: Any, tp_s: Any, gamma: Any = 3.3) -> np.ndarray:
    """JONSWAP spectral density S(w) (m^2 s/rad), DNV-RP-C205 section 3.5.5.

    ``S(w) = A_g 5/16 Hs^2 wp^4 w^-5 exp(-5/4 (wp/w)^4) gamma^exp(-(w - wp)^2 / (2 s^2 wp^2))``
    with ``wp = 2 pi / Tp``, ``s = 0.07`` (w <= wp) or ``0.09``, ``A_g = 1 - 0.287 ln gamma``
    (the normalisation that keeps ``int S dw ~= Hs^2 / 16``).

    Parameters
    ----------
    omega_rad_s : ndarray, shape (n,) or (m, n)
        Positive angular frequencies (one sea's, or each of m seas' row).
    hs_m, tp_s, gamma : float, or ndarray of shape (m, 1)
        One sea, or m seas (one row each).

    Returns
    -------
    ndarray, shape of ``omega_rad_s`` broadcast with the others
    """
    w = np.asarray(omega_rad_s, dtype=float)
    wp = 2.0 * np.pi / tp_s
    sigma = np.where(w <= wp, 0.07, 0.09)
    pm = 5.0 / 16.0 * hs_m**2 * wp**4 * w**-5.0 * np.exp(-1.25 * (wp / w) ** 4)
    peak = gamma ** np.exp(-((w - wp) ** 2) / (2.0 * sigma**2 * wp**2))
    norm = 1.0 - 0.287 * (math.log(gamma) if isinstance(gamma, float | int) else np.log(gamma))
    return np.asarray(norm * pm * peak, dtype=float)


def jonswap_harmonics(hs_m: Any, tp_s: Any, gamma: Any, harmonics: int) -> tuple[np.ndarray, np.ndarray]:
    """The frequencies and amplitudes of :class:`JonswapCage`'s series, for one sea (floats: shapes
    (harmonics,)) or m seas at once (ndarrays of shape (m,): shapes (m, harmonics)), by the same operations.

    ``w_i = i dw`` for ``i`` from ``round(lo wp / dw)`` (at least 1), ``dw = (hi - lo) wp / harmonics`` across
    :data:`JONSWAP_BAND` ``= (lo, hi)`` times the peak frequency ``wp = 2 pi / Tp``; ``a_i = sqrt(2 S(w_i) dw)``.
    """
    many = np.ndim(tp_s) > 0
    if many:
        hs_m, tp_s, gamma = (np.asarray(v, dtype=float)[:, None] for v in (hs_m, tp_s, gamma))
    wp = 2.0 * math.pi / tp_s
    lo, hi = JONSWAP_BAND
    dw = (hi - lo) * wp / harmonics
    first = np.maximum(1, np.rint(lo * wp / dw)) if many else max(1, int(round(lo * wp / dw)))
    w = dw * (first + np.arange(harmonics)) if many else dw * np.arange(first, first + harmonics)
    a = np.sqrt(2.0 * jonswap_spectrum(w, hs_m, tp_s, gamma) * dw)
    return w, a


@dataclass(frozen=True)
class JonswapCage:
    """Irregular cage heave: ``mean + sum_i a_i cos(w_i t + phi_i)``, the spectrum JONSWAP.

    The spectrum is taken as the cage's own heave spectrum (a cage that follows the sea
    surface's elevation); no ship or cage heave transfer function (RAO) is modelled. The
    ``harmonics`` frequencies are equally spaced, ``w_i = i dw``, across
    :data:`JONSWAP_BAND` times the peak frequency; ``a_i = sqrt(2 S(w_i) dw)``; the
    phases are uniform in [0, 2 pi), drawn from ``seed`` (the same seed, the same sea).
    Because every ``w_i`` is a multiple of ``dw`` the series repeats after
    ``repeat_s = 2 pi / dw`` (e.g. about 1100 s at Tp 20 s with 200 harmonics); over one
    repeat its variance is exactly ``sum a_i^2 / 2 ~= Hs^2 / 16``.
    """

    mean_m: float = 3.0
    hs_m: float = 0.5
    tp_s: float = 20.0
    gamma: float = 3.3
    seed: int = 0
    harmonics: int = 200

    def __post_init__(self) -> None:
        require_finite(mean_m=self.mean_m, hs_m=self.hs_m, tp_s=self.tp_s, gamma=self.gamma)
        if self.hs_m < 0 or self.tp_s <= 0 or self.gamma < 1 or self.harmonics < 1 or self.seed < 0:
            raise OutOfRangeError("JONSWAP cage: hs_m >= 0, tp_s > 0, gamma >= 1, harmonics >= 1, seed >= 0")

    @cached_property
    def _series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(w_i, a_i, phi_i), each shape (harmonics,)."""
        w, a = jonswap_harmonics(self.hs_m, self.tp_s, self.gamma, self.harmonics)
        phi = np.random.default_rng(self.seed).uniform(0.0, 2.0 * math.pi, self.harmonics)
        return w, a, phi

    @property
    def omega_rad_s(self) -> np.ndarray:
        """The harmonics' angular frequencies, shape (harmonics,)."""
        return self._series[0]

    @property
    def harmonic_amplitudes_m(self) -> np.ndarray:
        """The harmonics' amplitudes ``sqrt(2 S(w_i) dw)``, shape (harmonics,)."""
        return self._series[1]

    @property
    def repeat_s(self) -> float:
        """The series' period ``2 pi / dw``."""
        w = self._series[0]
        return float(2.0 * math.pi / (w[1] - w[0])) if w.size > 1 else float(2.0 * math.pi / w[0])

    @property
    def amplitude_m(self) -> float:
        """A bound on ``|depth - mean|``: the sum of the harmonics' amplitudes."""
        return float(np.sum(self._series[1]))

    def depth_m(self, t_s: float) -> float:
        """Cage depth at ``t_s``."""
        w, a, phi = self._series
        return self.mean_m + float(np.dot(a, np.cos(w * t_s + phi)))

    def rate_m_s(self, t_s: float) -> float:
        """Cage depth rate at ``t_s``."""
        w, a, phi = self._series
        return float(-np.dot(a * w, np.sin(w * t_s + phi)))


#: Any cage model the sim flies.
CageModel = CageMotion | JonswapCage
