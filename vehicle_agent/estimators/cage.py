"""The cage's motion from its relayed readings: a Kalman filter on a sum-of-sinusoids
exosystem (:class:`CageEstimator`) and the identification of the cage's periods from its
record (:func:`identify_periods`, online :class:`CageIdentifier`). Pure: no I/O, no clock.

Exosystem (shared with the product controller)
----------------------------------------------
State ``w = [m, c1, s1, c2, s2, ...]``, shape (1 + 2K,): ``m`` the cage's mean depth (m,
down positive); component i: ``c_i = A_i cos(w_i t + phi_i)``, ``s_i = A_i sin(w_i t +
phi_i)``; depth ``r = m + sum_i c_i``. ``dw/dt = S w`` with ``S = blockdiag(0, [[0, -w_i],
[w_i, 0]], ...)``, ``r = Q w`` with ``Q = [1, 1, 0, 1, 0, ...]``; the transition over
``tau`` is exact (rotation blocks), see :func:`exosystem` and :func:`transition`.

Use (the product controller, each step at ``now``)
--------------------------------------------------
``est.predict_to(now)``; for each relayed setpoint ``est.update(depth, its_stamp)`` and
``ident.add(depth, its_stamp)``; the cage for the planes is ``est.depth_at(now + lag)``,
``est.rate_at(...)``; ``if ident.poll(now): est.set_omegas(ident.omegas_rad_s)`` (and the
internal model redesigned on the same frequencies).

Period identification: convergence
----------------------------------
:class:`CageIdentifier` with its defaults (a re-identification every 2 s over the last
180 s), fed a 0.5 m sine at 8 Hz started at a random phase, holds a period within 1 % of
the truth, and keeps it, from at most ``1.1 T + 6 s`` after its first reading
(:func:`convergence_time_s`); with Appendix A-size noise (0.046 m) and 30 % of the readings
lost, within 2 % from the same time. Measured, worst of 20 random phases each
(``benchmarks/bench_cage_id.py --convergence``), seconds after the first reading:

=========================== ===== ===== ===== ===== ===== =====
T (s)                          8    12    20    30    45    60
clean, within 1 %            10.0  14.0  22.0  32.0  46.0  60.0
0.046 m, 30 % loss, 2 %      10.3  16.3  26.0  34.0  46.3  62.0
the rule 1.1 T + 6 s         14.8  19.2  28.0  39.0  55.5  72.0
=========================== ===== ===== ===== ===== ===== =====

The time is the record length the identification needs before it reports a period, one
candidate period (:data:`MIN_CYCLES`), plus up to one re-identification interval (2 s);
with noise the first fits over one cycle may still be off by a few per cent, settled a
few seconds later.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import find_peaks

from cagetrack.errors import OutOfRangeError, require_finite, require_finite_array

#: Innovation gate (sigma): a reading whose innovation exceeds this many standard
#: deviations of its predicted spread is refused. 4 sigma: a Gaussian innovation is refused
#: wrongly with probability 6e-5, once in about 35 min of 8 Hz readings; a garbage
#: setpoint (a 100 m cage) is thousands of sigma out.
GATE_SIGMA = 4.0
#: After this many refusals in a row the filter re-initialises its mean on the new readings:
#: a real jump of the cage's mean (the ship moves the cage) is followed after 5 readings,
#: 0.6 s at 8 Hz, while an isolated garbage reading (or four) never moves the estimate.
REINIT_AFTER = 5
#: Prior standard deviation (m) of each harmonic component at initialisation: the cage's
#: heave amplitude is a fraction of a metre to about a metre.
INITIAL_AMPLITUDE_SD_M = 1.0

#: A period is reported only when the record spans at least this many of it: a partial
#: cycle is fitted about as well by many periods (noise turns that into error).
MIN_CYCLES = 1.0
#: Fewest readings per fitted parameter (mean, then 3 per sinusoid) in :func:`identify_periods`.
MIN_POINTS_PER_PARAMETER = 4
#: Frequency grid oversampling of the Lomb-Scargle periodogram (grid step = the record's
#: resolution 2 pi / span divided by this).
OVERSAMPLING = 8
#: Cap on the fit's function evaluations (a bounded cost per identification: a fit that
#: has not converged by then, typically two sinusoids merging, is reported as it stands).
MAX_FIT_EVALUATIONS = 40
#: A new set of periods must cut the residual of the current set (re-fitted on the same
#: record) by this share to be accepted by :class:`CageIdentifier`.
FIT_MARGIN = 0.1
#: A record fitted this well (the sinusoids explain over 88 % of its variance) is a clear
#: sinusoid: the fit-margin hysteresis is skipped (a 0.5 m sine with 0.046 m noise: 0.13).
CLEAN_FIT_RATIO = 0.35
#: Most readings the periodogram is computed on (the fit uses all of them).
PERIODOGRAM_POINTS = 360
#: The vehicle's identification lag (s): a fit started (on a copy of the record) at a control step runs on a
#: worker thread and its result is applied at the first step at least this long after, waiting for it there only
#: if it is not done; so the result is a function of the readings and the step times alone, whatever the thread's
#: speed. 1 s = 8 control steps: the fit's median cost is about 10 ms, its worst about 0.2 s under load.
IDENT_LAG_S = 1.0

_executor: ThreadPoolExecutor | None = None
_executor_lock = threading.Lock()


def _fit_executor() -> ThreadPoolExecutor:
    """The one worker thread the deferred identifications share (created on first use)."""
    global _executor
    with _executor_lock:
        if _executor is None:
            _executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cage-ident")
        return _executor


def convergence_time_s(period_s: float) -> float:
    """The documented bound (s after the first reading) on how long :class:`CageIdentifier`
    (defaults, 8 Hz readings) takes to hold a sine's period within 1 % (clean) or 2 %
    (0.046 m noise, 30 % loss) for good: ``1.1 T + 6 s``."""
    return 1.1 * period_s + 6.0


def _omegas_array(omegas_rad_s: Sequence[float] | np.ndarray) -> np.ndarray:
    w = require_finite_array("omegas_rad_s", omegas_rad_s).astype(float).ravel()
    if w.size == 0 or np.any(w <= 0.0):
        raise OutOfRangeError(f"omegas_rad_s must be one or more positive frequencies, got {w!r}")
    if w.size > 1 and np.min(np.diff(np.sort(w))) <= 1e-9 * np.max(w):
        raise OutOfRangeError(f"omegas_rad_s must be distinct, got {w!r}")
    return w


def exosystem(omegas_rad_s: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exosystem ``dw/dt = S w``, ``r = Q w`` of a mean plus K sinusoids.

    Parameters
    ----------
    omegas_rad_s : sequence of float, length K >= 1
        Positive, distinct angular frequencies.

    Returns
    -------
    S : ndarray, shape (1 + 2K, 1 + 2K)
    Q : ndarray, shape (1, 1 + 2K)
    """
    w = _omegas_array(omegas_rad_s)
    n = 1 + 2 * w.size
    S = np.zeros((n, n))
    Q = np.zeros((1, n))
    Q[0, 0] = 1.0
    for i, wi in enumerate(w):
        j = 1 + 2 * i
        S[j, j + 1] = -wi
        S[j + 1, j] = wi
        Q[0, j] = 1.0
    return S, Q


