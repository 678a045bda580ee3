"""The linear vertical-plane plant (eq 51/52), zero-order hold at the sample time."""

from __future__ import annotations

import numpy as np

from cagetrack.errors import OutOfRangeError, require_finite
from cagetrack.vehicle import VehicleCoefficients, full_model


class LinearPlant:
    """ARIES in the vertical plane: states (w, q, theta, z), planes held over each step.

    Parameters
    ----------
    coeffs : VehicleCoefficients
        The truth (may differ from the controller's design coefficients).
    dt_s : float
        Step length; the plant is discretised exactly (ZOH) for it.
    depth_m : float
        Initial depth; the vehicle starts at rest otherwise.
    planes_lag_tau : float, optional
        If given, the planes actuator lags the command as Appendix C models it:
        ``applied(k) = (1 - tau) applied(k-1) + tau command(k-1)`` (tau = 0.5 in the
        thesis). None (default): the command is applied at once, held over the step.
    """

    def __init__(self, coeffs: VehicleCoefficients, dt_s: float = 0.125, depth_m: float = 0.0,
                 planes_lag_tau: float | None = None) -> None:
        require_finite(dt_s=dt_s, depth_m=depth_m)
        if planes_lag_tau is not None:
            require_finite(planes_lag_tau=planes_lag_tau)
            if not 0.0 < planes_lag_tau <= 1.0:
                raise OutOfRangeError(f"planes_lag_tau must be in (0, 1], got {planes_lag_tau}")
        self.planes_lag_tau = planes_lag_tau
        self.applied_planes_rad = 0.0
        self.coeffs = coeffs
        self.dt_s = dt_s
        self.model = full_model(coeffs)
        self.Ad, self.Bd = self.model.discretize(dt_s)
        self._Bd = self.Bd.ravel()
        self.x = np.array([0.0, 0.0, 0.0, depth_m])
        self.t_s = 0.0
        self.steps = 0

    @property
    def depth_m(self) -> float:
        """Depth, positive down."""
        return float(self.x[3])

    @property
    def depth_rate_m_s(self) -> float:
        """zdot = w - U theta (eq 35 linearised)."""
        return float(self.x[0] - self.coeffs.U * self.x[2])

    def step(self, planes_rad: float) -> None:
        """Advance one step with ``planes_rad`` held; refuse non-finite or absurd input."""
        require_finite(planes_rad=planes_rad)
        if abs(planes_rad) > 1.0:
            raise OutOfRangeError(f"planes command {planes_rad} rad is beyond any plane's travel")
        if self.planes_lag_tau is None:
            self.applied_planes_rad = planes_rad
            self.x = self.Ad @ self.x + self._Bd * planes_rad
        else:
            # The lagged actuator: this step runs on the position reached so far, and
            # the new command only starts to move it (Appendix C's lagdsp).
            self.x = self.Ad @ self.x + self._Bd * self.applied_planes_rad
            tau = self.planes_lag_tau
            self.applied_planes_rad = (1.0 - tau) * self.applied_planes_rad + tau * planes_rad
        self.steps += 1
        self.t_s = self.steps * self.dt_s
