"""The oracle: the best a controller could do on a mission with perfect knowledge.

For a drawn mission the oracle flies the scenario's truth plant (its ``truth`` coefficients,
initial depth, planes lag and biases, the plant :class:`sim_bridge.plant.LinearPlant` flies,
discretised here the same way) with a discrete **preview LQ** law: the exact state, the
exact biases and the exact cage depths of the next ``preview_s`` seconds, the command
clipped to the mission's planes limit. It is the yardstick the Monte Carlo prints beside the
product and the thesis controller: what is left of its error is what the planes' authority
and an unknown future cost any controller.

The law (the classic preview-LQ result: the plant augmented with a shift register of the
future reference, one DARE solved with python-control's ``dlqr``) minimises

    J = sum_k  q_depth (z_k - r_k)^2 + r_planes (u_k - u_eq)^2

where ``u_eq`` is the planes that cancels the known biases in steady state (their
feedforward). The register holds the reference's increments ``r_{k+j} - r_{k+j-1}``,
``j = 1..Np``, and the depth enters as ``z_k - r_k``; past the horizon the reference is
taken as held at ``r_{k+Np}``. So a constant cage is tracked exactly at any horizon, and
``preview_s = 0`` is the ordinary LQ servo that knows the cage only up to now.

Horizon and weights (``benchmarks/bench_oracle.py``, ARIES, no lag): the default preview
:data:`DEFAULT_PREVIEW_S` = 3 s (the preview gains have decayed to a few per cent of the first
by then; 5 s buys little more). Only ``r_planes / q_depth`` matters, and no one weight is best:
a high gain (small ``r_planes``) tracks to a fraction of a millimetre within the planes'
authority, but a clipped high-gain loop overshoots into a limit cycle where the authority
binds. So by default each mission is flown with every weight of :data:`R_PLANES_LADDER` and
the best run over the judged window is kept (an oracle may choose with hindsight). For the
same reason each run approaches the cage on a gentle law (:data:`APPROACH_R_PLANES`) and
hands over to its own weight once near it (:data:`APPROACH_BAND_M`): started 3 m off, a
clipped high-gain law falls into a saturated limit cycle, as the thesis controller does.

Measured (bench_oracle, 3 s preview, median over seeds 1..5, % of the cage's heave std over
the last 60 s): Tp 12 s 4.5 % (Hs 0.3 m) and 21 % (Hs 0.5 m, the authority binds); Tp 15 s
0.0 and 3.1 %; Tp 20 s 0.0 %; without preview 8 to 112 %. :func:`fly_constrained`, the
exact box-constrained receding-horizon QP, lands within about 10 % of the clipped law's
figure either way: the clip costs little.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import control as ct
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from cagetrack.errors import DesignError, OutOfRangeError, require_finite
from cagetrack.scenario import Scenario
from cagetrack.vehicle import (
    LinearModel,
    VehicleCoefficients,
    bias_input_matrix,
    check_planes_lag,
    full_model,
    load_coefficients,
)

DEFAULT_PREVIEW_S = 3.0
DEFAULT_Q_DEPTH = 1.0
#: The planes weights (per rad^2, against 1 per m^2 of depth error) the oracle tries on each
#: mission, half a decade apart: from the high gain that tracks within the planes' authority
#: to the gentle one that keeps a saturated loop out of a limit cycle.
R_PLANES_LADDER = tuple(float(10.0 ** (e / 2)) for e in range(-10, 1))
#: The gentle planes weight the oracle approaches the cage with (per rad^2), and the error
#: under which it hands over to the weight flown (:func:`fly_oracle`).
APPROACH_R_PLANES = 0.1
APPROACH_BAND_M = 0.05
#: The judged window that picks the weight: the Monte Carlo's last 60 s.
DEFAULT_WINDOW_S = 60.0
#: The longest preview accepted (the augmented DARE grows with it; gains are gone long before).
MAX_PREVIEW_S = 60.0


@dataclass(frozen=True)
class TruthModel:
    """The truth plant as the oracle steps it: ``x+ = A x + B u + d``.

    States ``(w, q, theta, z)`` and, with a planes lag, the applied planes angle last
    (``applied+ = (1 - tau) applied + tau u``; the step runs on the applied angle, as
    :class:`sim_bridge.plant.LinearPlant` does).

    Attributes
    ----------
    A : ndarray, shape (n, n)
        n = 4, or 5 with a lag.
    B : ndarray, shape (n,)
    bias_B : ndarray, shape (n, 2)
        State increment per step per newton of heave force (positive down) and per N m of
        pitch moment (positive nose up), zero-order hold.
    planes_lag_tau : float or None
    """

    A: np.ndarray
    B: np.ndarray
    bias_B: np.ndarray
    planes_lag_tau: float | None

    @property
    def n(self) -> int:
        """Number of states."""
        return int(self.A.shape[0])

    def initial_state(self, depth_m: float) -> np.ndarray:
        """At rest at ``depth_m`` (planes at zero), shape (n,)."""
        x = np.zeros(self.n)
        x[3] = depth_m
        return x

    def bias_step(self, heave_force_bias_N: float = 0.0, pitch_moment_bias_Nm: float = 0.0) -> np.ndarray:
        """The state increment per step of constant biases, shape (n,)."""
        require_finite(heave_force_bias_N=heave_force_bias_N, pitch_moment_bias_Nm=pitch_moment_bias_Nm)
        return np.asarray(self.bias_B @ np.array([heave_force_bias_N, pitch_moment_bias_Nm]))

    def step(self, x: np.ndarray, planes_rad: float, bias: np.ndarray | None = None) -> np.ndarray:
        """One step from ``x`` (shape (n,)) with ``planes_rad`` commanded; ``bias`` from :meth:`bias_step`."""
        x_next: np.ndarray = self.A @ x + self.B * planes_rad
        return x_next if bias is None else x_next + bias

    def equilibrium(self, bias: np.ndarray) -> tuple[np.ndarray, float]:
        """The steady state that holds depth 0 against ``bias`` (shape (n,)), and its planes.

        Depth is a pure integrator (any depth is an equilibrium), so the steady state is
        found with ``z = 0``: solve ``(A - I) x + B u = -bias`` for the other states and ``u``.

        Returns
        -------
        x_eq : ndarray, shape (n,)
        u_eq : float
        """
        others = [i for i in range(self.n) if i != 3]
        lhs = np.column_stack([(self.A - np.eye(self.n))[:, others], self.B])
        sol = np.linalg.solve(lhs, -bias)
        x_eq = np.zeros(self.n)
        x_eq[others] = sol[:-1]
        return x_eq, float(sol[-1])


@functools.lru_cache(maxsize=256)
def truth_model(coeffs: VehicleCoefficients, dt_s: float, planes_lag_tau: float | None = None) -> TruthModel:
    """The ZOH discretisation of eq 51/52 (python-control ``c2d``), with the lag and the bias inputs (cached).

    Parameters
    ----------
    coeffs : VehicleCoefficients
        The truth.
    dt_s : float
        Step (s).
    planes_lag_tau : float or None
        Appendix C's planes lag in (0, 1]; None: the command acts at once.
    """
    require_finite(dt_s=dt_s)
    if dt_s <= 0:
        raise OutOfRangeError(f"dt_s must be positive, got {dt_s}")
    check_planes_lag(planes_lag_tau)
    full = full_model(coeffs)
    Ad, Bd = full.discretize(dt_s)
    # the biases enter eq 36 as forces beside B delta: continuous input M^-1 [e1 e2], held over the step
    forcing = bias_input_matrix(coeffs)
    _, bias_Bd = LinearModel(A=full.A, B=forcing, C=full.C, states=full.states).discretize(dt_s)
    if planes_lag_tau is None:
        return _read_only(TruthModel(A=Ad, B=Bd.ravel(), bias_B=np.asarray(bias_Bd), planes_lag_tau=None))
    A = np.zeros((5, 5))
    A[:4, :4] = Ad
    A[:4, 4] = Bd.ravel()
    A[4, 4] = 1.0 - planes_lag_tau
    B = np.zeros(5)
    B[4] = planes_lag_tau
    return _read_only(TruthModel(A=A, B=B, bias_B=np.vstack([bias_Bd, np.zeros((1, 2))]),
                                 planes_lag_tau=planes_lag_tau))


def _read_only(model: TruthModel) -> TruthModel:
    """``model`` with its arrays frozen (it is cached and shared)."""
    for arr in (model.A, model.B, model.bias_B):
        arr.setflags(write=False)
    return model


@dataclass(frozen=True)
class PreviewGains:
    """A preview-LQ law ``u_k = u_eq - state_gain (x_k - x_eq) + ref_gain r_{k..k+Np}``.

    (With ``x_eq`` at depth 0; the depth is absolute, so its gain is paid back by the
    reference gains, which sum to it.)

    Attributes
    ----------
    model : TruthModel
        The plant the law was designed for.
    preview_steps : int
        Np: the future reference samples used, ``r_{k+1} .. r_{k+Np}``, beside ``r_k``.
    state_gain : ndarray, shape (n,)
        Gain on the plant state (n = 4, or 5 with the applied planes).
    increment_gain : ndarray, shape (Np,)
        Gain on the cage's future increments ``r_{k+j} - r_{k+j-1}``, j = 1..Np (the preview
        gains proper: what a step of the cage j steps ahead does to the planes now).
    ref_gain : ndarray, shape (Np + 1,)
        The same law regrouped per ``r_k, r_{k+1}, ..., r_{k+Np}`` (m of cage depth to rad
        of planes); they sum to the depth gain ``state_gain[3]``.
    K : ndarray, shape (n + Np,)
        The DARE gain on the augmented state ``(x with z - r_k, r_{k+1} - r_k, ..., r_{k+Np} - r_{k+Np-1})``.
    A_aug : ndarray, shape (n + Np, n + Np)
    B_aug : ndarray, shape (n + Np,)
        The augmented plant the DARE was solved for.
    q_depth, r_planes, dt_s : float
    """

    model: TruthModel
    preview_steps: int
    state_gain: np.ndarray
    increment_gain: np.ndarray
    ref_gain: np.ndarray
    K: np.ndarray
    A_aug: np.ndarray
    B_aug: np.ndarray
    q_depth: float
    r_planes: float
    dt_s: float

    def closed_loop_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``A_aug - B_aug K`` (the unsaturated closed loop), shape (n + Np,)."""
        return np.asarray(np.linalg.eigvals(self.A_aug - np.outer(self.B_aug, self.K)))