def transition(omegas_rad_s: Sequence[float] | np.ndarray, tau_s: float) -> np.ndarray:
    """The exact transition ``expm(S tau)``: identity on the mean, a rotation by ``w_i tau``
    on each component.

    Parameters
    ----------
    omegas_rad_s : sequence of float, length K >= 1
    tau_s : float
        Time step; may be negative (back in time).

    Returns
    -------
    ndarray, shape (1 + 2K, 1 + 2K)
    """
    require_finite(tau_s=tau_s)
    w = _omegas_array(omegas_rad_s)
    return _transition(w, tau_s)


def _transition(w: np.ndarray, tau_s: float) -> np.ndarray:
    n = 1 + 2 * w.size
    phi = np.zeros((n, n))
    phi[0, 0] = 1.0
    c = np.cos(w * tau_s)
    s = np.sin(w * tau_s)
    for i in range(w.size):
        j = 1 + 2 * i
        phi[j, j] = c[i]
        phi[j, j + 1] = -s[i]
        phi[j + 1, j] = s[i]
        phi[j + 1, j + 1] = c[i]
    return phi


def _require_positive(**values: float) -> None:
    require_finite(**values)
    for name, value in values.items():
        if value <= 0:
            raise OutOfRangeError(f"{name} must be positive, got {value!r}")


