"""The vehicle's state and buoyancy/trim bias from its noisy depth, pitch and pitch rate.

A discrete Kalman filter on the full linear model of the *design* coefficients (eq 51/52,
states ``(w, q, theta, z)``), discretised by zero-order hold at the sample time with the
planes as input. Heave rate ``w`` is not measured: it is estimated from depth, pitch and the
model. With ``bias=True`` two constant-but-unknown forces are appended as random walks, a
heave force ``F`` (N, positive down, i.e. heavy) and a pitch moment ``Mb`` (N m, positive nose
up). They enter eq 36 as the truth's do, ``M xdot = A x + B delta + (F, Mb, 0, 0)``, so
their continuous input matrix is ``M^-1 [e1 e2]``.

Observability: the augmented pair (6 states, depth, pitch and pitch rate measured) has full
rank 6 for the ARIES coefficients (:func:`observability_rank` checks any coefficients).
Both biases are observable together: at steady state the pitch and the depth rate pin the
heave velocity (``w = zdot + U theta``), and the heave and pitch rows of eq 36 then give ``F``
and ``Mb`` separately. The weakest direction is the heave force together with the heave: a
newton moves the heave acceleration by only ``(M^-1)[0, 0]``, about 2.6e-3 m/s^2, and a steady
newton is only 1/|Zw| = 1.3 mm/s of heave, so on Appendix A noise the heave-force estimate
settles to about 1.8 N sd (the pitch moment to 0.9 N m) and the heave error follows the
heave-force error (correlation 0.97 over a run).

The filter is the time-varying one (covariance propagated every step), so its covariance is
the error covariance whatever the sequence of updates; once the covariance stops changing
(predict followed by update, diagonal to a relative 1e-7 over 16 steps; about 430 s with the
defaults) it freezes at that steady state (python-control's ``dlqe`` solution) and each step
costs only the state arithmetic, until a predict without an update or a reset.

Use per control step::

    if not est.initialised:
        est.reset(depth, pitch, pitch_rate)   # consumes the first sample
    else:
        est.predict(planes_flown)             # the planes held over the step just flown
        est.update(depth, pitch, pitch_rate)  # or skip when the sensors are not trusted
"""

from __future__ import annotations

import functools

import control as ct
import numpy as np

from cagetrack.errors import CagetrackError, OutOfRangeError, require_finite
from cagetrack.vehicle import VehicleCoefficients, bias_input_matrix, check_planes_lag, full_model

#: Appendix A's sensor noise standard deviations, SI (the sim bridge's ``APPENDIX_A_NOISE``:
#: the thesis gives depth in feet, 0.15 ft).
DEPTH_SD_M = 0.15 / 3.28
PITCH_SD_RAD = 0.04
PITCH_RATE_SD_RAD_S = 0.02

#: Indices of the measured states (depth, pitch, pitch rate) in (w, q, theta, z, ...).
MEASURED = (3, 2, 1)

#: Relative change of the covariance under which the filter is taken as converged.
STEADY_RTOL = 1e-7

#: Predict-update cycles between two convergence checks (a check costs about a step).
CHECK_EVERY = 16

_CACHE_SIZE = 32