def preview_lq_gains(coeffs: VehicleCoefficients, dt_s: float, preview_steps: int, q_depth: float,
                     r_planes: float, planes_lag_tau: float | None = None) -> PreviewGains:
    """The discrete preview-LQ law for the plant ``coeffs`` (cached: same inputs, same object).

    Parameters
    ----------
    coeffs : VehicleCoefficients
        The plant (the truth, for the oracle).
    dt_s : float
        Step (s).
    preview_steps : int
        Np >= 0: future reference samples known beyond the present one.
    q_depth : float
        Weight on the squared depth error (per m^2), > 0.
    r_planes : float
        Weight on the squared planes deviation from its bias-cancelling value (per rad^2), > 0.
    planes_lag_tau : float or None
        Appendix C's planes lag; None: none.

    Returns
    -------
    PreviewGains

    Raises
    ------
    NonFiniteInputError, OutOfRangeError
        A non-finite or out-of-range input.
    DesignError
        If the DARE has no stabilising solution.
    """
    require_finite(dt_s=dt_s, q_depth=q_depth, r_planes=r_planes)
    if isinstance(preview_steps, bool) or not isinstance(preview_steps, int | np.integer):
        raise OutOfRangeError(f"preview_steps must be an integer, got {preview_steps!r}")
    if preview_steps < 0 or preview_steps * dt_s > MAX_PREVIEW_S + 1e-9:
        raise OutOfRangeError(f"preview_steps must be in [0, {MAX_PREVIEW_S:g} s / dt_s], got {preview_steps}")
    if q_depth <= 0 or r_planes <= 0:
        raise OutOfRangeError(f"q_depth and r_planes must be positive, got {q_depth}, {r_planes}")
    return _gains(coeffs, float(dt_s), int(preview_steps), float(q_depth), float(r_planes),
                  None if planes_lag_tau is None else float(planes_lag_tau))