class CageEstimator:
    """Kalman filter on the exosystem, fed time-stamped (possibly delayed) cage readings.

    Process noise: independent random walks (white-noise intensities) on the mean and on
    each of ``c_i``, ``s_i``. Because each rotation block is orthogonal and its two
    intensities are equal, the discrete process noise over ``tau`` is exactly
    ``tau diag(q_mean, q_h, q_h, ...)`` (no approximation).

    Parameters
    ----------
    omegas_rad_s : sequence of float, length K >= 1
        The model's angular frequencies (positive, distinct).
    reading_sd_m : float
        Standard deviation of a cage reading (m). Default 0.05 m: the size of Appendix A's
        depth noise (0.046 m), a cage sensor no better than the vehicle's.
    mean_q_m2_s : float
        Random-walk intensity of the mean (m^2/s). Default 1e-5: a mean that wanders about
        1 cm in 10 s and 4 cm in 3 min (tide, ship's draft, winch), slow against the heave;
        a sudden move of the cage is the gate's re-initialisation's job.
    harmonic_q_m2_s : float
        Random-walk intensity of each component (m^2/s). Default 3e-4: a JONSWAP sea's heave
        is narrow-band, a sinusoid whose amplitude and phase wander over a few periods (its
        variance, ~(0.125 m)^2 at Hs 0.5 m, renewed in ~50 s). Measured (0.046 m noise, 0.7 s
        delay, 30 % loss, 3 identified frequencies): the error of the predicted depth is 36 %
        of a Tp 12 s sea's heave sd and 23 % at Tp 20 s (1e-4: 40 %, 24 %); on a clean 0.5 m
        sine 1.7 cm RMS (1e-4: 1.4 cm). Lower it for a regular cage.
    gate_sigma : float
        Innovation gate, :data:`GATE_SIGMA`.
    reinit_after : int
        Refusals in a row before the mean re-initialises, :data:`REINIT_AFTER`.
    initial_amplitude_sd_m : float
        Prior sd of each component at the first reading, :data:`INITIAL_AMPLITUDE_SD_M`.

    Notes
    -----
    A reading stamped ``d = t_s - stamp_s`` ago is applied to the current state with the
    measurement row ``h = Q transition(-d)``. The process noise ``v`` that entered between
    the stamp and now is part of the state's error and enters the reading as ``-h v``: the
    update uses that correlation, ``cov(error, -h v) = -d Qc h``, which is exact while the
    readings come in stamp order (all readings used so far are older, so the estimate knows
    nothing of ``v``; the filter is then the optimal fixed-lag one). A reading older than
    one already used (out of order) is applied with ``v`` taken as independent of the
    state's error and its variance ``d (q_mean + K q_h)`` added to the reading's
    (conservative).
    """

    def __init__(self, omegas_rad_s: Sequence[float], reading_sd_m: float = 0.05,
                 mean_q_m2_s: float = 1e-5, harmonic_q_m2_s: float = 3e-4, *,
                 gate_sigma: float = GATE_SIGMA, reinit_after: int = REINIT_AFTER,
                 initial_amplitude_sd_m: float = INITIAL_AMPLITUDE_SD_M) -> None:
        _require_positive(reading_sd_m=reading_sd_m, mean_q_m2_s=mean_q_m2_s, harmonic_q_m2_s=harmonic_q_m2_s,
                          gate_sigma=gate_sigma, initial_amplitude_sd_m=initial_amplitude_sd_m)
        if int(reinit_after) != reinit_after or reinit_after < 1:
            raise OutOfRangeError(f"reinit_after must be a positive integer, got {reinit_after!r}")
        self._w = _omegas_array(omegas_rad_s)
        self.reading_sd_m = float(reading_sd_m)
        self.mean_q_m2_s = float(mean_q_m2_s)
        self.harmonic_q_m2_s = float(harmonic_q_m2_s)
        self.gate_sigma = float(gate_sigma)
        self.reinit_after = int(reinit_after)
        self.initial_amplitude_sd_m = float(initial_amplitude_sd_m)
        self._t_s: float | None = None
        self._x = np.zeros(self.n)
        self._P = np.zeros((self.n, self.n))
        self.initialised = False
        #: Readings used, refused by the gate, and re-initialisations after refusals in a row
        #: (the reading that completes a run of ``reinit_after`` is used, not counted refused).
        self.readings_used = 0
        self.readings_refused = 0
        self.reinitialisations = 0
        self._refused_in_a_row = 0
        self._newest_stamp_s: float | None = None
        self._q_key: tuple[int, float, float] | None = None
        self._q = np.zeros(0)

    # -- state ----------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """State dimension ``1 + 2K``."""
        return 1 + 2 * self._w.size

    @property
    def omegas_rad_s(self) -> np.ndarray:
        """The model's angular frequencies, shape (K,) (a copy)."""
        return self._w.copy()

    @property
    def t_s(self) -> float | None:
        """Time of the estimate (None before the first :meth:`predict_to` or :meth:`update`)."""
        return self._t_s

    @property
    def state(self) -> np.ndarray:
        """The state ``w`` at :attr:`t_s`, shape (n,) (a copy; zeros before initialisation)."""
        return self._x.copy()

    @property
    def covariance(self) -> np.ndarray:
        """The state's error covariance at :attr:`t_s`, shape (n, n) (a copy)."""
        return self._P.copy()

    def _q_diag(self) -> np.ndarray:
        """The process-noise intensities, shape (n,): built again only when the model or an intensity changed
        (read-only to the callers)."""
        key = (self._w.size, self.mean_q_m2_s, self.harmonic_q_m2_s)
        if self._q_key != key:
            q = np.full(self.n, self.harmonic_q_m2_s)
            q[0] = self.mean_q_m2_s
            self._q_key, self._q = key, q
        return self._q

    def _row(self, tau_s: float) -> np.ndarray:
        """``Q transition(tau)``, shape (n,), without building the matrix."""
        row = np.empty(self.n)
        row[0] = 1.0
        row[1::2] = np.cos(self._w * tau_s)
        row[2::2] = -np.sin(self._w * tau_s)
        return row

    # -- filter ---------------------------------------------------------------------------
    def predict_to(self, t_s: float) -> None:
        """Propagate the estimate to ``t_s`` (forward only).

        Raises
        ------
        OutOfRangeError
            If ``t_s`` is before the estimate's time.
        """
        require_finite(t_s=t_s)
        if self._t_s is None:
            self._t_s = float(t_s)
            return
        tau = t_s - self._t_s
        if tau < 0:
            raise OutOfRangeError(f"predict_to goes forward only: t_s = {t_s!r} is before the estimate's "
                                  f"{self._t_s!r}")
        if tau == 0:
            return
        if self.initialised:
            phi = _transition(self._w, tau)
            self._x = phi @ self._x
            p = phi @ self._P @ phi.T
            p.flat[::self.n + 1] += self._q_diag() * tau  # + Qd(tau), diagonal
            self._P = p
        self._t_s = float(t_s)

    def update(self, depth_m: float, stamp_s: float) -> bool:
        """Apply a cage reading measured at ``stamp_s``.

        A reading stamped after the estimate's time first advances the estimate to its stamp.

        Parameters
        ----------
        depth_m : float
            The cage's depth reading (m).
        stamp_s : float
            When it was measured (the relayed setpoint's own stamp), usually ``<= t_s``.

        Returns
        -------
        bool
            True if the reading was used, False if the innovation gate refused it.
        """
        require_finite(depth_m=depth_m, stamp_s=stamp_s)
        if self._t_s is None or stamp_s > self._t_s:
            self.predict_to(stamp_s)
        assert self._t_s is not None
        tau = stamp_s - self._t_s
        if not self.initialised:
            self._initialise(depth_m)
            self.readings_used += 1
            return True
        h = self._row(tau)
        r = self.reading_sd_m**2
        age = -tau
        # The process noise that entered between the stamp and now, w, is in the state's
        # error and enters the reading as -h w: var(h w) = age q_sum.
        q_age = age * (self.mean_q_m2_s + self._w.size * self.harmonic_q_m2_s)
        in_order = self._newest_stamp_s is None or stamp_s >= self._newest_stamp_s
        qh: np.ndarray | float = 0.0
        if in_order:
            # Exact: every reading used so far is older than this one, so the estimate knows
            # nothing of w and cov(state error, -h w) = -Qd(age) h.
            qh = age * self._q_diag() * h
            r_eff = r - q_age
        else:
            # Out of order (a newer reading was used already): w is taken as independent of
            # the state's error, its variance added to the reading's (conservative).
            r_eff = r + q_age
        ph = self._P @ h - qh
        s = float(h @ self._P @ h) + r_eff
        s = max(s, r)  # rounding or an out-of-order history must not make it smaller than R
        nu = depth_m - float(h @ self._x)
        if nu * nu > self.gate_sigma**2 * s:
            self._refused_in_a_row += 1
            if self._refused_in_a_row < self.reinit_after:
                self.readings_refused += 1
                return False
            # A run of refusals: the mean has moved (the ship moved the cage). Re-open the
            # mean's variance by the innovation so it is re-learnt from this reading on; the
            # harmonic components are kept (their phase is still right).
            self.reinitialisations += 1
            self._P[0, 0] += nu * nu
            ph = self._P @ h - qh
            s = max(float(h @ self._P @ h) + r_eff, r)
        self._refused_in_a_row = 0
        k = ph / s
        self._x = self._x + k * nu
        p = self._P - s * (k[:, None] * k[None, :])  # np.outer's product, without its call
        self._P = 0.5 * (p + p.T)
        self._newest_stamp_s = stamp_s if in_order else self._newest_stamp_s
        self.readings_used += 1
        return True

    def _initialise(self, depth_m: float) -> None:
        self._x = np.zeros(self.n)
        self._x[0] = depth_m
        p = np.full(self.n, self.initial_amplitude_sd_m**2)
        # The first reading holds mean plus heave: the mean's prior spread is that of the heave.
        p[0] = self.reading_sd_m**2 + self.initial_amplitude_sd_m**2
        self._P = np.diag(p)
        self.initialised = True
        self._refused_in_a_row = 0

    # -- prediction -----------------------------------------------------------------------
    def _require_initialised(self) -> float:
        if not self.initialised or self._t_s is None:
            raise OutOfRangeError("the cage estimator has no reading yet")
        return self._t_s

    def depth_at(self, t_s: float) -> float:
        """The model's cage depth at ``t_s`` (m): the latency compensation, e.g. the depth at
        the instant the planes act. Refused before the first reading."""
        require_finite(t_s=t_s)
        t0 = self._require_initialised()
        return float(self._row(t_s - t0) @ self._x)

    def state_at(self, t_s: float) -> np.ndarray:
        """The state ``w`` carried (no update) to ``t_s``, shape (n,): ``transition(tau) @ state``; a copy of the
        state at :attr:`t_s` itself. Refused before the first reading."""
        t0 = self._require_initialised()
        if t_s == t0:
            return self._x.copy()
        require_finite(t_s=t_s)
        return np.asarray(_transition(self._w, t_s - t0) @ self._x)

    def rate_at(self, t_s: float) -> float:
        """The model's cage depth rate at ``t_s`` (m/s). Refused before the first reading."""
        require_finite(t_s=t_s)
        t0 = self._require_initialised()
        tau = t_s - t0
        # d/dt of Q transition(tau) w: component rows (-w sin, -w cos).
        row = np.zeros(self.n)
        row[1::2] = -self._w * np.sin(self._w * tau)
        row[2::2] = -self._w * np.cos(self._w * tau)
        return float(row @ self._x)

    def depth_sd_at(self, t_s: float) -> float:
        """Standard deviation (m) of :meth:`depth_at` by the filter's covariance (process noise
        up to ``t_s`` included when ``t_s`` is ahead)."""
        require_finite(t_s=t_s)
        t0 = self._require_initialised()
        tau = t_s - t0
        h = self._row(tau)
        var = float(h @ self._P @ h) + abs(tau) * (self.mean_q_m2_s + self._w.size * self.harmonic_q_m2_s)
        return math.sqrt(max(var, 0.0))

    # -- model switch ---------------------------------------------------------------------
    def set_omegas(self, new_omegas_rad_s: Sequence[float] | np.ndarray) -> None:
        """Switch the model's frequencies bumplessly.

        The new state keeps the predicted depth and rate at :attr:`t_s` exactly and, subject
        to that, fits the old model's trajectory over the next half of the longest old
        period in least squares (16 samples). The covariance is carried through that linear
        map, ``G P G^T``, plus ``reading_sd_m^2`` on each new component: the frequencies
        changed because the old model was wrong, so the components must be re-learnt.

        Parameters
        ----------
        new_omegas_rad_s : sequence of float, length K' >= 1
            Positive, distinct angular frequencies (K' may differ from K).
        """
        w_new = _omegas_array(new_omegas_rad_s)
        if not self.initialised or self._t_s is None:
            self._w = w_new
            self._x = np.zeros(self.n)
            self._P = np.zeros((self.n, self.n))
            return
        w_old = self._w
        n_old, n_new = 1 + 2 * w_old.size, 1 + 2 * w_new.size
        window_s = 0.5 * 2.0 * math.pi / float(np.min(w_old))
        taus = np.linspace(0.0, window_s, 16)
        a_old = np.array([_depth_row(w_old, t) for t in taus])          # (16, n_old)
        a_new = np.array([_depth_row(w_new, t) for t in taus])          # (16, n_new)
        c_old = np.vstack([_depth_row(w_old, 0.0), _rate_row(w_old, 0.0)])  # (2, n_old)
        c_new = np.vstack([_depth_row(w_new, 0.0), _rate_row(w_new, 0.0)])  # (2, n_new)
        # min |a_new x - a_old w|^2 s.t. c_new x = c_old w: the KKT system, solved for the
        # linear map G (x = G w) so the covariance can follow.
        kkt = np.block([[2.0 * a_new.T @ a_new, c_new.T], [c_new, np.zeros((2, 2))]])
        rhs = np.vstack([2.0 * a_new.T @ a_old, c_old])                  # (n_new + 2, n_old)
        sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
        g = sol[:n_new, :]                                               # (n_new, n_old)
        assert g.shape == (n_new, n_old)
        self._x = g @ self._x
        p = g @ self._P @ g.T + np.diag(np.r_[0.0, np.full(n_new - 1, self.reading_sd_m**2)])
        self._P = 0.5 * (p + p.T)
        self._w = w_new
        self._refused_in_a_row = 0


