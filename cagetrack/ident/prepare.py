"""Identification data from a run log: window, planes lag, heave from depth rate (IV.B.2, Appendix C).

Pure, no I/O: :class:`RunLog` is built by :func:`cagetrack.ident.read_run_log` (through
:mod:`cagetrack.recording`) or directly from arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.signal

from cagetrack.errors import NonFiniteInputError, OutOfRangeError, require_finite
from cagetrack.ident.base import KINEMATICS, THESIS_LAG_TAU, IdentificationError


@dataclass(frozen=True)
class RunLog:
    """A logged run as the vehicle measured it; every array has shape (n,), SI units.

    ``planes_rad[k]`` is the planes command issued at ``t_s[k]`` (held over the step).
    """

    t_s: np.ndarray
    depth_m: np.ndarray
    pitch_rad: np.ndarray
    pitch_rate_rad_s: np.ndarray
    depth_rate_m_s: np.ndarray
    planes_rad: np.ndarray
    source: str = ""
    measured: bool = True

    def __post_init__(self) -> None:
        n = self.t_s.size
        for name in ("t_s", "depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s", "planes_rad"):
            arr = getattr(self, name)
            if arr.shape != (n,):
                raise IdentificationError(f"{name} has shape {arr.shape}, expected ({n},)")
            bad = np.nonzero(~np.isfinite(arr))[0]
            if bad.size:
                raise NonFiniteInputError(
                    f"{self.source or 'log'}: {name} is not finite at sample {int(bad[0]) + 1} "
                    f"(t = {self.t_s[bad[0]] if np.isfinite(self.t_s[bad[0]]) else '?'} s); "
                    f"{bad.size} bad value(s)")
        if n < 20:
            raise IdentificationError(f"{self.source or 'log'}: only {n} samples; need at least 20")
        dt = np.diff(self.t_s)
        if np.any(dt <= 0):
            raise IdentificationError(f"{self.source or 'log'}: time stamps do not increase "
                                      f"(row {int(np.argmax(dt <= 0)) + 2})")
        if np.max(np.abs(dt - np.median(dt))) > 0.01 * np.median(dt):
            raise IdentificationError(f"{self.source or 'log'}: samples are not evenly spaced "
                                      f"(dt from {dt.min():.4g} to {dt.max():.4g} s)")

    @property
    def dt_s(self) -> float:
        """Sample time (median spacing)."""
        return float(np.median(np.diff(self.t_s)))


def lag_planes(planes_rad: np.ndarray, tau: float | None = THESIS_LAG_TAU) -> np.ndarray:
    """Appendix C's planes lag ``lag(i) = (1 - tau) lag(i-1) + tau dsp(i-1)``, ``lag(0) = dsp(0)``.

    ``tau=None`` returns the commands unchanged (an actuator without lag).
    """
    dsp = np.asarray(planes_rad, dtype=float)
    if tau is None:
        return dsp.copy()
    require_finite(tau=tau)
    if not 0.0 < tau <= 1.0:
        raise OutOfRangeError(f"planes lag tau must be in (0, 1], got {tau}")
    if dsp.size == 0:
        return dsp.copy()
    # z(n) = lag(n+1) = (1 - tau) z(n-1) + tau dsp(n), started from lag(0) = dsp(0)
    z, _ = scipy.signal.lfilter([tau], [1.0, -(1.0 - tau)], dsp[:-1], zi=np.array([(1.0 - tau) * dsp[0]]))
    out = np.concatenate([dsp[:1], z])
    return out


def heave_from_depth_rate(depth_rate_m_s: np.ndarray, pitch_rad: np.ndarray, U_m_s: float,
                          kinematics: str = "linear") -> np.ndarray:
    """Heave velocity from depth rate and pitch, shape (n,).

    ``"linear"``: invert eq 36's ``zdot = w - U theta`` (the simulator's plant);
    ``"eq35"``: invert eq 35's ``zdot = w cos(theta) - U sin(theta)``.
    """
    zdot = np.asarray(depth_rate_m_s, dtype=float)
    theta = np.asarray(pitch_rad, dtype=float)
    heave: np.ndarray
    if kinematics == "linear":
        heave = zdot + U_m_s * theta
        return heave
    if kinematics == "eq35":
        heave = (zdot + U_m_s * np.sin(theta)) / np.cos(theta)
        return heave
    raise OutOfRangeError(f"kinematics must be one of {', '.join(KINEMATICS)}, got {kinematics!r}")


@dataclass(frozen=True)
class IdentData:
    """Windowed, de-meaned identification signals, shape (n,) each.

    ``means`` holds what was subtracted (keys ``w, q, theta, depth_rate, planes``);
    ``depth_m`` is the measured depth, not de-meaned (for plots).
    """

    t_s: np.ndarray
    w: np.ndarray
    q: np.ndarray
    theta: np.ndarray
    depth_rate: np.ndarray
    planes: np.ndarray
    depth_m: np.ndarray
    dt_s: float
    U_m_s: float
    window_s: tuple[float, float]
    means: dict[str, float] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t_s.size)


def parse_window(text: str) -> tuple[float | None, float | None]:
    """``"START:END"`` (seconds; either side may be empty) to a pair."""
    if ":" not in text:
        raise OutOfRangeError(f"window {text!r} must be START:END in seconds, e.g. 20:300")
    a, b = text.split(":", 1)
    try:
        start = float(a) if a.strip() else None
        end = float(b) if b.strip() else None
    except ValueError:
        raise OutOfRangeError(f"window {text!r} must be START:END in seconds, e.g. 20:300") from None
    for v in (start, end):
        if v is not None:
            require_finite(window_s=v)
    return start, end


def prepare(log: RunLog, U_m_s: float, window_s: tuple[float | None, float | None] = (None, None),
            planes_lag_tau: float | None = THESIS_LAG_TAU, kinematics: str = "linear") -> IdentData:
    """Identification signals from a run log (IV.B.2, Appendix C).

    The lag runs over the whole log (so the window starts with the actuator's real state),
    then the window is cut and every signal de-meaned over it.

    Parameters
    ----------
    log : RunLog
    U_m_s : float
        Forward speed for the heave reconstruction.
    window_s : (float or None, float or None)
        Start and end time; None means the log's first or last sample.
    planes_lag_tau : float or None
    kinematics : {"linear", "eq35"}

    Raises
    ------
    OutOfRangeError
        If the window lies outside the log or holds fewer than 20 samples.
    """
    require_finite(U_m_s=U_m_s)
    t = log.t_s
    start = t[0] if window_s[0] is None else window_s[0]
    end = t[-1] if window_s[1] is None else window_s[1]
    if start >= end:
        raise OutOfRangeError(f"window {start:g}:{end:g} s is empty (start must be before end)")
    tol = 0.5 * log.dt_s
    if start < t[0] - tol or end > t[-1] + tol:
        raise OutOfRangeError(f"window {start:g}:{end:g} s lies outside the log ({t[0]:g} to {t[-1]:g} s)")
    sel = (t >= start - 1e-9) & (t <= end + 1e-9)
    if int(sel.sum()) < 20:
        raise OutOfRangeError(f"window {start:g}:{end:g} s holds {int(sel.sum())} samples; need at least 20")
    w = heave_from_depth_rate(log.depth_rate_m_s, log.pitch_rad, U_m_s, kinematics)
    lag = lag_planes(log.planes_rad, planes_lag_tau)
    raw = {"w": w[sel], "q": log.pitch_rate_rad_s[sel], "theta": log.pitch_rad[sel],
           "depth_rate": log.depth_rate_m_s[sel], "planes": lag[sel]}
    means = {k: float(np.mean(v)) for k, v in raw.items()}
    return IdentData(
        t_s=t[sel].copy(), w=raw["w"] - means["w"], q=raw["q"] - means["q"],
        theta=raw["theta"] - means["theta"], depth_rate=raw["depth_rate"] - means["depth_rate"],
        planes=raw["planes"] - means["planes"],
        depth_m=log.depth_m[sel].copy(), dt_s=log.dt_s, U_m_s=float(U_m_s),
        window_s=(float(t[sel][0]), float(t[sel][-1])), means=means,
    )