@functools.lru_cache(maxsize=1024)
def _gains(coeffs: VehicleCoefficients, dt_s: float, np_: int, q_depth: float, r_planes: float,
           planes_lag_tau: float | None) -> PreviewGains:
    model = truth_model(coeffs, dt_s, planes_lag_tau)
    n = model.n
    # The augmented plant: (x with z - r_k, then the increments r_{k+j} - r_{k+j-1}, j = 1..Np).
    A = np.zeros((n + np_, n + np_))
    A[:n, :n] = model.A  # z's column is e_z (a pure integrator), so A acts on (z - r_k) as on z
    if np_:
        A[3, n] = -1.0  # z_{k+1} - r_{k+1} = (A x)_z - r_k - (r_{k+1} - r_k)
        A[n:-1, n + 1:] = np.eye(np_ - 1)  # the increments shift; past the horizon the cage holds
    B = np.concatenate([model.B, np.zeros(np_)])
    # The register is nilpotent and costs nothing, so the augmented DARE's plant block is the
    # plant's own DARE, and its preview gains follow in closed form (the classic preview-LQ
    # result): k_inc_j = (R + B'PB)^-1 B' (A_c')^j P e, e = -e_z the increments' input,
    # A_c = A - B k_x. tests/cagetrack/test_oracle.py checks them against one DARE on A, B.
    Q = np.zeros((n, n))
    Q[3, 3] = q_depth
    Bp = model.B.reshape(-1, 1)
    try:
        k_x_2d, P, _ = ct.dlqr(model.A, Bp, Q, np.array([[r_planes]]))
    except (ValueError, np.linalg.LinAlgError, ct.ControlArgument) as exc:
        raise DesignError(f"preview LQ: no stabilising DARE solution ({exc})") from exc
    k_x = np.asarray(k_x_2d).ravel()
    P = np.asarray(P)
    k_inc = preview_increment_gains(model.A, model.B, k_x, P, r_planes, -np.eye(n)[:, 3], np_)
    K = np.concatenate([k_x, k_inc])
    # u = -k_x (x - x_eq with z - r_k) - sum_j k_inc_j (r_{k+j} - r_{k+j-1}): regroup per r_{k+m}
    ref = np.empty(np_ + 1)
    ref[0] = k_x[3] + (k_inc[0] if np_ else 0.0)
    if np_:
        ref[1:] = np.append(k_inc[1:], 0.0) - k_inc
    for arr in (K, A, B, k_x, k_inc, ref):
        arr.setflags(write=False)  # cached and shared: read-only
    return PreviewGains(model=model, preview_steps=np_, state_gain=k_x, increment_gain=k_inc, ref_gain=ref, K=K,
                        A_aug=A, B_aug=B, q_depth=q_depth, r_planes=r_planes, dt_s=dt_s)


