"""Sliding-mode depth regulator (Keller 2002 eq 18/19, Appendix A, Appendix E case 0).

    sigma = s1 (q_com - q) + s2 (theta_com - theta) + s3 (3.28 (depth_com - depth))
    delta = G (k1 q + k2 theta + eta tanh(sigma / phi)),   saturated at +-0.4 rad

with ``s = (-0.7693, -0.6385, 0.0221)``, ``k = (-0.4105, 0.1086)``, ``eta = 1``, ``phi = 0.5``.
The 3.28 factor is ft per m: the surface was designed on the Appendix A model in feet.

Leading gain G: eq 19 prints 0.4994, while Appendix A's simulation and the vehicle C code
(Appendix E) use 1.2801. We use 1.2801: it is what flew on 14 Nov 2002 and what the
thesis's own sliding-mode figures were simulated with, and on the eq 51 plant its
linearised loop's slowest pair sits at -0.125 +- 0.145j against -0.060 +- 0.112j for 0.4994
(twice the decay rate). 0.4994 stays selectable (SMC_GAIN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control as ct
import numpy as np

from cagetrack.errors import DesignError, OutOfRangeError, require_finite, require_finite_array

FT_PER_M = 3.28  # as in the vehicle C code (not 3.2808): the gains were tuned with it

#: Gains of the vehicle's FlightDepthControl case 0. The surface s is reproduced by
#: :func:`design_sliding_surface` from Appendix A's model; k and G come from the C code
#: (their design file, dive_designAires.m, is not printed in the thesis).
C_CODE_GAINS = {
    "s": (-0.7693, -0.6385, 0.0221),
    "k": (-0.4105, 0.1086),
    "gain_code": 1.2801,
    "gain_eq19": 0.4994,
}


@dataclass(frozen=True)
class SlidingModeGains:
    """Gains of eq 18/19.

    Attributes
    ----------
    s : tuple of 3 float
        Sliding surface on (q error, theta error, depth error in ft).
    k : tuple of 2 float
        Linear feedback on (q, theta).
    gain : float
        Leading gain G.
    eta : float
        Switching gain.
    phi : float
        Boundary-layer thickness.
    """

    s: tuple[float, float, float] = C_CODE_GAINS["s"]  # type: ignore[assignment]
    k: tuple[float, float] = C_CODE_GAINS["k"]  # type: ignore[assignment]
    gain: float = C_CODE_GAINS["gain_code"]  # type: ignore[assignment]
    eta: float = 1.0
    phi: float = 0.5

    def __post_init__(self) -> None:
        require_finite(s0=self.s[0], s1=self.s[1], s2=self.s[2], k0=self.k[0], k1=self.k[1],
                       gain=self.gain, eta=self.eta, phi=self.phi)
        if self.phi <= 0:
            raise OutOfRangeError(f"phi must be positive, got {self.phi}")


@dataclass
class SlidingModeOutput:
    """What one update produced (SI units)."""

    planes_rad: float
    sigma: float
    error_m: float
    saturated: bool


class SlidingModeController:
    """Appendix E case 0, pure: no I/O, no clock.

    Parameters
    ----------
    gains : SlidingModeGains
    planes_limit_rad : float
    """

    def __init__(self, gains: SlidingModeGains | None = None, planes_limit_rad: float = 0.4) -> None:
        require_finite(planes_limit_rad=planes_limit_rad)
        if planes_limit_rad <= 0:
            raise OutOfRangeError("planes_limit_rad must be positive")
        self.gains = gains or SlidingModeGains()
        self.planes_limit_rad = planes_limit_rad

    def update(self, q_rad_s: float, theta_rad: float, depth_m: float, command_m: float) -> SlidingModeOutput:
        """Planes command that regulates depth to ``command_m`` (q_com = theta_com = 0)."""
        require_finite(q_rad_s=q_rad_s, theta_rad=theta_rad, depth_m=depth_m, command_m=command_m)
        planes, sigma, raw = sliding_mode_law(self.gains, self.planes_limit_rad, q_rad_s, theta_rad, depth_m,
                                              command_m)
        return SlidingModeOutput(float(planes), float(sigma), depth_m - command_m, bool(planes != raw))

    def update_batch(self, q_rad_s: np.ndarray, theta_rad: np.ndarray, depth_m: np.ndarray,
                     command_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`update` for m vehicles at once (the same law, :func:`sliding_mode_law`).

        Parameters
        ----------
        q_rad_s, theta_rad, depth_m, command_m : ndarray, shape (m,)

        Returns
        -------
        planes_rad, sigma : ndarray, shape (m,)
        """
        q, theta, z, cmd = (np.asarray(a, dtype=float) for a in (q_rad_s, theta_rad, depth_m, command_m))
        require_finite_array("inputs", np.stack([q, theta, z, cmd]))
        planes, sigma, _ = sliding_mode_law(self.gains, self.planes_limit_rad, q, theta, z, cmd)
        return planes, sigma


def sliding_mode_law(g: SlidingModeGains, limit_rad: float, q_rad_s: Any, theta_rad: Any, depth_m: Any,
                     command_m: Any) -> tuple[Any, Any, Any]:
    """Eq 18/19, once for a vehicle (floats) and for m vehicles (ndarrays of shape (m,)) alike.

    Returns ``(planes_rad, sigma, raw_rad)`` (the command before the saturation). Floats take
    :func:`math.tanh` and arrays :func:`numpy.tanh` (they can differ in the last bit; the single
    mission keeps its results bit for bit).
    """
    err_m = command_m - depth_m  # C code: DepthError = Depth_com - Depth
    sigma = g.s[0] * (0.0 - q_rad_s) + g.s[1] * (0.0 - theta_rad) + g.s[2] * (FT_PER_M * err_m)
    tanh = np.tanh if isinstance(sigma, np.ndarray) else math.tanh
    raw: Any = g.gain * (g.k[0] * q_rad_s + g.k[1] * theta_rad + g.eta * tanh(sigma / g.phi))
    planes: Any
    if isinstance(raw, np.ndarray):
        planes = np.minimum(np.maximum(raw, -limit_rad), limit_rad)
    else:
        planes = max(-limit_rad, min(limit_rad, raw))
    return planes, sigma, raw


def design_sliding_surface(A: np.ndarray, B: np.ndarray, poles: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Sliding-surface design of section II.B (eq 16/17).

    Place the poles of ``A - B k`` (one of them at zero) and take ``s`` as the left
    eigenvector of ``Ac = A - B k`` for the zero eigenvalue, normalised to unit length
    with the sign that makes its first entry negative (the thesis's convention).

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, 1)
    poles : tuple of n float
        Must contain 0.

    Returns
    -------
    s : ndarray, shape (n,)
    k : ndarray, shape (n,)
    """
    if not any(p == 0 for p in poles):
        raise DesignError("a sliding surface needs one pole at zero")
    k = np.asarray(ct.place(A, B, poles)).ravel()
    Ac = A - B @ k.reshape(1, -1)
    eigvals, left = np.linalg.eig(Ac.T)
    s = np.real(left[:, int(np.argmin(np.abs(eigvals)))])
    s = s / np.linalg.norm(s)
    if s[0] > 0:
        s = -s
    return s, k
