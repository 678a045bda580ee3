"""The thesis's regression taken literally: eq 46 (heave) and eq 49 (pitch); pure, no I/O."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cagetrack.ident.base import COND_LIMIT, IllConditionedError
from cagetrack.ident.prepare import IdentData
from cagetrack.vehicle import VehicleCoefficients


@dataclass(frozen=True)
class RegressionFit:
    """One least-squares fit ``y = H Theta``.

    Attributes
    ----------
    theta_hat : ndarray, shape (2,)
    cond_H : float
        2-norm condition number of H (Appendix C prints ``cond(H'H) = cond_H**2``).
    rel_error_pct : float
        ``sqrt(J) / std(y) * 100`` with ``J`` the mean square residual (Appendix C).
    n : int
        Rows of H.
    """

    theta_hat: np.ndarray
    cond_H: float
    rel_error_pct: float
    n: int

    @property
    def cond_HtH(self) -> float:
        """cond(H'H), the figure Appendix C computes."""
        return self.cond_H**2


def _lstsq(y: np.ndarray, H: np.ndarray, what: str) -> RegressionFit:
    scale = np.linalg.norm(H, axis=0)
    if np.any(scale == 0.0):
        raise IllConditionedError(
            f"{what}: H is ill-conditioned (a regressor is identically zero after de-meaning): "
            "the run does not excite the model; fly depth changes (scenarios/ident-excitation.toml)")
    theta, _, rank, sv = np.linalg.lstsq(H, y, rcond=None)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if rank < H.shape[1] or cond > COND_LIMIT:
        raise IllConditionedError(
            f"{what}: H is ill-conditioned (cond {cond:.3g}, rank {rank} of {H.shape[1]}): the run does "
            "not excite the model; fly depth changes (scenarios/ident-excitation.toml)")
    resid = y - H @ theta
    J = float(np.mean(resid**2))
    sd = float(np.std(y))
    rel = math.sqrt(J) / sd * 100.0 if sd > 0 else math.inf
    return RegressionFit(theta_hat=theta, cond_H=cond, rel_error_pct=rel, n=int(y.size))


@dataclass(frozen=True)
class ThesisFit:
    """Result of eq 46 and eq 49 (thesis method).

    Attributes
    ----------
    Zw, Zq, Mw, Mq : float
        Estimates via eq 41/42 and their pitch equivalents (SI).
    heave, pitch : RegressionFit
    """

    Zw: float
    Zq: float
    Mw: float
    Mq: float
    heave: RegressionFit
    pitch: RegressionFit

    def estimates(self) -> dict[str, float]:
        """The four estimates by name."""
        return {"Zw": self.Zw, "Zq": self.Zq, "Mw": self.Mw, "Mq": self.Mq}


def fit_thesis(data: IdentData, base: VehicleCoefficients) -> ThesisFit:
    """Eq 46 and eq 49 as Appendix C codes them, solved by ``numpy.linalg.lstsq``.

    Heave: ``y = w(t+1) - Zdpl dt/Mtotw delta(t)``, ``H = [w q]``,
    ``Zw = (Theta1 - 1) Mtotw/dt``, ``Zq = Theta2 Mtotw/dt - m U`` (eq 41/42).
    Pitch: ``y = q(t+1) - Mtheta dt/Mtotp theta(t) - Mdpl dt/Mtotp delta(t)``, ``H = [w q]``,
    ``Mw = Theta1 Mtotp/dt``, ``Mq = (Theta2 - 1) Mtotp/dt``.
    ``m, Zw_dot, Iyy, Mq_dot, Zdpl, Mdpl, Mtheta`` come from ``base``; ``U`` from the data.

    Raises
    ------
    IllConditionedError
        If H is rank-deficient or its condition number exceeds :data:`COND_LIMIT`.
    """
    dt, U = data.dt_s, data.U_m_s
    mtot_w = base.m - base.Zw_dot
    mtot_p = base.Iyy - base.Mq_dot
    H = np.column_stack([data.w[:-1], data.q[:-1]])
    yw = data.w[1:] - base.Zdpl * dt / mtot_w * data.planes[:-1]
    heave = _lstsq(yw, H, "heave fit (eq 46)")
    yp = data.q[1:] - base.Mtheta * dt / mtot_p * data.theta[:-1] - base.Mdpl * dt / mtot_p * data.planes[:-1]
    pitch = _lstsq(yp, H, "pitch fit (eq 49)")
    return ThesisFit(
        Zw=(heave.theta_hat[0] - 1.0) * mtot_w / dt,
        Zq=heave.theta_hat[1] * mtot_w / dt - base.m * U,
        Mw=pitch.theta_hat[0] * mtot_p / dt,
        Mq=(pitch.theta_hat[1] - 1.0) * mtot_p / dt,
        heave=heave,
        pitch=pitch,
    )
