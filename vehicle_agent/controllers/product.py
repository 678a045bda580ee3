"""The product's cage-tracking law: output regulation with an internal model, on estimates.

Design (all from the *design* coefficients, with python-control):

- plant: the full model (w, q, theta, z) of eq 51/52, ZOH at ``dt_s``:
  ``x[k+1] = Ad x + Bd u + Bbd b``, ``b`` = (heave force N, pitch moment N m) through
  ``M^-1 [e1 e2]``;
- exosystem: the cage ``w = [m, c1, s1, ...]`` (mean + one oscillator per frequency,
  ``c' = -w_i s``, ``s' = w_i c``), ``w[k+1] = Sd w``, depth ``r = Q w``, ``Q = [1, 1, 0, 1, 0 ...]``;
  the bias constant;
- feedforward from the discrete regulator (Francis) equations
  ``Pi Sd = Ad Pi + Bd Gamma``, ``C Pi = Q`` and ``Pi_b = Ad Pi_b + Bd Gamma_b + Bbd``,
  ``C Pi_b = 0``: ``u_ff = Gamma w + Gamma_b b``, the plant's inverse applied to the predicted
  cage (it leads the cage by the plant's lag) plus the bias trim;
- internal model (the thesis's error-space idea, discrete): an integrator and one oscillator
  per frequency, ``xi[k+1] = Sim xi + Bim e``, ``e = z - r`` on the *measured* depth; it removes
  what the feedforward and the estimates leave when the truth differs from the design;
- feedback ``u = u_ff - Kx (x - Pi w - Pi_b b) - Kxi xi``, ``[Kx Kxi]`` from ``ct.dlqr`` on
  the plant stacked with the internal model (in the error coordinates ``x - Pi w``);
- preview (when the owner sets :attr:`ProductController.preview`, the cage predicted over the next ``Np``
  steps): ``u = Gamma_b b - Kx (x - Pi_b b - r_0 e_z) - Kxi xi - sum_j k_j (r_{j+1} - r_j)``, the preview
  gains ``k_j`` of the same DARE in closed form (:func:`cagetrack.oracle.preview_increment_gains`, the
  oracle's law): the predicted trajectory instead of the Francis feedforward on the identified peak;
- anti-windup, saturated: no integration of the error, and back-calculation of the internal
  model's own push into the limit only, ``xi += L (u_im,target - u_im)``, ``L`` placing
  ``eig(Sim + L Kxi)`` at ``exp(-aw_rate dt)`` (spread slightly to be distinct).

Saturation (measured on starts from rest, the envelope at 12..60 s): the feedback sees the depth's
distance from its reference clipped (nested saturation, ``fb_clip_m``); a cage whose feedforward
exceeds ``ff_max`` of the limit is followed scaled down in phase (authority governor); one that takes
more than ENGAGE_AT_ONCE of it is let in over one period while the loop keeps up (engagement). The
internal model integrates the measured depth's error, clipped (``im_clip_m``).

Runtime: :class:`ProductController`, pure (no I/O, no clock): its ``update`` takes the
estimated plant state, bias and cage state. A new frequency set swaps the design
(:meth:`ProductController.set_design`) and re-initialises the internal model so the
planes command does not jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg

from cagetrack.errors import DesignError, OutOfRangeError, require_finite, require_finite_array
from cagetrack.oracle import preview_increment_gains
from cagetrack.vehicle import LinearModel, VehicleCoefficients, bias_input_matrix, full_model
from vehicle_agent.estimators.cage import exosystem


@dataclass(frozen=True)
class ProductWeights:
    """LQR weights of the product law (Bryson's rule: 1 / acceptable excursion^2).

    Attributes
    ----------
    depth_m : float
        Depth error (from the reference state) deemed acceptable.
    pitch_rad : float
        Pitch excursion from the reference state.
    planes_rad : float
        Planes excursion from the feedforward.
    integral_m_s : float
        The internal model's integrator state (m s).
    oscillator_m_s : float
        Each internal-model oscillator's states.
    """

    depth_m: float = 0.05
    pitch_rad: float = 0.2
    planes_rad: float = 0.4
    integral_m_s: float = 0.5
    oscillator_m_s: float = 0.5

    def __post_init__(self) -> None:
        require_finite(depth_m=self.depth_m, pitch_rad=self.pitch_rad, planes_rad=self.planes_rad,
                       integral_m_s=self.integral_m_s, oscillator_m_s=self.oscillator_m_s)
        if min(self.depth_m, self.pitch_rad, self.planes_rad, self.integral_m_s, self.oscillator_m_s) <= 0:
            raise OutOfRangeError("every LQR weight scale must be positive")


def _finite(name: str, values: np.ndarray) -> np.ndarray:
    """``require_finite_array`` for the law's inputs, quicker on the float vectors the estimators hand it (a few
    elements: Python's ``isfinite`` over them instead of numpy's ufunc and reduction); anything else, and any
    non-finite value, goes to ``require_finite_array``, which refuses it as before."""
    if type(values) is np.ndarray and values.dtype == np.float64 and all(map(math.isfinite, values.ravel().tolist())):
        return values
    return require_finite_array(name, values)


def cage_exosystem(omegas_rad_s: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The cage's exosystem in continuous time: ``w' = S w``, depth ``r = Q w``.

    Parameters
    ----------
    omegas_rad_s : tuple of float, length K

    Returns
    -------
    S : ndarray, shape (1 + 2K, 1 + 2K)
    Q : ndarray, shape (1 + 2K,)
    """
    S, Q = exosystem(omegas_rad_s)  # the cage estimator's convention, so its state is the law's
    return S, Q.ravel()


