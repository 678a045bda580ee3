"""Output-error fit of Zw, Zq, Mw, Mq on the exact (ZOH) model of eq 36 with its cross terms; pure, no I/O."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal

from cagetrack.ident.base import (
    COND_LIMIT,
    ESTIMATED,
    MAX_RELATIVE_STD_ERROR,
    RUNAWAY_FACTOR,
    WARN_RELATIVE_STD_ERROR,
    IllConditionedError,
    ModelMismatchError,
)
from cagetrack.ident.prepare import IdentData
from cagetrack.vehicle import VehicleCoefficients, mass_matrices


def continuous_model(base: VehicleCoefficients, p: np.ndarray, U: float) -> tuple[np.ndarray, np.ndarray]:
    """``M^-1 A`` and ``M^-1 B`` of eq 36, states (w, q, theta, z), for p = (Zw, Zq, Mw, Mq).

    Inputs: the planes, then four constants (heave force, pitch moment, pitch-rate offset,
    depth-rate offset) that stand for what de-meaning leaves in the equations; they are
    fitted, not known.
    """
    M, A, B = mass_matrices(base.replace(U=U, **dict(zip(ESTIMATED, map(float, p), strict=True))))
    return np.linalg.solve(M, A), np.linalg.solve(M, np.hstack([B, np.eye(4)]))


def zoh(As: np.ndarray, Bs: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: ``(Ad, Bd)``, shapes (..., n, n) and (..., n, m), from ``expm``.

    ``As`` (..., n, n) and ``Bs`` (..., n, m): leading axes are a stack of models, discretised in one call.
    """
    n, m = Bs.shape[-2:]
    big = np.zeros(Bs.shape[:-2] + (n + m, n + m))
    big[..., :n, :n] = As * dt
    big[..., :n, n:] = Bs * dt
    e = scipy.linalg.expm(big)
    return e[..., :n, :n], e[..., :n, n:]