def preview_increment_gains(A: np.ndarray, B: np.ndarray, K: np.ndarray, P: np.ndarray, r: float,
                            E: np.ndarray, preview_steps: int) -> np.ndarray:
    """The preview gains of an LQ law ``u = -K x``, ``K``, ``P`` from the DARE on ``(A, B)``, in closed form.

    The classic preview-LQ result: a known future input ``d_{k+j}`` entering as ``x+ = A x + B u + E d_k``
    (here the reference's increments) adds ``-sum_j k_j d_{k+j}`` to the law, ``k_j = (r + B'PB)^-1 B'
    (A_c')^j P E`` with ``A_c = A - B K``: the augmented DARE with a shift register of the ``d`` (nilpotent,
    cost-free) has the plant's own DARE as its plant block (tests/cagetrack/test_oracle.py checks it against
    one DARE on the augmented plant). Used by the oracle on the truth and by the product law on its design
    (``vehicle_agent.controllers.product``) on predicted cage depths.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n,)
    K : ndarray, shape (n,)
        The LQ gain.
    P : ndarray, shape (n, n)
        The DARE's solution.
    r : float
        The input's weight.
    E : ndarray, shape (n,)
        How the previewed signal enters the state.
    preview_steps : int
        Np >= 0.

    Returns
    -------
    ndarray, shape (Np,)
        ``k_j``, j = 0..Np-1, on ``d_{k+j}`` (for the oracle's increments, ``r_{k+j+1} - r_{k+j}``).
    """
    A_c = A - np.outer(B, K)
    scale = 1.0 / (r + float(B @ P @ B))
    k = np.empty(preview_steps)
    v = P @ E
    for j in range(preview_steps):
        k[j] = scale * float(B @ v)
        v = A_c.T @ v
    return k


