"""The linear vertical-plane plant (eq 51/52), zero-order hold at the sample time."""

from __future__ import annotations

import numpy as np

from cagetrack.errors import OutOfRangeError, require_finite
from cagetrack.vehicle import LinearModel, VehicleCoefficients, bias_input_matrix, check_planes_lag, full_model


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
    heave_force_bias_N : float
        A steady net vertical force on the vehicle, positive down (heavy: weight above
        buoyancy), e.g. a trim error. It enters eq 36 as a force on the heave equation,
        ``M xdot = A x + B delta + (F, Mb, 0, 0)``: the heave row's right-hand side gains
        ``F`` beside ``Zw w + (m U + Zq) q + Zdpl delta``, the pitch row ``Mb``. So the
        continuous input matrix of the biases is ``M^-1 [e1 e2]`` (the same ``M^-1`` that
        makes ``Bs`` of eq 52 from ``B``): a newton gives ``(M^-1)[0, 0]`` m/s^2 of heave
        acceleration and, through the added-mass coupling ``Mw_dot``, ``(M^-1)[1, 0]``
        rad/s^2 of pitch acceleration. Discretised exactly (ZOH, constant over the step).
    pitch_moment_bias_Nm : float
        A steady pitch moment, positive nose up (the sense of theta), e.g. a trim moment.
    """

    def __init__(self, coeffs: VehicleCoefficients, dt_s: float = 0.125, depth_m: float = 0.0,
                 planes_lag_tau: float | None = None, heave_force_bias_N: float = 0.0,
                 pitch_moment_bias_Nm: float = 0.0) -> None:
        require_finite(dt_s=dt_s, depth_m=depth_m, heave_force_bias_N=heave_force_bias_N,
                       pitch_moment_bias_Nm=pitch_moment_bias_Nm)
        self.planes_lag_tau = check_planes_lag(planes_lag_tau)
        self.applied_planes_rad = 0.0
        self.coeffs = coeffs
        self.dt_s = dt_s
        self.model = full_model(coeffs)
        self.Ad, self.Bd = self.model.discretize(dt_s)
        self._Bd = self.Bd.ravel()
        self.heave_force_bias_N = heave_force_bias_N
        self.pitch_moment_bias_Nm = pitch_moment_bias_Nm
        self._bias_step = bias_step(coeffs, dt_s, heave_force_bias_N, pitch_moment_bias_Nm)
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
        if self._bias_step is not None:  # added only when set: the unbiased plant stays bit for bit as it was
            self.x = self.x + self._bias_step
        self.steps += 1
        self.t_s = self.steps * self.dt_s


def bias_step(coeffs: VehicleCoefficients, dt_s: float, heave_force_bias_N: float,
              pitch_moment_bias_Nm: float) -> np.ndarray | None:
    """The state increment per step of constant biases (ZOH), shape (4,); None without a bias."""
    if heave_force_bias_N == 0.0 and pitch_moment_bias_Nm == 0.0:
        return None
    full = full_model(coeffs)
    forcing = bias_input_matrix(coeffs) @ np.array([heave_force_bias_N, pitch_moment_bias_Nm])
    _, Bd = LinearModel(A=full.A, B=forcing.reshape(4, 1), C=full.C, states=full.states).discretize(dt_s)
    return np.asarray(Bd).ravel()