def simulate_states(Ad: np.ndarray, Bd: np.ndarray, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``x(k+1) = Ad x(k) + Bd u(k)`` from ``x0``; returns shape (n_steps, n_states).

    Parameters
    ----------
    Ad : ndarray, shape (n, n)
    Bd : ndarray, shape (n, m)
    x0 : ndarray, shape (n,)
    u : ndarray, shape (n_steps, m)
    """
    steps = u.shape[0]
    lam, V = np.linalg.eig(Ad)
    if np.linalg.cond(V) < 1e8:
        # modal form: each mode is a first-order recursion, run by lfilter
        Vinv = np.linalg.inv(V)
        g = (Vinv @ (Bd @ u.T)).T  # (steps, n)
        xi0 = Vinv @ x0
        X = np.empty((steps, lam.size), dtype=complex)
        k = np.arange(steps)
        for i, li in enumerate(lam):
            forced = scipy.signal.lfilter([0.0, 1.0], [1.0, -li], g[:, i])
            X[:, i] = forced + xi0[i] * li**k
        return np.real(X @ V.T)
    out = np.empty((steps, x0.size))
    x = x0.astype(float).copy()
    for i in range(steps):
        out[i] = x
        x = Ad @ x + Bd @ u[i]
    return out


def _central_jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """d fun / d x by central differences, shape (len(fun(x)), len(x))."""
    cols = []
    for i in range(x.size):
        h = 1e-6 * max(abs(float(x[i])), 1.0)
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        cols.append((fun(xp) - fun(xm)) / (2.0 * h))
    return np.column_stack(cols)


@dataclass(frozen=True)
class OutputErrorFit:
    """Result of :func:`fit_output_error`.

    Attributes
    ----------
    Zw, Zq, Mw, Mq : float
        Estimates (SI).
    std_error : dict of str to float
        One-sigma standard errors of the four estimates (from the Jacobian).
    cond_J : float
        Condition number of the weighted Jacobian with columns scaled to unit norm.
    rel_error_pct : dict of str to float
        Per fitted channel (``depth_rate, q, theta`` and, when fitted, ``depth``):
        ``sqrt(mean(residual^2)) / std(measured) * 100``, Appendix C's definition applied
        to the simulated outputs.
    modelled : ndarray, shape (n, 4)
        Simulated (w, q, theta, z), de-meaned like the data.
    nfev : int
    poorly_determined : tuple of str
        Estimates whose standard error exceeds :data:`WARN_RELATIVE_STD_ERROR` of their value.
    """

    Zw: float
    Zq: float
    Mw: float
    Mq: float
    std_error: dict[str, float]
    cond_J: float
    rel_error_pct: dict[str, float]
    modelled: np.ndarray
    nfev: int
    poorly_determined: tuple[str, ...] = ()

    def estimates(self) -> dict[str, float]:
        """The four estimates by name."""
        return {"Zw": self.Zw, "Zq": self.Zq, "Mw": self.Mw, "Mq": self.Mq}


def fit_output_error(data: IdentData, base: VehicleCoefficients,
                     initial: dict[str, float] | None = None, use_depth: bool = True,
                     max_rel_std_error: float = MAX_RELATIVE_STD_ERROR) -> OutputErrorFit:
    """Fit Zw, Zq, Mw, Mq with the exact ZOH model of eq 36 (cross terms known).

    The model is simulated from the (lagged, de-meaned) planes and fitted to the measured
    depth rate (modelled as ``w - U theta``, eq 36), pitch rate, pitch and depth with
    ``scipy.optimize.least_squares``. Besides the four parameters the fit estimates the
    initial state (4) and four constant inputs (what de-meaning leaves in the equations).
    Each channel is weighted by the inverse of its residual spread (first by the measured
    spread), which is maximum likelihood for independent white sensor noise.

    Depth matters for Mw. Heave is slaved to pitch rate (``Zdpl`` is small), so in the
    rate channels ``Mw w`` looks almost like a 2 % change of ``Mq q``. Depth integrates
    ``w - U theta``: the slow part of the planes' effect on the depth rate, where
    ``Mw w`` shifts the pitch the planes hold against the small ``Mtheta``, builds up in
    depth over tens of seconds. With Appendix A noise this cuts Mw's standard error about
    3.5 times (Mq's 5, Zw's and Zq's 2; docs/ident.md). The fit first runs without depth (a
    nearby start), then with it.

    Parameters
    ----------
    data : IdentData
    base : VehicleCoefficients
        Fixed values: ``m, Zw_dot, Zq_dot, Iyy, Mq_dot, Mw_dot, Zdpl, Mdpl, Mtheta``; its
        ``Zw, Zq, Mw, Mq`` seed the iteration unless ``initial`` is given.
    initial : dict, optional
        Starting values for some of Zw, Zq, Mw, Mq.
    use_depth : bool
        Fit the depth channel too (default); False fits the rates and pitch only.
    max_rel_std_error : float
        The refusal threshold (default :data:`MAX_RELATIVE_STD_ERROR`); ``inf`` measures
        without refusing (the noise benchmark).

    Raises
    ------
    ModelMismatchError
        If an estimate ends more than :data:`RUNAWAY_FACTOR` times its starting value.
    IllConditionedError
        If the Jacobian is rank-deficient, its condition exceeds :data:`COND_LIMIT`, or an
        estimate's standard error exceeds :data:`MAX_RELATIVE_STD_ERROR` of the smaller of
        its value and its base value.
    """
    U, dt = data.U_m_s, data.dt_s
    p0 = np.array([(initial or {}).get(k, getattr(base, k)) for k in ESTIMATED], dtype=float)
    pscale = np.maximum(np.abs(p0), 1.0)
    depth = data.depth_m - np.mean(data.depth_m)
    # Fitted channels: the sensors' own, whose noises are independent (the derived w
    # carries the pitch noise too).
    Y = np.column_stack([data.depth_rate, data.q, data.theta, depth])
    S = np.column_stack([data.w, data.q, data.theta, depth])
    u = np.column_stack([data.planes, np.ones((data.n, 4))])
    if np.all(Y[:, :3] == 0.0):
        raise IllConditionedError(
            "output-error fit: the measured states are constant; H is ill-conditioned and the run "
            "does not excite the model; fly depth changes (scenarios/ident-excitation.toml)")
    sstd = np.maximum(np.std(S, axis=0), 1e-12)
    ystd = np.maximum(np.std(Y, axis=0), 1e-12)
    n_par = 4 + 4 + 4

    def states(x: np.ndarray) -> np.ndarray:
        p = x[:4] * pscale
        As, Bs = continuous_model(base, p, U)
        Ad, Bd = zoh(As, Bs, dt)
        Bd = Bd.copy()
        Bd[:, 1:] *= x[8:12]
        return simulate_states(Ad, Bd, x[4:8] * sstd, u)

    def outputs(xs: np.ndarray) -> np.ndarray:
        return np.column_stack([xs[:, 0] - U * xs[:, 2], xs[:, 1], xs[:, 2], xs[:, 3]])

    def sim(x: np.ndarray) -> np.ndarray:
        return outputs(states(x))

    weights = 1.0 / ystd

    def residual(x: np.ndarray) -> np.ndarray:
        # a trial step may make the model unstable; a big finite misfit sends it back
        with np.errstate(over="ignore", invalid="ignore"):
            r = ((sim(x) - Y) * weights).ravel()
        clipped: np.ndarray = np.clip(np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6), -1e6, 1e6)
        return clipped

    def solve(x_start: np.ndarray) -> scipy.optimize.OptimizeResult:
        return scipy.optimize.least_squares(residual, x_start, x_scale="jac", method="trf",
                                            xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400)

    def reweight(x: np.ndarray, depth_on: bool) -> np.ndarray:
        spread = np.std(sim(x) - Y, axis=0)
        w: np.ndarray = 1.0 / np.maximum(spread, 1e-6 * ystd)
        if not depth_on:
            w[3] = 0.0
        return w

    x0 = np.concatenate([p0 / pscale, S[0] / sstd, np.zeros(4)])
    nfev = 0
    # Stage 1, rates and pitch: the depth residual grows with any error in the slow
    # dynamics, so a far start is brought near on the channels that do not integrate.
    weights[3] = 0.0
    for _ in range(2):
        sol = solve(x0)
        nfev += int(sol.nfev)
        x0 = sol.x
        weights = reweight(x0, depth_on=False)
    if use_depth:
        # the initial depth was not fitted in stage 1: start it from the measurement
        x0[7] = S[0, 3] / sstd[3]
        weights = reweight(x0, depth_on=True)
        for _ in range(2):
            sol = solve(x0)
            nfev += int(sol.nfev)
            x0 = sol.x
            weights = reweight(x0, depth_on=True)
    sol = solve(x0)
    nfev += int(sol.nfev)
    x = sol.x
    p = x[:4] * pscale
    modelled_states = states(x)
    modelled = outputs(modelled_states)
    # Central differences for the covariance: least_squares' forward-difference Jacobian
    # is good enough to step with, but the weakly determined direction (Mw against Mq)
    # makes the covariance sensitive to its 1e-4 relative errors.
    J = _central_jacobian(residual, x)
    if not use_depth:
        J = np.delete(J, [7, 11], axis=1)  # initial depth and depth-rate offset: no effect
    col = np.linalg.norm(J, axis=0)
    if np.any(col == 0):
        raise IllConditionedError("output-error fit: a parameter has no effect on the outputs; "
                                  "H is ill-conditioned: the run does not excite the model")
    runaway = [f"{k} {v:.4g} (start {v0:.4g})" for k, v, v0 in zip(ESTIMATED, p, p0, strict=True)
               if abs(v) > RUNAWAY_FACTOR * abs(v0)]
    if runaway:
        detail = ", ".join(runaway)
        raise ModelMismatchError(
            f"output-error fit: the model does not fit the data, the estimates ran away: {detail}; "
            "check the planes lag (--planes-lag), the kinematics, the window and the fixed "
            "coefficients (--coeffs)")
    _, sv, Vt = np.linalg.svd(J / col, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    n_used = 4 if use_depth else 3
    dof = max(data.n * n_used - (n_par if use_depth else n_par - 2), 1)
    # weights are 1 / residual spread, so sum(fun^2) / dof is close to 1; kept for honesty
    s2 = float(np.sum(sol.fun**2)) / dof
    if not (math.isfinite(cond) and cond < COND_LIMIT):
        raise IllConditionedError(
            f"output-error fit: the Jacobian is ill-conditioned (cond {cond:.3g}): the run does not "
            "excite the model; fly depth changes (scenarios/ident-excitation.toml)")
    # from the SVD of the column-scaled J: forming J'J would square a condition number of
    # 1e5 and a pseudo-inverse would then drop the weak direction
    cov = (Vt.T / sv**2) @ Vt / np.outer(col, col) * s2
    std_error = {name: float(math.sqrt(max(cov[i, i], 0.0)) * pscale[i]) for i, name in enumerate(ESTIMATED)}
    size = {k: max(min(abs(v), abs(v0)), 1e-12) for k, v, v0 in zip(ESTIMATED, p, p0, strict=True)}
    loose = {k: std_error[k] / size[k] for k in ESTIMATED
             if std_error[k] > max_rel_std_error * size[k]}
    if loose:
        detail = ", ".join(f"{k} +-{100 * r:.0f} %" for k, r in loose.items())
        raise IllConditionedError(
            f"output-error fit is ill-conditioned: the data do not determine {detail} (one sigma); "
            "the run does not excite the model above the sensor noise; fly depth changes "
            "(scenarios/ident-excitation.toml) or a longer window")
    resid = modelled - Y
    names = ("depth_rate", "q", "theta", "depth")[:n_used]
    rel = {name: float(np.sqrt(np.mean(resid[:, i] ** 2)) / np.std(Y[:, i]) * 100.0)
           for i, name in enumerate(names)}
    return OutputErrorFit(Zw=float(p[0]), Zq=float(p[1]), Mw=float(p[2]), Mq=float(p[3]),
                          std_error=std_error, cond_J=cond, rel_error_pct=rel, modelled=modelled_states,
                          nfev=nfev, poorly_determined=tuple(
                              k for k, v in zip(ESTIMATED, p, strict=True)
                              if std_error[k] > WARN_RELATIVE_STD_ERROR * abs(v)))