@dataclass(frozen=True)
class OracleRun:
    """One oracle mission, sampled like the trace (row k at ``t_s[k] = k dt``, before the step).

    Attributes
    ----------
    t_s, depth_m, cage_m, planes_rad, error_m : ndarray, shape (steps,)
        Time, the truth's depth, the cage's depth, the planes commanded (clipped), depth - cage.
    preview_s : float
        The preview flown (``Np dt``).
    r_planes : float
        The planes weight flown (the one picked from the ladder, or the one given).
    saturated : ndarray of bool, shape (steps,)
        The law asked for more than the planes limit.
    planes_limit_rad : float
    """

    t_s: np.ndarray
    depth_m: np.ndarray
    cage_m: np.ndarray
    planes_rad: np.ndarray
    error_m: np.ndarray
    preview_s: float
    saturated: np.ndarray
    planes_limit_rad: float
    r_planes: float

    def rms_m(self, window_s: float) -> float:
        """RMS error over the last ``window_s`` seconds."""
        last = self.t_s >= self.t_s[-1] - window_s + 1e-9
        return float(np.sqrt(np.mean(self.error_m[last] ** 2)))


def fly_oracle(scenario: Scenario, preview_s: float = DEFAULT_PREVIEW_S, *, q_depth: float = DEFAULT_Q_DEPTH,
               r_planes: float | None = None, window_s: float = DEFAULT_WINDOW_S) -> OracleRun:
    """Fly ``scenario``'s truth plant with the clipped preview-LQ law from t = 0.

    The law knows the exact state, the exact biases and the cage's exact depths
    ``r_k .. r_{k+Np}``, ``Np = round(preview_s / dt)``; its command is clipped to
    ``scenario.planes_limit_rad``. No handoff: it tracks the cage from the first step (the
    caller judges a window, e.g. the last 60 s), approaching on a gentle law until the
    error is under :data:`APPROACH_BAND_M`. Sensor noise, the setpoint link and the
    scenario's ``[control]`` and ``[[faults]]`` are ignored (perfect knowledge).

    Parameters
    ----------
    scenario : Scenario
    preview_s : float
        Seconds of cage known ahead, in [0, :data:`MAX_PREVIEW_S`]; 0: only up to now.
    q_depth : float
        Weight on the squared depth error (per m^2); only ``r_planes / q_depth`` matters.
    r_planes : float or None
        Weight on the squared planes deviation (per rad^2). None (default): each weight of
        :data:`R_PLANES_LADDER` is flown and the run with the smallest RMS error over the
        last ``window_s`` is returned (with hindsight, as an oracle may: a high gain tracks
        best within the planes' authority, a low one keeps a saturated loop from
        overshooting into a limit cycle).
    window_s : float
        The judged window that picks the weight (ignored when ``r_planes`` is given).

    Returns
    -------
    OracleRun
    """
    require_finite(preview_s=preview_s, q_depth=q_depth, window_s=window_s)
    if not 0.0 <= preview_s <= MAX_PREVIEW_S:
        raise OutOfRangeError(f"preview_s must be in [0, {MAX_PREVIEW_S:g}] s, got {preview_s}")
    if window_s <= 0:
        raise OutOfRangeError(f"window_s must be positive, got {window_s}")
    dt = scenario.dt_s
    np_ = int(round(preview_s / dt))
    coeffs = load_coefficients(scenario.truth)
    ladder = R_PLANES_LADDER if r_planes is None else (r_planes,)
    gains = [preview_lq_gains(coeffs, dt, np_, q_depth, r, scenario.planes_lag_tau) for r in ladder]
    t = np.arange(scenario.steps + np_) * dt
    cage = np.array([scenario.cage.depth_m(float(tk)) for tk in t])
    approach = {r: preview_lq_gains(coeffs, dt, np_, q_depth, max(APPROACH_R_PLANES, r), scenario.planes_lag_tau)
                for r in ladder}  # never stiffer than the law it hands over to
    runs = [_fly(scenario, g, approach[g.r_planes], t, cage) for g in gains]
    return min(runs, key=lambda run: run.rms_m(window_s))