def _depth_row(w: np.ndarray, tau_s: float) -> np.ndarray:
    row = np.empty(1 + 2 * w.size)
    row[0] = 1.0
    row[1::2] = np.cos(w * tau_s)
    row[2::2] = -np.sin(w * tau_s)
    return row


def _rate_row(w: np.ndarray, tau_s: float) -> np.ndarray:
    row = np.zeros(1 + 2 * w.size)
    row[1::2] = -w * np.sin(w * tau_s)
    row[2::2] = -w * np.cos(w * tau_s)
    return row


# -- period identification ------------------------------------------------------------------
@dataclass(frozen=True)
class SpectrumEstimate:
    """The cage's identified periods.

    Attributes
    ----------
    periods_s : tuple of float, length P
        Periods (s), largest amplitude first; ``P <= n_peaks`` (two fitted sinusoids
        closer than half the record's resolution ``2 pi / span`` are reported as one).
    amplitudes_m : tuple of float, length P
        Their amplitudes (m).
    omegas_rad_s : tuple of float, length P
        ``2 pi / periods_s``.
    mean_m : float
        The fitted mean depth (m).
    fit_ratio : float
        Residual RMS of the fit over the record's standard deviation (0: a perfect fit,
        1: no better than the mean).
    span_s : float
        The record's span (last stamp minus first).
    points : int
        Readings in the record.
    """

    periods_s: tuple[float, ...]
    amplitudes_m: tuple[float, ...]
    omegas_rad_s: tuple[float, ...]
    mean_m: float
    fit_ratio: float
    span_s: float
    points: int