def solve_francis(Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, Sd: np.ndarray, Q: np.ndarray,
                  P: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The discrete regulator equations ``Pi Sd = Ad Pi + Bd Gamma + P``, ``C Pi = Q``.

    Parameters
    ----------
    Ad : ndarray, shape (n, n)
    Bd : ndarray, shape (n,)
    C : ndarray, shape (n,)
    Sd : ndarray, shape (m, m)
    Q : ndarray, shape (m,)
    P : ndarray, shape (n, m), optional
        The exogenous signal's direct input to the plant (zero if omitted).

    Returns
    -------
    Pi : ndarray, shape (n, m)
    Gamma : ndarray, shape (m,)

    Raises
    ------
    DesignError
        If the plant has a transmission zero at an eigenvalue of ``Sd`` (no solution).
    """
    n, m = Ad.shape[0], Sd.shape[0]
    P = np.zeros((n, m)) if P is None else P
    # unknowns vec(Pi) (column-major, n m) then Gamma (m)
    top = np.hstack([np.kron(Sd.T, np.eye(n)) - np.kron(np.eye(m), Ad), -np.kron(np.eye(m), Bd.reshape(n, 1))])
    bottom = np.hstack([np.kron(np.eye(m), C.reshape(1, n)), np.zeros((m, m))])
    M = np.vstack([top, bottom])
    rhs = np.concatenate([P.reshape(-1, order="F"), Q])
    if np.linalg.cond(M) > 1e12:
        raise DesignError("the regulator equations have no solution (a plant zero at a cage frequency)")
    sol = np.linalg.solve(M, rhs)
    return sol[: n * m].reshape((n, m), order="F"), sol[n * m:]


@dataclass(frozen=True)
class ProductDesign:
    """A finished product-law design for one set of cage frequencies.

    Attributes
    ----------
    omegas_rad_s : tuple of float, length K
    dt_s : float
    Ad : ndarray, shape (4, 4)
    Bd : ndarray, shape (4,)
    Bbd : ndarray, shape (4, 2)
        ZOH bias input (heave force N, pitch moment N m).
    Sd : ndarray, shape (1 + 2K, 1 + 2K)
        The cage exosystem over one step.
    Q : ndarray, shape (1 + 2K,)
    Pi : ndarray, shape (4, 1 + 2K)
    Gamma : ndarray, shape (1 + 2K,)
    Pi_b : ndarray, shape (4, 2)
    Gamma_b : ndarray, shape (2,)
    Sim : ndarray, shape (1 + 2K, 1 + 2K)
        The internal model over one step (integrator, oscillators).
    Bim : ndarray, shape (1 + 2K,)
    Kx : ndarray, shape (4,)
    Kxi : ndarray, shape (1 + 2K,)
    L_aw : ndarray, shape (1 + 2K,)
    poles : ndarray, shape (5 + 2K,)
        Eigenvalues (z-plane) of the plant and internal model under ``[Kx Kxi]``.
    k_preview : ndarray, shape (Np,)
        The preview gains (:func:`cagetrack.oracle.preview_increment_gains` on the same DARE): what the cage's
        predicted increment ``r_{k+j+1} - r_{k+j}`` adds to the planes now, ``u -= k_preview[j] (...)``;
        empty without preview.
    """

    omegas_rad_s: tuple[float, ...]
    dt_s: float
    Ad: np.ndarray
    Bd: np.ndarray
    Bbd: np.ndarray
    Sd: np.ndarray
    Q: np.ndarray
    Pi: np.ndarray
    Gamma: np.ndarray
    Pi_b: np.ndarray
    Gamma_b: np.ndarray
    Sim: np.ndarray
    Bim: np.ndarray
    Kx: np.ndarray
    Kxi: np.ndarray
    L_aw: np.ndarray
    poles: np.ndarray
    k_preview: np.ndarray

    def arrays(self) -> tuple[np.ndarray, ...]:
        """Every array of the design (to make a shared one read-only)."""
        return (self.Ad, self.Bd, self.Bbd, self.Sd, self.Q, self.Pi, self.Gamma, self.Pi_b, self.Gamma_b,
                self.Sim, self.Bim, self.Kx, self.Kxi, self.L_aw, self.poles, self.k_preview)


def design_product(coeffs: VehicleCoefficients, omegas_rad_s: tuple[float, ...], dt_s: float = 0.125,
                   weights: ProductWeights | None = None, aw_rate_rad_s: float = 0.4,
                   preview_steps: int = 0) -> ProductDesign:
    """Design the product law for a cage of frequencies ``omegas_rad_s``.

    Parameters
    ----------
    coeffs : VehicleCoefficients
        Design coefficients (the full model eq 51/52 is built from them).
    omegas_rad_s : tuple of float, length K >= 1
        The cage's frequencies (rad/s), each positive, distinct.
    dt_s : float
    weights : ProductWeights, optional
    aw_rate_rad_s : float
        Anti-windup: the saturated internal model's decay rate.
    preview_steps : int
        Np >= 0: the cage's predicted increments the law previews (0: none, the Francis feedforward alone).

    Returns
    -------
    ProductDesign

    Raises
    ------
    DesignError
        If no design exists (repeated frequency, a plant zero at a cage frequency).
    """
    require_finite(dt_s=dt_s, aw_rate_rad_s=aw_rate_rad_s)
    omegas = tuple(float(w) for w in require_finite_array("omegas_rad_s", omegas_rad_s))
    if not omegas or min(omegas) <= 0 or dt_s <= 0 or aw_rate_rad_s <= 0:
        raise OutOfRangeError("need at least one positive frequency, a positive dt_s and aw_rate_rad_s")
    if max(omegas) * dt_s >= math.pi:
        raise OutOfRangeError(f"frequency {max(omegas):g} rad/s beyond the Nyquist rate of dt {dt_s:g} s")
    if len(set(np.round(omegas, 9))) != len(omegas):
        raise DesignError(f"cage frequencies must be distinct, got {omegas}")
    w8 = weights or ProductWeights()
    model = full_model(coeffs)
    Ad, Bd2 = model.discretize(dt_s)
    Bd = np.asarray(Bd2).ravel()
    Cz = np.asarray(model.C).ravel()
    Bb = bias_input_matrix(coeffs)
    Bbd = np.asarray(ct.c2d(ct.ss(model.A, Bb, model.C, np.zeros((1, 2))), dt_s, method="zoh").B)
    S, Q = cage_exosystem(omegas)
    Sd = scipy.linalg.expm(S * dt_s)
    Pi, Gamma = solve_francis(Ad, Bd, Cz, Sd, Q)
    Pi_b, Gamma_b = solve_francis(Ad, Bd, Cz, np.eye(2), np.zeros(2), Bbd)
    # internal model: integrator + the same oscillators, driven by the depth error
    Sim = Sd.copy()
    Bim = np.zeros_like(Q)
    Bim[0] = dt_s
    Bim[2::2] = dt_s  # into each oscillator's s state (any non-zero direction keeps it controllable)
    n, ni = 4, Sim.shape[0]
    Aa = np.block([[Ad, np.zeros((n, ni))], [np.outer(Bim, Cz), Sim]])
    Ba = np.concatenate([Bd, np.zeros(ni)]).reshape(-1, 1)
    # Controllable iff the plant has no zero at an internal-model eigenvalue (PBH): the Francis solve
    # above has checked that; a numerical rank of ctrb() would be ill-conditioned at 60 s periods.
    qx = np.array([0.0, 0.0, 1.0 / w8.pitch_rad**2, 1.0 / w8.depth_m**2])
    qi = np.full(ni, 1.0 / w8.oscillator_m_s**2)
    qi[0] = 1.0 / w8.integral_m_s**2
    try:
        K, P, poles = ct.dlqr(Aa, Ba, np.diag(np.concatenate([qx, qi])), np.array([[1.0 / w8.planes_rad**2]]))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f"LQR design failed: {exc}") from exc
    K = np.asarray(K).ravel()
    Kx, Kxi = K[:n], K[n:]
    if isinstance(preview_steps, bool) or int(preview_steps) != preview_steps or preview_steps < 0:
        raise OutOfRangeError(f"preview_steps must be a non-negative integer, got {preview_steps!r}")
    # Preview on the same DARE: the cage's increment r_{k+1} - r_k enters the tracking error z - r as -1
    # (the internal model integrates that error, so it is previewed too).
    e_z = np.zeros(n + ni)
    e_z[3] = -1.0
    k_preview = preview_increment_gains(Aa, Ba.ravel(), K, np.asarray(P), 1.0 / w8.planes_rad**2, e_z,
                                        int(preview_steps))
    # anti-windup: saturated, xi[k+1] = (Sim + L Kxi) xi + ...; place it (dual problem) at a stable rate
    z_aw = math.exp(-aw_rate_rad_s * dt_s)
    aw_poles = [z_aw ** (1.0 + 0.1 * i) for i in range(ni)]
    try:
        G = np.asarray(ct.place(Sim.T, Kxi.reshape(-1, 1), aw_poles)).ravel()
    except ValueError as exc:
        raise DesignError(f"anti-windup placement failed: {exc}") from exc
    return ProductDesign(omegas, float(dt_s), Ad, Bd, Bbd, Sd, Q, Pi, Gamma, Pi_b, Gamma_b, Sim, Bim, Kx, Kxi,
                         -G, np.asarray(poles), k_preview)


def design_model_of(design: ProductDesign) -> LinearModel:
    """The discrete plant a design was made for, as a LinearModel (A, B, C in z), for analysis."""
    return LinearModel(A=design.Ad, B=design.Bd.reshape(4, 1), C=np.array([[0.0, 0.0, 0.0, 1.0]]),
                       states=("w_m_s", "q_rad_s", "theta_rad", "z_m"))


@dataclass(frozen=True)
class FeedforwardBank:
    """The feedforward's own cage model: a bank of oscillators (the regulator equations on it).

    The internal model (feedback) keeps the identified peak; the feedforward and the reference state
    use this bank's estimate of an irregular cage (several fixed frequencies over its band, each
    with its own plant inverse, ``Gamma`` per oscillator block).

    Attributes
    ----------
    omegas_rad_s : tuple of float, length N
    Q : ndarray, shape (1 + 2N,)
    Pi : ndarray, shape (4, 1 + 2N)
    Gamma : ndarray, shape (1 + 2N,)
    """

    omegas_rad_s: tuple[float, ...]
    Q: np.ndarray
    Pi: np.ndarray
    Gamma: np.ndarray


def design_feedforward_bank(design: ProductDesign, omegas_rad_s: tuple[float, ...]) -> FeedforwardBank:
    """The regulator equations of ``design``'s plant on the exosystem of ``omegas_rad_s``.

    Parameters
    ----------
    design : ProductDesign
        Its plant (``Ad``, ``Bd``, ``dt_s``) is used.
    omegas_rad_s : tuple of float, length N >= 1
        Positive, distinct, below the Nyquist rate.

    Returns
    -------
    FeedforwardBank

    Raises
    ------
    DesignError
        If the plant has a zero at a bank frequency.
    """
    omegas = tuple(float(w) for w in require_finite_array("omegas_rad_s", omegas_rad_s))
    if not omegas or min(omegas) <= 0 or max(omegas) * design.dt_s >= math.pi:
        raise OutOfRangeError("bank frequencies must be positive and below the Nyquist rate")
    if len(set(np.round(omegas, 9))) != len(omegas):
        raise DesignError(f"bank frequencies must be distinct, got {omegas}")
    S, Q = cage_exosystem(omegas)
    Sd = scipy.linalg.expm(S * design.dt_s)
    Cz = np.array([0.0, 0.0, 0.0, 1.0])
    Pi, Gamma = solve_francis(design.Ad, design.Bd, Cz, Sd, Q)
    return FeedforwardBank(omegas, Q, Pi, Gamma)


#: Engaging: the reference's oscillation may ask for this share of the planes limit from the first step (a
#: handoff onto an ordinary cage is in full at once); more is let in over one period of the slowest component,
#: and only while the loop keeps up (unsaturated, depth within the feedback's clip): a start far off a cage that
#: takes the whole authority never asks for what the planes cannot give.
ENGAGE_AT_ONCE = 0.75


@dataclass
class ProductOutput:
    """What one update produced (telemetry, SI units)."""

    planes_rad: float
    error_m: float
    reference_m: float
    uff_rad: float
    ufb_rad: float
    uim_rad: float
    saturated: bool


class ProductController:
    """The product law at runtime, pure: no I/O, no clock.

    Parameters
    ----------
    design : ProductDesign
    planes_limit_rad : float
        Symmetric saturation of the planes command.
    ff_max : float
        Authority governor: when the cage's oscillating part would need a feedforward beyond
        ``ff_max`` of the planes limit (summed amplitudes, after the bias trim), the reference is
        that part scaled down to fit, in phase: the loop stays linear on a cage it can follow, the
        error is the excess alone, instead of a saturated limit cycle on an impossible target.
    fb_clip_m : float
        The state feedback sees the depth's distance from its reference clipped to +-this (the
        outer loop of a nested saturation): far from the cage the law asks for a bounded approach,
        not planes that bang between the limits and, on a slow large cage started from rest, fall
        into a saturated limit cycle; within it the feedback is the linear LQR one.
    im_clip_m : float
        The internal model integrates the depth error clipped to +-this: a transient's large error
        (a handoff, a start from rest) would otherwise load it with what its slow modes take long to
        unwind; the residual it exists for (a truth off the design) is small and passes unclipped.
    """

    def __init__(self, design: ProductDesign, planes_limit_rad: float = 0.4, im_clip_m: float = 0.03,
                 ff_max: float = 0.97, fb_clip_m: float = 0.1) -> None:
        require_finite(planes_limit_rad=planes_limit_rad, im_clip_m=im_clip_m, ff_max=ff_max, fb_clip_m=fb_clip_m)
        if planes_limit_rad <= 0 or im_clip_m <= 0 or fb_clip_m <= 0 or not 0 < ff_max <= 1:
            raise OutOfRangeError("planes_limit_rad, im_clip_m and fb_clip_m must be positive, ff_max in (0, 1]")
        self.fb_clip_m = fb_clip_m
        self.design = design
        self._gains_of: ProductDesign | None = None
        self._gains = np.zeros(0)
        self.planes_limit_rad = planes_limit_rad
        self.im_clip_m = im_clip_m
        self.ff_max = ff_max
        #: The factor the cage's oscillating part was scaled by at the last update (1: tracked in full).
        self.scale = 1.0
        #: The feedforward (rad) the reference's oscillation may ask for while engaging (None: not started).
        self.engage: float | None = None
        self.xi = np.zeros(design.Sim.shape[0])
        #: The feedforward's own cage model (None: the design's exosystem) and its state at the
        #: instant the planes act, set before each update by the owner of the bank's estimator.
        self.bank: FeedforwardBank | None = None
        self.w_bank: np.ndarray | None = None
        #: The cage's predicted depths at the instant the planes act and the design's ``Np`` steps after it,
        #: shape (Np + 1,), set before each update by the owner of the cage predictor (None: no preview, the
        #: Francis feedforward on the cage state). It takes precedence over the bank.
        self.preview: np.ndarray | None = None

    def reset(self) -> None:
        """Internal model back to zero; the next update engages afresh."""
        self.xi = np.zeros(self.design.Sim.shape[0])
        self.engage = None

    def command(self, x_hat: np.ndarray, bias_hat: np.ndarray, w_hat: np.ndarray) -> tuple[float, float, float]:
        """(feedforward, state feedback, internal model) parts of the planes command, unsaturated."""
        d = self.design
        r = self._governed_preview(w_hat)
        if r is not None:
            # Preview: the plant state about the bias trim and the depth about the cage now; the cage's
            # predicted increments through the preview gains of the same DARE (the oracle's law, on the design).
            uff = float(d.Gamma_b @ bias_hat) - float(d.k_preview @ (r[1:] - r[:-1]))  # np.diff's differences
            dx = x_hat - d.Pi_b @ bias_hat
            dx[3] = max(-self.fb_clip_m, min(self.fb_clip_m, float(dx[3] - r[0])))
            return uff, -float(d.Kx @ dx), -float(d.Kxi @ self.xi)
        Gamma, Pi = d.Gamma, d.Pi
        if self.bank is not None and self.w_bank is not None:
            Gamma, Pi, w_hat = self.bank.Gamma, self.bank.Pi, self._governed_bank()
        uff = float(Gamma @ w_hat + d.Gamma_b @ bias_hat)
        dx = x_hat - (Pi @ w_hat + d.Pi_b @ bias_hat)
        dx[3] = max(-self.fb_clip_m, min(self.fb_clip_m, float(dx[3])))
        ufb = -float(d.Kx @ dx)
        uim = -float(d.Kxi @ self.xi)
        return uff, ufb, uim

    def governed(self, w_hat: np.ndarray, bias_hat: np.ndarray) -> np.ndarray:
        """``w_hat``, its oscillators scaled so their feedforward fits ``ff_max`` of the limit (sets ``scale``)."""
        d = self.design
        amps = np.hypot(w_hat[1::2], w_hat[2::2])
        if self._gains_of is not d:  # the oscillators' feedforward gains: the design's, computed once for it
            self._gains_of, self._gains = d, np.hypot(d.Gamma[1::2], d.Gamma[2::2])
        gains = self._gains
        need = float(gains @ amps)
        room = self.ff_max * self.planes_limit_rad - abs(float(d.Gamma_b @ bias_hat) + d.Gamma[0] * w_hat[0])
        self.scale = 1.0 if need <= room or need == 0.0 else max(0.0, room) / need
        if self.engage is not None and need > self.engage:
            self.scale = min(self.scale, self.engage / need)
        if self.scale == 1.0:
            return w_hat
        w = w_hat.copy()
        w[1:] *= self.scale
        return w

    def _governed_preview(self, w_hat: np.ndarray) -> np.ndarray | None:
        """The predicted cage (None: no preview), its motion about the cage's mean scaled by the governor's
        factor of this update (``w_hat[0]``, the mean, is never scaled)."""
        r = self.preview
        if r is None or r.size != self.design.k_preview.size + 1 or r.size < 2:
            return None
        if self.scale == 1.0:
            return r
        m = float(w_hat[0])
        return m + self.scale * (r - m)

    def _governed_bank(self) -> np.ndarray:
        """The bank's state scaled by the governor's factor of this update (the design's ``scale``)."""
        assert self.w_bank is not None
        if self.scale == 1.0:
            return self.w_bank
        w = self.w_bank.copy()
        w[1:] *= self.scale
        return w

    def set_design(self, design: ProductDesign, x_hat: np.ndarray, bias_hat: np.ndarray,
                   w_old: np.ndarray, w_new: np.ndarray) -> None:
        """Switch to ``design`` (new frequencies) without a jump in the planes command.

        The internal model is re-initialised so that the new design's planes at the present estimates equal
        the old one's: the least-norm ``xi`` giving ``Kxi' xi = -u_im'``, ``u_im'`` the smallest push with
        ``clip(u_ff' + u_fb' + u_im') = clip(u_old)``. Unsaturated, ``u_im' = u_old - u_ff' - u_fb'``; saturated,
        only what keeps the planes at that limit: the old law's excess beyond the limit is not carried over
        (a Monte Carlo mission switched from the stiff weight at 8 rad asked, and its internal model took
        3.8 rad of it, which held the vehicle 2 m off the cage for 40 s with the planes free).

        Parameters
        ----------
        design : ProductDesign
        x_hat : ndarray, shape (4,)
        bias_hat : ndarray, shape (2,)
        w_old : ndarray, shape (1 + 2K_old,)
            The cage state in the old design's frequencies.
        w_new : ndarray, shape (1 + 2K_new,)
            The cage state in the new design's frequencies.
        """
        limit = self.planes_limit_rad
        old = sum(self.command(x_hat, bias_hat, self.governed(w_old, bias_hat)))
        self.design = design
        self.reset()
        uff, ufb, _ = self.command(x_hat, bias_hat, self.governed(w_new, bias_hat))
        rest = uff + ufb
        if old >= limit:  # saturated high: push only up to the limit, none if the rest is there already
            uim = max(0.0, limit - rest)
        elif old <= -limit:
            uim = min(0.0, -limit - rest)
        else:
            uim = old - rest
        k = design.Kxi
        self.xi = -k * uim / float(k @ k)

    def update(self, x_hat: np.ndarray, bias_hat: np.ndarray, w_hat: np.ndarray,
               depth_m: float | None = None) -> ProductOutput:
        """One step: the planes command from the estimated plant state, bias and cage state.

        Parameters
        ----------
        x_hat : ndarray, shape (4,)
            (w, q, theta, z) estimated.
        bias_hat : ndarray, shape (2,)
            (heave force N, pitch moment N m) estimated (zeros if not estimated).
        w_hat : ndarray, shape (1 + 2K,)
            The cage state ``[m, c1, s1, ...]`` at the instant the planes act.
        depth_m : float, optional
            The measured depth: the internal model integrates ``depth_m - r`` (None: the estimate's).
            The estimate is the design model's, and on a truth off the design it is off at the cage's
            own frequency; only the measurement's error goes to zero with the true one. The internal
            model's narrow band filters the measurement's noise.

        Returns
        -------
        ProductOutput
        """
        x_hat = _finite("x_hat", x_hat)
        bias_hat = _finite("bias_hat", bias_hat)
        w_hat = _finite("w_hat", w_hat)
        d = self.design
        if w_hat.shape != d.Q.shape:
            raise OutOfRangeError(f"cage state of {w_hat.size} components for a design of {d.Q.size}")
        if self.engage is None:
            self.engage = ENGAGE_AT_ONCE * self.planes_limit_rad
        w_hat = self.governed(w_hat, bias_hat)
        uff, ufb, uim = self.command(x_hat, bias_hat, w_hat)
        raw = uff + ufb + uim
        limit = self.planes_limit_rad
        planes = max(-limit, min(limit, raw))
        r = float(d.Q @ w_hat)
        r_preview = self._governed_preview(w_hat)
        if r_preview is not None:
            r = float(r_preview[0])
        elif self.bank is not None and self.w_bank is not None:
            r = float(self.bank.Q @ self._governed_bank())
        e = float(x_hat[3]) - r
        if depth_m is not None:
            require_finite(depth_m=depth_m)
        e_im = e if depth_m is None else depth_m - r
        if self.engage < self.planes_limit_rad and planes == raw and abs(e) < self.fb_clip_m:
            self.engage += self.planes_limit_rad * d.dt_s * min(d.omegas_rad_s) / (2.0 * math.pi)
        if planes == raw:
            self.xi = d.Sim @ self.xi + d.Bim * max(-self.im_clip_m, min(self.im_clip_m, e_im))
        else:
            # Saturated: stop integrating the error, and pull back only the internal model's own push
            # into the limit (to what room the feedforward and feedback leave, never past zero). Plain
            # back-calculation would load the internal model with the feedback's transient excess,
            # which it then takes its slowest mode to unwind.
            room = planes - (uff + ufb)
            target = min(uim, max(0.0, room)) if raw > planes else max(uim, min(0.0, room))
            self.xi = d.Sim @ self.xi + d.L_aw * (target - uim)
        return ProductOutput(planes, e, r, uff, ufb, uim, planes != raw)