@functools.lru_cache(maxsize=_CACHE_SIZE)
def _discrete_model(coeffs: VehicleCoefficients, dt_s: float, bias: bool
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ad (n, n), Bd (n,), Gd (n, 2) and the trim map T (4, 2), memoised and read-only.

    ``Gd`` maps a heave force and pitch moment held over one step to the state increment
    (ZOH of ``M^-1 [e1 e2]``); with ``bias`` it is also the bias states' column block of Ad.
    ``T`` maps (F, Mb) to the steady (w, q, theta, planes) that hold depth against them.
    """
    full = full_model(coeffs)
    E = bias_input_matrix(coeffs)
    # one ZOH of the 4 states driven by (planes, F, Mb): Bd's columns are the inputs' steps
    sysd = ct.c2d(ct.ss(full.A, np.hstack([full.B, E]), np.eye(4), 0.0), dt_s, method="zoh")
    A4, B3 = np.asarray(sysd.A), np.asarray(sysd.B)
    Gd = B3[:, 1:3]
    if bias:
        Ad = np.eye(6)
        Ad[:4, :4] = A4
        Ad[:4, 4:] = Gd
        Bd = np.zeros(6)
        Bd[:4] = B3[:, 0]
        Gd6 = np.zeros((6, 2))
        Gd6[:4] = Gd
    else:
        Ad, Bd, Gd6 = A4, B3[:, 0].copy(), Gd
    # steady state: 0 = As (w, q, theta, .) + Bs delta + E b, depth free (its column is zero)
    trim_lhs = np.hstack([full.A[:, :3], full.B])
    T = -np.linalg.solve(trim_lhs, E)
    for array in (Ad, Bd, Gd6, T):
        array.flags.writeable = False
    return Ad, Bd, Gd6, T


def augmented_model(coeffs: VehicleCoefficients) -> tuple[np.ndarray, np.ndarray]:
    """The continuous augmented pair of the filter with biases.

    Returns
    -------
    A : ndarray, shape (6, 6)
        States (w, q, theta, z, F, Mb); the biases are constant (zero rows).
    C : ndarray, shape (3, 6)
        Depth, pitch, pitch rate.
    """
    full = full_model(coeffs)
    A = np.zeros((6, 6))
    A[:4, :4] = full.A
    A[:4, 4:] = bias_input_matrix(coeffs)
    C = np.zeros((3, 6))
    for row, state in enumerate(MEASURED):
        C[row, state] = 1.0
    return A, C


def observability_rank(coeffs: VehicleCoefficients) -> int:
    """Rank of python-control's observability matrix of :func:`augmented_model` (6: all observable)."""
    A, C = augmented_model(coeffs)
    return int(np.linalg.matrix_rank(ct.obsv(A, C)))


def _inverse_3x3(S: np.ndarray) -> np.ndarray:
    """Inverse of a 3x3 matrix by cofactors (several times quicker than LAPACK's call overhead)."""
    (a, b, c), (d, e, f), (g, h, i) = S.tolist()
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    if not det > 0.0:  # S = C P C^T + R with R positive definite: positive unless P is broken
        raise CagetrackError(f"innovation covariance not positive definite (det {det!r})")
    inverse = np.array([[A, c * h - b * i, b * f - c * e],
                        [B, a * i - c * g, c * d - a * f],
                        [C, b * g - a * h, a * e - b * d]])
    inverse /= det
    return inverse


class VehicleEstimator:
    """Kalman filter of the vehicle's (w, q, theta, z) and, optionally, its heave-force and pitch-moment bias.

    Parameters
    ----------
    coeffs : VehicleCoefficients
        The design coefficients (all the vehicle knows of itself).
    dt_s : float
        Step between samples (the controllers' 0.125 s).
    bias : bool
        Whether to estimate the bias states (random walks).
    depth_sd_m, pitch_sd_rad, pitch_rate_sd_rad_s : float
        Measurement noise standard deviations, positive (Appendix A's by default).
    heave_force_sd_N, pitch_moment_sd_Nm : float
        Process noise: a white disturbance force and moment, each held over a step, standing
        for what the linear design model misses (a 20 % coefficient error on ARIES is of
        order 10 N or N m at the planes' and heave's usual excursions). Non-negative.
    heave_force_walk_N_rt_s, pitch_moment_walk_Nm_rt_s : float
        Random-walk intensity of the bias states (N per square-root second, N m per
        square-root second): how fast the filter lets the trim drift. Non-negative. The
        default 0.2 settles the heave-force estimate to about 1.8 N sd on Appendix A noise
        (0.5 gives 2.8 N at little gain in depth), and the filter then follows a change of
        trim with a time constant of about a minute; a large initial variance makes the
        first convergence fast (tens of seconds).
    heave_sd0_m_s : float
        Standard deviation of the heave velocity at :meth:`reset` (not measured). Positive.
    heave_force_sd0_N, pitch_moment_sd0_Nm : float
        Standard deviations of the biases at :meth:`reset` (the trial's 0.25 m offset was
        24.5 N). Positive.
    planes_lag_tau : float or None
        The planes actuator's first-order lag per step, in (0, 1] (Appendix C's 0.5), if the
        vehicle's actuator has one: :meth:`predict` then takes the command and tracks the
        applied position (a known function of the commands, so no extra state). None
        (default): the planes act as commanded.

    Attributes
    ----------
    initialised : bool
        Whether :meth:`reset` has given the filter a first sample.
    n : int
        Number of states, 6 with the biases, else 4.
    applied_planes_rad : float
        The planes' position the next step flies on (with a lag; the actuator's state, kept
        across :meth:`reset`).
    """

    def __init__(self, coeffs: VehicleCoefficients, dt_s: float = 0.125, *, bias: bool = True,
                 depth_sd_m: float = DEPTH_SD_M, pitch_sd_rad: float = PITCH_SD_RAD,
                 pitch_rate_sd_rad_s: float = PITCH_RATE_SD_RAD_S,
                 heave_force_sd_N: float = 10.0, pitch_moment_sd_Nm: float = 10.0,
                 heave_force_walk_N_rt_s: float = 0.2, pitch_moment_walk_Nm_rt_s: float = 0.2,
                 heave_sd0_m_s: float = 0.1, heave_force_sd0_N: float = 50.0,
                 pitch_moment_sd0_Nm: float = 20.0, planes_lag_tau: float | None = None) -> None:
        require_finite(dt_s=dt_s, depth_sd_m=depth_sd_m, pitch_sd_rad=pitch_sd_rad,
                       pitch_rate_sd_rad_s=pitch_rate_sd_rad_s, heave_force_sd_N=heave_force_sd_N,
                       pitch_moment_sd_Nm=pitch_moment_sd_Nm, heave_force_walk_N_rt_s=heave_force_walk_N_rt_s,
                       pitch_moment_walk_Nm_rt_s=pitch_moment_walk_Nm_rt_s, heave_sd0_m_s=heave_sd0_m_s,
                       heave_force_sd0_N=heave_force_sd0_N, pitch_moment_sd0_Nm=pitch_moment_sd0_Nm)
        if dt_s <= 0:
            raise OutOfRangeError(f"dt_s must be positive, got {dt_s}")
        self.planes_lag_tau = check_planes_lag(planes_lag_tau)
        self.applied_planes_rad = 0.0
        for name, value in (("depth_sd_m", depth_sd_m), ("pitch_sd_rad", pitch_sd_rad),
                            ("pitch_rate_sd_rad_s", pitch_rate_sd_rad_s), ("heave_sd0_m_s", heave_sd0_m_s),
                            ("heave_force_sd0_N", heave_force_sd0_N), ("pitch_moment_sd0_Nm", pitch_moment_sd0_Nm)):
            if value <= 0:  # a zero measurement noise would make the innovation covariance singular
                raise OutOfRangeError(f"{name} must be positive, got {value}")
        for name, value in (("heave_force_sd_N", heave_force_sd_N), ("pitch_moment_sd_Nm", pitch_moment_sd_Nm),
                            ("heave_force_walk_N_rt_s", heave_force_walk_N_rt_s),
                            ("pitch_moment_walk_Nm_rt_s", pitch_moment_walk_Nm_rt_s)):
            if value < 0:
                raise OutOfRangeError(f"{name} must be non-negative, got {value}")
        self.coeffs = coeffs
        self.dt_s = float(dt_s)
        self.bias = bool(bias)
        self._Ad, self._Bd, Gd, self._T = _discrete_model(coeffs, self.dt_s, self.bias)
        self._AdT = self._Ad.T
        n = self.n = self._Ad.shape[0]
        self._Q = Gd @ np.diag([heave_force_sd_N**2, pitch_moment_sd_Nm**2]) @ Gd.T
        if self.bias:
            self._Q[4, 4] += heave_force_walk_N_rt_s**2 * self.dt_s
            self._Q[5, 5] += pitch_moment_walk_Nm_rt_s**2 * self.dt_s
        self._R = np.diag([depth_sd_m**2, pitch_sd_rad**2, pitch_rate_sd_rad_s**2])
        self._idx = np.array(MEASURED)
        self._P0_diag = np.zeros(n)
        self._P0_diag[0] = heave_sd0_m_s**2
        self._P0_diag[self._idx] = np.diag(self._R)
        if self.bias:
            self._P0_diag[4:] = (heave_force_sd0_N**2, pitch_moment_sd0_Nm**2)
        self._x = np.zeros(n)
        self._P = np.diag(self._P0_diag)
        self._y = np.zeros(3)
        self._zero_bias = np.zeros(2)
        self._K: np.ndarray | None = None  # the frozen steady gain, once converged
        self._P_prior = self._P_post = self._P
        self._diag_last: np.ndarray | None = None
        self._cycles = 0
        self._predicted = False
        self.initialised = False

    # --- state -------------------------------------------------------------------------------------
    @property
    def x_hat(self) -> np.ndarray:
        """Estimated (w, q, theta, z) now, shape (4,) (m/s, rad/s, rad, m): a copy."""
        return self._x[:4].copy()

    @property
    def bias_hat(self) -> np.ndarray:
        """Estimated (heave force N positive down, pitch moment N m nose up), shape (2,); zeros without biases."""
        return self._x[4:6].copy() if self.bias else self._zero_bias.copy()

    @property
    def depth_rate_m_s(self) -> float:
        """Estimated depth rate ``w - U theta`` (m/s, positive down), eq 35 linearised."""
        return float(self._x[0] - self.coeffs.U * self._x[2])

    @property
    def covariance(self) -> np.ndarray:
        """Error covariance of the full state (w, q, theta, z[, F, Mb]), shape (n, n): a copy."""
        return self._P.copy()

    def measured_prior(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The estimate of the measured states (depth m, pitch rad, pitch rate rad/s) and their variances, as
        floats (no copies of the state or the covariance: the innovation gate's inputs, every step)."""
        x, P = self._x, self._P
        return ((float(x[3]), float(x[2]), float(x[1])), (float(P[3, 3]), float(P[2, 2]), float(P[1, 1])))

    @property
    def steady(self) -> bool:
        """Whether the covariance has converged and the gain is frozen."""
        return self._K is not None

    # --- steps -------------------------------------------------------------------------------------
    def reset(self, depth_m: float, pitch_rad: float, pitch_rate_rad_s: float, *, keep_bias: bool = False) -> None:
        """Start from a first sample: measured states from it, heave 0, biases 0.

        Parameters
        ----------
        depth_m, pitch_rad, pitch_rate_rad_s : float
            The sample (it is consumed: do not also :meth:`update` with it).
        keep_bias : bool
            Keep the bias estimate and its variance (e.g. after a sensor outage); else zero
            and the initial variance.
        """
        require_finite(depth_m=depth_m, pitch_rad=pitch_rad, pitch_rate_rad_s=pitch_rate_rad_s)
        keep = keep_bias and self.bias and self.initialised
        old_b, old_Pb = self._x[4:].copy(), self._P[4:, 4:].copy()
        self._x[:] = 0.0
        self._x[3], self._x[2], self._x[1] = depth_m, pitch_rad, pitch_rate_rad_s
        self._P = np.diag(self._P0_diag)
        if keep:
            self._x[4:] = old_b
            self._P[4:, 4:] = old_Pb
        self._K = None
        self._diag_last = None
        self._cycles = 0
        self._predicted = False
        self.initialised = True

    def predict(self, planes_rad: float) -> None:
        """Time update over one step with ``planes_rad`` held (the planes actually applied).

        With ``planes_lag_tau`` it is the planes *command* given for the step, and the step
        flies on the actuator's lagged position (the sim bridge's Appendix C lag).
        May be called without a following :meth:`update` (sensors not trusted): the
        covariance then grows.
        """
        require_finite(planes_rad=planes_rad)
        self._require_initialised()
        tau = self.planes_lag_tau
        if tau is None:
            applied = planes_rad
        else:  # this step flies on the position reached so far; the new command starts to move it
            applied = self.applied_planes_rad
            self.applied_planes_rad = (1.0 - tau) * applied + tau * planes_rad
        x = self._Ad @ self._x
        x += self._Bd * applied
        self._x = x
        if self._K is None:
            self._P = self._Ad @ self._P @ self._AdT + self._Q
        elif self._predicted:  # a second predict in a row: leave the steady state
            self._K = None
            self._P = self._Ad @ self._P @ self._AdT + self._Q
        else:
            self._P = self._P_prior  # the steady prior (never modified in place)
        self._predicted = True

    def update(self, depth_m: float, pitch_rad: float, pitch_rate_rad_s: float) -> None:
        """Measurement update with one sample of depth (m), pitch (rad) and pitch rate (rad/s)."""
        require_finite(depth_m=depth_m, pitch_rad=pitch_rad, pitch_rate_rad_s=pitch_rate_rad_s)
        self._require_initialised()
        y = self._y
        y[0], y[1], y[2] = depth_m, pitch_rad, pitch_rate_rad_s
        idx = self._idx
        innovation = y - self._x[idx]
        if self._K is not None:
            if self._predicted:  # the steady cycle: frozen gain and covariance
                self._x += self._K @ innovation
                self._P = self._P_post
                self._predicted = False
                return
            self._K = None  # a second update at the same instant: leave the steady state
        P = self._P
        PCt = P[:, idx]
        K = PCt @ _inverse_3x3(PCt[idx] + self._R)  # K = P C^T S^-1, S = C P C^T + R
        self._x += K @ innovation
        P_post = P - K @ PCt.T  # (I - K C) P, symmetrised: rounding must not make it lopsided
        P_post += P_post.T
        P_post *= 0.5
        self._P = P_post
        if self._predicted:
            # a predict-update cycle: every CHECK_EVERY cycles, freeze once the variances stop moving
            self._cycles += 1
            phase = self._cycles % CHECK_EVERY
            if phase == CHECK_EVERY - 1:
                self._diag_last = P_post.diagonal().copy()
            elif phase == 0 and self._diag_last is not None:
                diag = P_post.diagonal()
                if np.all(np.abs(diag - self._diag_last) <= STEADY_RTOL * diag):
                    self._K, self._P_prior, self._P_post = K, P, P_post
        self._predicted = False

    # --- trim --------------------------------------------------------------------------------------
    def trim(self) -> np.ndarray:
        """Steady (w m/s, q rad/s, theta rad, planes rad) holding depth against :attr:`bias_hat`, shape (4,).

        From the design model: ``0 = As (w, q, theta, z) + Bs delta + M^-1 [e1 e2] b`` with
        ``zdot = w - U theta = 0``, i.e. docs/at-sea.md's ``Zw U theta + Zdpl delta + F = 0`` and
        ``(Mw U + Mtheta) theta + Mdpl delta + Mb = 0``.
        """
        return np.asarray(self._T @ self.bias_hat)

    def trim_planes_rad(self) -> float:
        """The planes angle that holds depth against the estimated bias at steady state (feedforward)."""
        return float(self._T[3] @ self.bias_hat)

    def trim_pitch_rad(self) -> float:
        """The pitch at which the trim planes hold depth against the estimated bias."""
        return float(self._T[2] @ self.bias_hat)

    def _require_initialised(self) -> None:
        if not self.initialised:
            raise CagetrackError("vehicle estimator not initialised: reset it from a first sample")