#: Columns of the periodogram's trigonometric block (see :func:`_periodogram`).
_PERIODOGRAM_BLOCK = 16


def _periodogram(t: np.ndarray, y: np.ndarray, start: float, step: float, n_freq: int) -> np.ndarray:
    """Lomb-Scargle power (floating mean; scipy's ``lombscargle(..., floating_mean=True)``, 'power'
    normalisation, equal weights) of ``y`` at the ``n_freq`` frequencies ``start + j step``.

    The same formulas as scipy's, computed from sums instead of (N, F) arrays: the trigonometric
    functions of ``(start + (B q + m) step) t`` by the angle-addition identities from those of the
    B = :data:`_PERIODOGRAM_BLOCK` offsets ``m`` and of the block starts ``q``, so each sum over the
    readings is a small matrix product ((Q, N) @ (N, B)); the sums of squares by the double angle;
    the tau-shifted sums by the angle-addition identities again. Four times quicker; the power equals
    scipy's to a few 1e-15 of its peak (it only picks the fit's start: its peaks' ranks are the same).

    Parameters
    ----------
    t, y : ndarray, shape (N,)
        Centred stamps (s) and de-meaned readings.
    start, step : float
        The grid (rad/s).
    n_freq : int

    Returns
    -------
    ndarray, shape (n_freq,)
    """
    n, b = t.size, _PERIODOGRAM_BLOCK
    q = -(-n_freq // b)
    pa = np.multiply.outer(t, start + step * np.arange(b))          # (N, B)
    pb = np.multiply.outer(t, (step * b) * np.arange(q))            # (N, Q)
    ca, sa, cb, sb = np.cos(pa), np.sin(pa), np.cos(pb), np.sin(pb)

    def sums(ca: np.ndarray, sa: np.ndarray, cb: np.ndarray, sb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """sum_t cos(a + b), sum_t sin(a + b) for every (q, m), flattened to j = B q + m."""
        cbt, sbt = cb.T, sb.T
        return (cbt @ ca - sbt @ sa).ravel()[:n_freq], (cbt @ sa + sbt @ ca).ravel()[:n_freq]

    inv = 1.0 / n
    c, s = sums(ca, sa, cb, sb)
    yc, ys = sums(ca, sa, cb * y[:, None], sb * y[:, None])
    c2, s2 = sums(ca * ca - sa * sa, 2.0 * sa * ca, cb * cb - sb * sb, 2.0 * sb * cb)
    c *= inv
    s *= inv
    yc *= inv
    ys *= inv
    mean_y = inv * float(y.sum())
    cc_raw = 0.5 + (0.5 * inv) * c2  # mean cos^2 = (1 + mean cos 2x) / 2
    cs_raw = (0.5 * inv) * s2
    ss_raw = 1.0 - cc_raw
    cc, ss, cs = cc_raw - c * c, ss_raw - s * s, cs_raw - c * s
    tau = 0.5 * np.arctan2(2.0 * cs, cc - ss)
    ct, st = np.cos(tau), np.sin(tau)
    c_tau, s_tau = ct * c + st * s, ct * s - st * c
    yc_tau = ct * yc + st * ys - mean_y * c_tau
    ys_tau = ct * ys - st * yc - mean_y * s_tau
    cc_tau = ct * ct * cc_raw + 2.0 * ct * st * cs_raw + st * st * ss_raw
    ss_tau = 1.0 - cc_tau - s_tau * s_tau
    cc_tau = cc_tau - c_tau * c_tau
    eps = np.finfo(float).epsneg
    cc_tau[cc_tau < eps] = eps
    ss_tau[ss_tau < eps] = eps
    return np.asarray((yc_tau * yc_tau / cc_tau + ys_tau * ys_tau / ss_tau) * (0.5 * n))


class _SineModel:
    """Mean + k sinusoids at times ``t`` (shape (N,)) and its Jacobian, for the fit.

    The fit calls the residual and then the Jacobian at the same parameters: the cosines and sines
    of the last frequencies are kept for the second call (the same values, computed once).
    """

    def __init__(self, t: np.ndarray, k: int) -> None:
        self.t, self.k = t, k
        self._w: np.ndarray | None = None
        self._cs: list[tuple[np.ndarray, np.ndarray]] = []

    def _trig(self, p: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        w = p[3::3]
        if self._w is None or not np.array_equal(w, self._w):
            self._w = w.copy()
            self._cs = [(np.cos(wi * self.t), np.sin(wi * self.t)) for wi in w]
        return self._cs

    def model(self, p: np.ndarray) -> np.ndarray:
        y = np.full(self.t.shape, p[0])
        for i, (c, s) in enumerate(self._trig(p)):
            y += p[1 + 3 * i] * c + p[2 + 3 * i] * s
        return y

    def jacobian(self, p: np.ndarray) -> np.ndarray:
        t = self.t
        jac = np.empty((t.size, 1 + 3 * self.k))
        jac[:, 0] = 1.0
        for i, (c, s) in enumerate(self._trig(p)):
            a, b = p[1 + 3 * i], p[2 + 3 * i]
            jac[:, 1 + 3 * i] = c
            jac[:, 2 + 3 * i] = s
            jac[:, 3 + 3 * i] = t * (b * c - a * s)
        return jac


def identify_periods(t_s: np.ndarray, depth_m: np.ndarray, n_peaks: int = 1, min_period_s: float = 8.0,
                     max_period_s: float = 60.0) -> SpectrumEstimate | None:
    """Identify the cage's ``n_peaks`` strongest periods in ``[min_period_s, max_period_s]``.

    A Lomb-Scargle periodogram (irregular stamps are fine: losses) of the de-meaned record,
    floating mean, on a grid 8 times finer than the record's resolution ``2 pi / span``;
    its ``n_peaks`` highest local maxima at least one resolution apart are the start of a
    nonlinear least-squares fit of mean + sum of sinusoids, the frequencies free within the
    band.

    Parameters
    ----------
    t_s : ndarray, shape (N,)
        Reading stamps (s), any order, distinct.
    depth_m : ndarray, shape (N,)
        Cage depth readings (m).
    n_peaks : int
        Sinusoids to identify (>= 1).
    min_period_s, max_period_s : float
        The band (s), ``0 < min < max``.

    Returns
    -------
    SpectrumEstimate or None
        None for a still record (no variation), or when the record is too short: fewer
        than ``4 (1 + 3 n_peaks)`` readings, or a span shorter than :data:`MIN_CYCLES`
        times ``min_period_s``. While the span is
        shorter than ``max_period_s``, only periods up to the span are searched, and None
        is returned if a fitted period ends at that limit (it may be longer than the
        record can tell).

    Raises
    ------
    NonFiniteInputError, OutOfRangeError
        Non-finite or mismatched input, a bad band or ``n_peaks``.
    """
    t = require_finite_array("t_s", t_s).astype(float)
    y = require_finite_array("depth_m", depth_m).astype(float)
    if t.ndim != 1 or t.shape != y.shape or t.size == 0:
        raise OutOfRangeError(f"t_s and depth_m must be non-empty 1-D arrays of one length, got shapes "
                              f"{t.shape} and {y.shape}")
    require_finite(min_period_s=min_period_s, max_period_s=max_period_s)
    if not 0 < min_period_s < max_period_s:
        raise OutOfRangeError(f"the band must be 0 < min_period_s < max_period_s, got {min_period_s!r}, "
                              f"{max_period_s!r}")
    if int(n_peaks) != n_peaks or n_peaks < 1:
        raise OutOfRangeError(f"n_peaks must be a positive integer, got {n_peaks!r}")
    k = int(n_peaks)
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise OutOfRangeError("t_s must be distinct")
    span = float(t[-1] - t[0]) if t.size else 0.0
    longest_s = min(max_period_s, span / MIN_CYCLES)
    if t.size < MIN_POINTS_PER_PARAMETER * (1 + 3 * k) or longest_s <= 1.01 * min_period_s:
        return None
    sd = float(np.std(y))
    if not sd > 1e-9 * max(1.0, float(np.max(np.abs(y)))):
        return None  # a still record: no motion, no period
    w_lo, w_hi = 2.0 * math.pi / longest_s, 2.0 * math.pi / min_period_s
    resolution = 2.0 * math.pi / span
    step = resolution / OVERSAMPLING
    # The grid reaches one resolution beyond the band, so a peak at the band's edge is a
    # local maximum too (it is then started at the edge).
    grid_start = max(w_lo - resolution, 0.5 * w_lo)
    grid = np.arange(grid_start, w_hi + resolution + step, step)
    tc = t - 0.5 * (t[0] + t[-1])  # centred time: the fit's parameters stay uncorrelated
    y0 = y - float(np.mean(y))
    # The periodogram only starts the fit: every stride-th reading, at most PERIODOGRAM_POINTS
    # (0.5 s apart over 180 s, 16 per shortest period), costs a quarter of all 1440.
    stride = max(1, math.ceil(t.size / PERIODOGRAM_POINTS))
    power = _periodogram(tc[::stride], y0[::stride], grid_start, step, grid.size)
    peaks, _ = find_peaks(power, distance=OVERSAMPLING)
    if peaks.size == 0:
        peaks = np.array([int(np.argmax(power))])
    top = peaks[np.argsort(power[peaks])[::-1]]
    starts = list(np.clip(grid[top[:k]], w_lo, w_hi))
    # Fewer peaks than asked: spread the rest over the band (the fit moves them).
    extra = iter(np.geomspace(w_lo, w_hi, k + 2)[1:-1])
    while len(starts) < k:
        starts.append(next(extra))
    ws = np.array(starts, dtype=float)
    # Linear least squares of mean and components at the start frequencies.
    basis = np.column_stack([np.ones_like(tc)] + [f(w * tc) for w in ws for f in (np.cos, np.sin)])
    try:  # normal equations: a (1 + 2k)-square solve (centred time keeps it well conditioned)
        lin = np.linalg.solve(basis.T @ basis, basis.T @ y)
    except np.linalg.LinAlgError:
        lin = np.linalg.lstsq(basis, y, rcond=None)[0]
    p0 = np.empty(1 + 3 * k)
    p0[0] = lin[0]
    p0[1::3], p0[2::3], p0[3::3] = lin[1::2], lin[2::2], ws
    lo = np.full(p0.size, -np.inf)
    hi = np.full(p0.size, np.inf)
    lo[3::3], hi[3::3] = w_lo, w_hi
    # Start strictly inside the bounds (least_squares requires it).
    p0[3::3] = np.clip(p0[3::3], w_lo * (1 + 1e-9), w_hi * (1 - 1e-9))
    sine = _SineModel(tc, k)
    # The trust-region subproblem solved exactly (an SVD of the N x (1 + 3k) Jacobian): 1.5 to 1.9 times quicker
    # than LSMR's iterations through scipy's operators. Measured against LSMR: the same periods to 3e-15 (relative)
    # on a sine, to 1.2e-7 on a JONSWAP record; every bundled scenario's trace unchanged, bit for bit.
    fit = least_squares(lambda p: sine.model(p) - y, p0, jac=sine.jacobian,
                        bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=MAX_FIT_EVALUATIONS,
                        tr_solver="exact")
    p = fit.x
    w_fit = p[3::3]
    amps = np.hypot(p[1::3], p[2::3])
    # Two sinusoids within one resolution of each other are one peak the record cannot split
    # (and a near-duplicate frequency would make the internal model ill-conditioned): the
    # weaker is dropped from the report (the fit quality is that of the full fit).
    keep = np.ones(k, dtype=bool)
    for i in np.argsort(amps)[::-1]:
        if keep[i]:
            close = (np.abs(w_fit - w_fit[i]) < 0.5 * resolution) & (np.arange(k) != i)
            keep &= ~(close & (amps <= amps[i]))
    w_fit, amps = w_fit[keep], amps[keep]
    if longest_s < max_period_s and np.any(w_fit <= w_lo * (1 + 1e-3)):
        return None
    ratio = float(np.sqrt(np.mean(fit.fun**2))) / sd
    by_amp = np.argsort(amps)[::-1]
    periods = tuple(float(2.0 * math.pi / w_fit[i]) for i in by_amp)
    return SpectrumEstimate(periods_s=periods, amplitudes_m=tuple(float(amps[i]) for i in by_amp),
                            omegas_rad_s=tuple(float(w_fit[i]) for i in by_amp), mean_m=float(p[0]),
                            fit_ratio=ratio, span_s=span, points=int(t.size))


def linear_fit_ratio(t_s: np.ndarray, depth_m: np.ndarray, omegas_rad_s: np.ndarray) -> float:
    """Residual RMS over the record's sd of mean + sinusoids at fixed ``omegas_rad_s``
    (amplitudes and phases fitted linearly).

    Parameters
    ----------
    t_s, depth_m : ndarray, shape (N,)
    omegas_rad_s : ndarray, shape (K,)

    Returns
    -------
    float
        ``inf`` for a record too short or still.
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(depth_m, dtype=float)
    w = np.asarray(omegas_rad_s, dtype=float)
    sd = float(np.std(y)) if y.size else 0.0
    if y.size < 1 + 2 * w.size or not sd > 0:
        return math.inf
    tc = t - 0.5 * (t[0] + t[-1])
    basis = np.column_stack([np.ones_like(tc)] + [f(wi * tc) for wi in w for f in (np.cos, np.sin)])
    try:
        coef = np.linalg.solve(basis.T @ basis, basis.T @ y)
    except np.linalg.LinAlgError:
        coef = np.linalg.lstsq(basis, y, rcond=None)[0]
    return float(np.sqrt(np.mean((basis @ coef - y) ** 2))) / sd


class CageIdentifier:
    """Online period identification over a sliding window of cage readings.

    Memory is bounded whatever the input rate: at most ``capacity`` readings are kept (a
    ring buffer), and a reading closer than ``window_s / capacity`` after the newest kept
    one (or older than it: out of order) is skipped, so the buffer always spans the whole
    window (at 8 Hz every reading is kept with the defaults). :meth:`add`, :meth:`due` and
    :meth:`poll` when not due are O(1); :meth:`identify` costs one :func:`identify_periods`.

    A new set of periods is accepted when its fit ratio is at most ``max_fit_ratio``, it
    differs from the current set by more than ``rel_tol`` in some period (sorted periods
    compared; a different count counts as different), and, unless the record is a clear
    sinusoid (fit ratio at most :data:`CLEAN_FIT_RATIO`), it fits the record clearly
    better than the current periods do (their amplitudes re-fitted on the same record):
    its residual at most ``1 - fit_margin`` times theirs. That is the hysteresis that keeps
    noise, and an irregular sea's wandering peaks, from chattering the model (measured on
    5 min of a Tp 12 s sea: 9 acceptances, 50 without it). A clear sinusoid skips the
    residual test: its periods are precise, and an early estimate from a short record must
    be corrected at once (with the test, the noisy convergence at T = 12 and 30 s took 28
    and 50 s instead of 16 and 34).

    Parameters
    ----------
    n_peaks : int
        Sinusoids to identify.
    every_s : float
        Re-identification interval (s), default 2.
    window_s : float
        Record length used (s), default 180 (3 periods of the longest, 60 s).
    min_period_s, max_period_s : float
        The band (s), default 8 to 60.
    rel_tol : float
        Hysteresis (relative), default 0.005: below the 1 % the convergence rule promises.
    max_fit_ratio : float
        Worst accepted fit (residual RMS / record sd), default 0.9: the sinusoids must explain
        at least 19 % of the record's variance. Measured: a noisy 0.5 m sine 0.13, a JONSWAP
        sea over 200 s 0.4 to 0.8 (3 peaks) or 0.6 to 0.93 (1 peak), noise alone about 0.99.
    capacity : int
        Readings kept at most, default 2048 (33 kB).
    fit_margin : float
        Relative improvement of the residual a new set must bring, :data:`FIT_MARGIN`.
    lag_s : float
        Deferral (s) of :meth:`poll`'s identification, default 0 (in the call). When positive,
        the fit due at ``t`` starts on a worker thread over a copy of the record up to ``t``
        and its result is judged and applied by the first :meth:`poll` at ``t + lag_s`` or
        later (waiting for the thread there if it is not done), so what is accepted, and when,
        depends only on the readings and the poll times (:data:`IDENT_LAG_S`). At most one fit
        is in flight: the next is due ``every_s`` after the previous started, once it is applied.
    """

    def __init__(self, n_peaks: int = 1, every_s: float = 2.0, window_s: float = 180.0,
                 min_period_s: float = 8.0, max_period_s: float = 60.0, rel_tol: float = 0.005,
                 max_fit_ratio: float = 0.9, capacity: int = 2048, fit_margin: float = FIT_MARGIN,
                 lag_s: float = 0.0) -> None:
        _require_positive(every_s=every_s, window_s=window_s, min_period_s=min_period_s,
                          max_period_s=max_period_s, rel_tol=rel_tol, max_fit_ratio=max_fit_ratio)
        require_finite(lag_s=lag_s)
        if lag_s < 0.0:
            raise OutOfRangeError(f"lag_s must be >= 0, got {lag_s!r}")
        self.lag_s = float(lag_s)
        #: The fit in flight: (its record's end t_s, stamps, depths, its future), or None.
        self._pending: tuple[float, np.ndarray, np.ndarray, Future[SpectrumEstimate | None]] | None = None
        if int(n_peaks) != n_peaks or n_peaks < 1 or int(capacity) != capacity or capacity < 16:
            raise OutOfRangeError("n_peaks must be a positive integer and capacity an integer >= 16")
        if min_period_s >= max_period_s:
            raise OutOfRangeError("min_period_s must be below max_period_s")
        self.n_peaks = int(n_peaks)
        self.every_s = float(every_s)
        self.window_s = float(window_s)
        self.min_period_s = float(min_period_s)
        self.max_period_s = float(max_period_s)
        self.rel_tol = float(rel_tol)
        self.max_fit_ratio = float(max_fit_ratio)
        require_finite(fit_margin=fit_margin)
        if not 0.0 <= fit_margin < 1.0:
            raise OutOfRangeError(f"fit_margin must be in [0, 1), got {fit_margin!r}")
        self.fit_margin = float(fit_margin)
        self.capacity = int(capacity)
        self._min_spacing_s = self.window_s / self.capacity
        self._t = np.empty(self.capacity)
        self._y = np.empty(self.capacity)
        self._head = 0  # next slot
        self._count = 0
        self._first_s: float | None = None
        self._last_identify_s: float | None = None
        #: The accepted periods (s), largest amplitude first; None until first identified.
        self.periods_s: tuple[float, ...] | None = None
        #: The estimate behind :attr:`periods_s`, and the latest estimate (accepted or not).
        self.accepted: SpectrumEstimate | None = None
        self.latest: SpectrumEstimate | None = None
        #: Records judged (identifications completed), and the latest one's standard deviation (m) and span (s).
        self.judged = 0
        self.latest_sd_m = 0.0
        self.latest_span_s = 0.0
        #: identify() calls made, and sets of periods accepted.
        self.identifications = 0
        self.acceptances = 0
        self.readings_skipped = 0

    @property
    def omegas_rad_s(self) -> tuple[float, ...] | None:
        """``2 pi / periods_s``, or None until first identified."""
        return None if self.periods_s is None else tuple(2.0 * math.pi / p for p in self.periods_s)

    @property
    def readings(self) -> int:
        """Readings held."""
        return self._count

    def add(self, depth_m: float, stamp_s: float) -> bool:
        """Keep a reading; False if skipped (too close after, or older than, the newest). O(1)."""
        require_finite(depth_m=depth_m, stamp_s=stamp_s)
        if self._count:
            newest = self._t[(self._head - 1) % self.capacity]
            if stamp_s < newest + self._min_spacing_s:
                self.readings_skipped += 1
                return False
        else:
            self._first_s = float(stamp_s)
        self._t[self._head] = stamp_s
        self._y[self._head] = depth_m
        self._head = (self._head + 1) % self.capacity
        self._count = min(self._count + 1, self.capacity)
        return True

    def due(self, t_s: float) -> bool:
        """Whether an identification is due at ``t_s`` (``every_s`` since the last, or since the
        first reading). O(1)."""
        require_finite(t_s=t_s)
        ref = self._last_identify_s if self._last_identify_s is not None else self._first_s
        return ref is not None and t_s - ref >= self.every_s

    def window(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The readings stamped in ``[t_s - window_s, t_s]``, oldest first: (stamps, depths),
        each shape (M,)."""
        idx = (self._head - self._count + np.arange(self._count)) % self.capacity
        t, y = self._t[idx], self._y[idx]
        keep = (t >= t_s - self.window_s) & (t <= t_s)
        return t[keep], y[keep]

    def _fit(self, t: np.ndarray, y: np.ndarray) -> SpectrumEstimate | None:
        return identify_periods(t, y, self.n_peaks, self.min_period_s, self.max_period_s) if t.size else None

    def identify(self, t_s: float) -> bool:
        """Re-identify over the last ``window_s`` before ``t_s``, in the call; True if a new set of
        periods was accepted."""
        require_finite(t_s=t_s)
        self._last_identify_s = float(t_s)
        self.identifications += 1
        t, y = self.window(t_s)
        return self._judge(t, y, self._fit(t, y))

    def _start(self, t_s: float) -> None:
        """Start the fit over the record up to ``t_s`` on the worker thread (on copies: the buffer keeps filling)."""
        self._last_identify_s = float(t_s)
        self.identifications += 1
        t, y = self.window(t_s)  # fancy-indexed: copies
        n_peaks, lo, hi = self.n_peaks, self.min_period_s, self.max_period_s
        # module-level lookup at run time (a test may slow the fit down)
        fut = _fit_executor().submit(lambda: identify_periods(t, y, n_peaks, lo, hi) if t.size else None)
        self._pending = (float(t_s), t, y, fut)

    def _judge(self, t: np.ndarray, y: np.ndarray, est: SpectrumEstimate | None) -> bool:
        """Accept ``est`` (fitted on the record ``t``, ``y``) or not, against the current periods."""
        self.latest = est
        self.judged += 1
        self.latest_sd_m = float(np.std(y)) if y.size else 0.0
        self.latest_span_s = float(t[-1] - t[0]) if t.size else 0.0
        if est is None or not est.fit_ratio <= self.max_fit_ratio:
            return False
        if self.periods_s is not None:
            if len(self.periods_s) == len(est.periods_s):
                old = np.sort(np.asarray(self.periods_s))
                new = np.sort(np.asarray(est.periods_s))
                if np.all(np.abs(new - old) <= self.rel_tol * old):
                    return False
            # The current periods, their amplitudes re-fitted on this record: the new ones
            # must explain it clearly better (an irregular sea's peaks wander from record to
            # record; the model follows only what the data insist on).
            # A clear sinusoid (fit ratio at most CLEAN_FIT_RATIO) has precise periods: rel_tol
            # alone decides, so an early estimate from a short record is corrected at once.
            if est.fit_ratio > CLEAN_FIT_RATIO:
                held = linear_fit_ratio(t, y, 2.0 * np.pi / np.asarray(self.periods_s))
                if held <= self.max_fit_ratio and est.fit_ratio > (1.0 - self.fit_margin) * held:
                    return False
        self.periods_s = est.periods_s
        self.accepted = est
        self.acceptances += 1
        return True

    def poll(self, t_s: float) -> bool:
        """Identify if due (see :meth:`due`), deferred by ``lag_s``; True if a new set of periods was
        accepted (at this call). O(1) when nothing is due: call it every control step."""
        if self.lag_s == 0.0:
            return self.identify(t_s) if self.due(t_s) else False
        require_finite(t_s=t_s)
        accepted = False
        if self._pending is not None:
            started_s, t, y, fut = self._pending
            if t_s - started_s < self.lag_s - 1e-9:
                return False
            self._pending = None
            accepted = self._judge(t, y, fut.result())  # waits only if the thread is late
        if self.due(t_s):
            self._start(t_s)
        return accepted