def _fly(scenario: Scenario, gains: PreviewGains, approach: PreviewGains, t: np.ndarray,
         cage: np.ndarray) -> OracleRun:
    """One clipped preview-LQ run; ``t`` and ``cage`` (shape (steps + Np,)) reach Np steps beyond the end.

    The run starts on the ``approach`` law and switches to ``gains`` for good at the first
    step the latter's command is within the limit with the error under
    :data:`APPROACH_BAND_M`: a clipped high-gain law started far from the cage falls into
    a saturated limit cycle (as the thesis controller does), a gentle one arrives.
    """
    model = gains.model
    np_ = gains.preview_steps
    limit = scenario.planes_limit_rad
    n_steps = scenario.steps
    bias = model.bias_step(scenario.heave_force_bias_N, scenario.pitch_moment_bias_Nm)
    x_eq, u_eq = model.equilibrium(bias)
    window = sliding_window_view(cage, np_ + 1)[:n_steps]
    k_x, k_a = gains.state_gain, approach.state_gain
    # everything of the laws but the state feedback, for every step at once
    feedforward = u_eq + k_x @ x_eq + window @ gains.ref_gain
    ff_approach = u_eq + k_a @ x_eq + window @ approach.ref_gain
    step_bias = bias if np.any(bias) else None  # as LinearPlant: the unbiased step is the bare ZOH step
    x = model.initial_state(scenario.initial_depth_m)
    depth = np.empty(n_steps)
    planes = np.empty(n_steps)
    wanted = np.empty(n_steps)
    arrived = gains is approach
    for k in range(n_steps):
        depth[k] = x[3]
        u = feedforward[k] - float(k_x @ x)
        if not arrived:
            if abs(u) <= limit and abs(x[3] - cage[k]) < APPROACH_BAND_M:
                arrived = True
            else:
                u = ff_approach[k] - float(k_a @ x)
        wanted[k] = u
        u = min(limit, max(-limit, u))
        planes[k] = u
        x = model.step(x, u, step_bias)
    cage_now = cage[:n_steps]
    return OracleRun(t_s=t[:n_steps], depth_m=depth, cage_m=cage_now, planes_rad=planes, error_m=depth - cage_now,
                     preview_s=np_ * scenario.dt_s, saturated=np.abs(wanted) > limit, planes_limit_rad=limit,
                     r_planes=gains.r_planes)


def fly_constrained(scenario: Scenario, preview_s: float = DEFAULT_PREVIEW_S, *, horizon_s: float = 5.0,
                    q_depth: float = DEFAULT_Q_DEPTH, r_planes: float = 1e-3) -> OracleRun:
    """Fly ``scenario`` with receding-horizon constrained LQ (a box-constrained QP each step): the check on the clip.

    Each step minimises the preview LQ's cost over ``horizon_s`` (the cage known
    ``preview_s`` ahead, held after), with the unconstrained law's cost-to-go ``P`` as the
    terminal cost, subject to ``|u| <= planes limit`` at every step of the horizon; the
    first move is applied. The QP is solved exactly as bounded least squares
    (``scipy.optimize.lsq_linear``, BVLS). Slow (one QP a step): for a few missions, to
    show how far the clipped law of :func:`fly_oracle` is from the constrained optimum.

    Parameters
    ----------
    scenario : Scenario
    preview_s : float
        Seconds of cage known ahead, in [0, horizon_s].
    horizon_s : float
        The optimisation horizon (s), > 0.
    q_depth, r_planes : float
        The weights, as for :func:`preview_lq_gains`.

    Returns
    -------
    OracleRun
    """
    from scipy.optimize import lsq_linear  # only this check needs it

    require_finite(preview_s=preview_s, horizon_s=horizon_s)
    if not 0.0 <= preview_s <= horizon_s <= MAX_PREVIEW_S or horizon_s <= 0:
        raise OutOfRangeError(f"need 0 <= preview_s <= horizon_s <= {MAX_PREVIEW_S:g} s, horizon_s > 0")
    dt = scenario.dt_s
    np_ = int(round(preview_s / dt))
    n_h = max(1, int(round(horizon_s / dt)))
    gains = preview_lq_gains(load_coefficients(scenario.truth), dt, 0, q_depth, r_planes, scenario.planes_lag_tau)
    model = gains.model
    n = model.n
    A, B = model.A, model.B
    _, P, _ = ct.dlqr(A, B.reshape(-1, 1), np.diag(np.eye(n)[3] * q_depth), np.array([[r_planes]]))
    w, V = np.linalg.eigh((np.asarray(P) + np.asarray(P).T) / 2)
    L_t = (V * np.sqrt(np.clip(w, 0.0, None))).T  # e' P e = |L_t e|^2
    # prediction: x_{k+i} = A^i x_k + sum_{j<i} A^(i-1-j) B u_{k+j}, i = 1..N (deviations from x_eq, u_eq)
    powers = [np.eye(n)]
    for _ in range(n_h):
        powers.append(A @ powers[-1])
    Phi = np.array([powers[i] for i in range(1, n_h + 1)])  # (N, n, n)
    Gam = np.zeros((n_h, n, n_h))
    for i in range(1, n_h + 1):
        for j in range(i):
            Gam[i - 1, :, j] = powers[i - 1 - j] @ B
    sq, sr = math.sqrt(q_depth), math.sqrt(r_planes)
    # rows: sqrt(q) (z_{k+i} - r_{k+i}), i < N; sqrt(r) u_{k+j}; L_t (x_{k+N} - r_{k+N} e_z)
    M_mat = np.vstack([sq * Gam[:-1, 3, :], sr * np.eye(n_h), L_t @ Gam[-1]])
    limit = scenario.planes_limit_rad
    n_steps = scenario.steps
    t = np.arange(n_steps + n_h + 1) * dt
    cage = np.array([scenario.cage.depth_m(float(tk)) for tk in t])
    bias = model.bias_step(scenario.heave_force_bias_N, scenario.pitch_moment_bias_Nm)
    step_bias = bias if np.any(bias) else None
    x_eq, u_eq = model.equilibrium(bias)
    bounds = (np.full(n_h, -limit - u_eq), np.full(n_h, limit - u_eq))
    e_z = np.eye(n)[3]
    x = model.initial_state(scenario.initial_depth_m)
    depth = np.empty(n_steps)
    planes = np.empty(n_steps)
    warm = np.zeros(n_h)
    for k in range(n_steps):
        depth[k] = x[3]
        ref = cage[k + np.minimum(np.arange(1, n_h + 1), np_)]  # known np_ ahead, held after
        dx = x - x_eq
        free = Phi @ dx  # (N, n): the unforced prediction
        rhs = np.concatenate([-sq * (free[:-1, 3] - ref[:-1]), np.zeros(n_h), -L_t @ (free[-1] - ref[-1] * e_z)])
        sol = lsq_linear(M_mat, rhs, bounds=bounds, method="bvls")
        warm = sol.x
        u = float(np.clip(warm[0] + u_eq, -limit, limit))
        planes[k] = u
        x = model.step(x, u, step_bias)
    cage_now = cage[:n_steps]
    return OracleRun(t_s=t[:n_steps], depth_m=depth, cage_m=cage_now, planes_rad=planes, error_m=depth - cage_now,
                     preview_s=np_ * dt, saturated=np.abs(planes) >= limit - 1e-12, planes_limit_rad=limit,
                     r_planes=r_planes)


def heave_std_m(run: OracleRun, window_s: float) -> float:
    """The cage's heave standard deviation over the last ``window_s`` of ``run`` (the staying-still yardstick)."""
    last = run.t_s >= run.t_s[-1] - window_s + 1e-9
    return float(np.std(run.cage_m[last]))


__all__ = ["APPROACH_BAND_M", "APPROACH_R_PLANES", "DEFAULT_PREVIEW_S", "DEFAULT_Q_DEPTH", "DEFAULT_WINDOW_S",
           "MAX_PREVIEW_S", "R_PLANES_LADDER", "OracleRun", "PreviewGains", "TruthModel", "fly_constrained",
           "fly_oracle", "heave_std_m", "preview_increment_gains", "preview_lq_gains",
           "truth_model"]
