"""Many Monte Carlo missions at once: the thesis's controller on array-shaped state (issue 14 item 4).

:func:`fly_batch` flies m drawn missions (``cagetrack.app.montecarlo.draw_missions``) of the thesis's mission
(depth hold to the cage mean for HANDOFF_S, then cage tracking) with the thesis's controller, every state an array
of shape (4, m) or (m, ...): the truth's plant (its own coefficients per mission, the models built at once from
the stacked coefficients, :class:`cagetrack.vehicle.CoefficientRows`), the sensors' noise (each mission's own
generator, drawn in the single mission's order), the cage, and the control laws. The laws are the agent's own:
:func:`vehicle_agent.controllers.sliding_mode.sliding_mode_law` and
:func:`vehicle_agent.controllers.error_space.error_space_law`, which the single mission calls with one row;
there is no second copy of them here.

What the batch flies (:data:`BATCH_KEYS`): sine and JONSWAP cages (every cage key), buoyancy and trim biases,
the truth's coefficient errors, sensor noise, and the setpoint link's latency and loss (each mission's own loss
draws, as :class:`cagetrack.setpoint_link.SetpointDelay` makes them; the vehicle's target from the newest setpoint
as :class:`vehicle_agent.cage_target.CageTarget` answers it, its stale prediction fitted by the same
:func:`vehicle_agent.cage_target.sine_fit_windows`). A mission the arrays cannot fly exactly (a setpoint gap
that reaches the setpoint-loss failsafe, no setpoint by the hand-off, a cage reading outside the depth limits
the vehicle refuses) is named in :attr:`BatchFlight.unflown` and left to the one-by-one run
(:func:`cagetrack.app.montecarlo.fly_batch_runs` flies it so). It refuses (:class:`BatchRefused`) any other
controller than the thesis's and any draw key it does not know.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.fft

from cagetrack.cage import JonswapCage, jonswap_harmonics
from cagetrack.errors import CagetrackError
from cagetrack.ident.output_error import zoh
from cagetrack.mission import thesis_mission
from cagetrack.vehicle import CoefficientRows, bias_input_matrix, full_matrices, load_coefficients
from vehicle_agent.cage_target import history_length, sine_fit_windows
from vehicle_agent.controllers.error_space import error_space_law
from vehicle_agent.controllers.sliding_mode import sliding_mode_law
from vehicle_agent.core import VehicleCore
from vehicle_agent.params import CONTROLLER_PRESETS, default_params

#: The draw keys the batch flies (``truth.NAME``: every scaled coefficient).
BATCH_KEYS = frozenset({"cage.model", "cage.mean_m", "cage.period_s", "cage.amplitude_m", "cage.phase_rad",
                        "cage.period_drift_s_per_min", "cage.tp_s", "cage.hs_m", "cage.gamma", "cage.harmonics",
                        "cage.seed", "vehicle.heave_force_bias_N", "vehicle.pitch_moment_bias_Nm",
                        "sensors.noise_scale", "sensors.seed", "link.seed", "link.setpoint_latency_s",
                        "link.setpoint_loss"})
CHANNELS = ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s")
DT_S = 0.125
#: Missions a cage is computed for at once (its temporaries, 128 x 1,400 complex, stay in the cache).
ROWS = 128


class BatchRefused(CagetrackError):
    """A draw (or a table) the batch cannot fly; fly it one by one (``cagetrack montecarlo`` without --batch)."""


@dataclass(frozen=True)
class BatchFlight:
    """m missions' truth, one row a mission.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
    depth_m, cage_m : ndarray, shape (m, n)
        The truth's depth and the cage's depth at each step (``error_m = depth_m - cage_m``).
    """

    t_s: np.ndarray
    depth_m: np.ndarray
    cage_m: np.ndarray
    #: Missions not flown here (their rows NaN), each with why: fly them one by one.
    unflown: Mapping[int, str] = field(default_factory=dict)

    @property
    def error_m(self) -> np.ndarray:
        """``depth_m - cage_m``, shape (m, n)."""
        return np.asarray(self.depth_m - self.cage_m)


def check_draws(draws: Mapping[str, Any], index: int | None = None) -> None:
    """Refuse a draw the batch cannot fly, saying which key and why (:class:`BatchRefused`)."""
    where = "" if index is None else f"run {index}: "
    for key in draws:
        if key not in BATCH_KEYS and not key.startswith("truth."):
            raise BatchRefused(f"{where}{key}: a draw key the batch does not fly; fly it one by one")
    if draws.get("cage.model") not in ("sine", "jonswap"):
        raise BatchRefused(f"{where}cage.model = {draws.get('cage.model')!r}: the batch flies sine and jonswap")


def table_refusal(table: Any) -> str | None:
    """Why the batch cannot fly ``table``'s missions (a cage model it does not fly), or None; judged from the
    table's distributions before anything is drawn."""
    models = set(table.dists["cage"]["model"].values)
    if not models <= {"sine", "jonswap"}:
        return f"cage.model {', '.join(sorted(models))}: the batch flies sine and jonswap"
    return None


def _column(draws: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    """One draw key over the missions, shape (m,)."""
    return np.array([d[key] for d in draws], dtype=float)


def _plants(table: Any, draws: Sequence[Mapping[str, Any]], dt_s: float) -> tuple[np.ndarray, ...]:
    """Each mission's ZOH plant: Ad (m, 4, 4), Bd (m, 4), the bias step (m, 4); all missions' models built at
    once from their stacked coefficients (:class:`cagetrack.vehicle.CoefficientRows`: the single mission's
    operations, row by row)."""
    m = len(draws)
    base = load_coefficients(table.truth)  # read once, not per mission
    rows = CoefficientRows.scaled(base, {n: _column(draws, f"truth.{n}") for n in table.scaled}, m)
    As, Bs_planes = full_matrices(rows)
    Bs = np.concatenate([Bs_planes, bias_input_matrix(rows)], axis=2)  # the planes, then the two biases
    forcing = np.stack([_column(draws, "vehicle.heave_force_bias_N"), _column(draws, "vehicle.pitch_moment_bias_Nm")],
                       axis=1)
    Ad, Bd_all = zoh(As, Bs, dt_s)  # the stack in one expm, as python-control's c2d does each
    Bd = Bd_all[:, :, 0]
    bias = np.einsum("mij,mj->mi", Bd_all[:, :, 1:], forcing)
    return np.ascontiguousarray(Ad), np.ascontiguousarray(Bd), bias


def _cages(draws: Sequence[Mapping[str, Any]], t_s: np.ndarray, need_rate: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Each mission's cage depth and depth rate at every step, each shape (m, n) (cagetrack.cage's models, on
    arrays); the rate only for the missions ``need_rate`` (shape (m,)), 0 for the others."""
    m = len(draws)
    cage = np.empty((m, t_s.size))
    rate = np.zeros((m, t_s.size))
    models = [d["cage.model"] for d in draws]
    sine = [i for i, model in enumerate(models) if model == "sine"]
    if sine:
        chosen = [draws[i] for i in sine]
        keys = ("mean_m", "amplitude_m", "period_s", "phase_rad", "period_drift_s_per_min")
        mean, amp, period, phase, drift = (_column(chosen, f"cage.{k}")[:, None] for k in keys)
        a = drift / 60.0
        for lo in range(0, len(sine), ROWS):  # a block of rows at a time: its temporaries stay in the cache
            sl = slice(lo, lo + ROWS)
            # CageMotion's phase: drifting (a != 0) or steady, each computed only for its own rows
            arg = np.empty((len(sine[sl]), t_s.size))
            on = a[sl, 0] != 0.0
            aa, pp = a[sl][on], period[sl][on]
            arg[on] = 2.0 * math.pi / aa * np.log1p(aa * t_s / pp) + phase[sl][on]
            arg[~on] = 2.0 * math.pi / period[sl][~on] * t_s + phase[sl][~on]
            block = np.array(sine[sl])
            if np.any(want := need_rate[block]):  # CageMotion.rate_m_s
                cos = np.cos(arg[want])
                drifting = on[want]
                w = 2.0 * math.pi / period[sl][want]
                amp_w = amp[sl][want] * w
                drift_w = amp[sl][want] * 2.0 * math.pi / (period[sl][want] + drift[sl][want] * t_s / 60.0)
                rate[block[want]] = np.where(drifting[:, None], drift_w, amp_w) * cos
            np.sin(arg, out=arg)
            arg *= amp[sl]
            arg += mean[sl]
            cage[sine[sl]] = arg
    jonswap = [i for i, model in enumerate(models) if model == "jonswap"]
    for h in sorted({int(draws[i]["cage.harmonics"]) for i in jonswap}):
        rows = [i for i in jonswap if int(draws[i]["cage.harmonics"]) == h]
        chosen = [draws[i] for i in rows]
        hs, tp, gamma, mean = (_column(chosen, f"cage.{k}") for k in ("hs_m", "tp_s", "gamma", "mean_m"))
        for row in zip(hs, tp, gamma, mean, strict=True):  # the checks JonswapCage makes of each
            JonswapCage(mean_m=row[3], hs_m=row[0], tp_s=row[1], gamma=row[2], harmonics=h)
        w, amp = jonswap_harmonics(hs, tp, gamma, h)
        # each sea's phases from its own seed, as JonswapCage draws them
        phi = np.array([np.random.Generator(np.random.PCG64(int(d["cage.seed"]))).uniform(0.0, 2.0 * math.pi, h)
                        for d in chosen])
        coef = amp * np.exp(1j * phi)
        # the rate (JonswapCage.rate_m_s: -sum a_i w_i sin(w_i t + phi_i)) with the same transform, where wanted
        want = need_rate[rows]
        rows_a = np.array(rows)
        for lo in range(0, len(rows), ROWS):
            sl = slice(lo, lo + ROWS)
            wanted = np.flatnonzero(want[sl])
            sums = _harmonic_sums(w[sl], coef[sl], t_s, wanted, 1j * w[sl][wanted] * coef[sl][wanted])
            cage[rows_a[sl]] = mean[sl, None] + sums[0]
            if wanted.size:
                rate[rows_a[sl][wanted]] = sums[1]
    return cage, rate


def _chirp(alpha: np.ndarray, beta: np.ndarray, n: int) -> np.ndarray:
    """``exp(j (alpha k + beta k^2))`` for ``k = 0 .. n - 1``, shape (m, n) (``alpha``, ``beta`` shape (m, 1)).

    With ``k = a + b`` (``a`` a multiple of ``B ~ sqrt(n)``, ``0 <= b < B``) it is ``exp(j (alpha a + beta a^2))
    exp(j (alpha b + beta b^2)) exp(j 2 beta a)^b``: two tables of ``sqrt(n)`` exponentials and a running product
    of at most B factors (relative error about B ulp, below the exponentials' own at these arguments) instead of
    n complex exponentials.
    """
    m = alpha.shape[0]
    blk = int(math.isqrt(max(n - 1, 0))) + 1
    a = np.arange(-(-n // blk)) * float(blk)
    b = np.arange(blk, dtype=float)
    power = np.empty((m, a.size, blk), dtype=complex)
    power[:, :, 0] = 1.0
    power[:, :, 1:] = np.exp(2j * beta * a)[:, :, None]
    np.cumprod(power, axis=2, out=power)
    power *= np.exp(1j * (alpha * a + beta * a**2))[:, :, None]
    power *= np.exp(1j * (alpha * b + beta * b**2))[:, None, :]
    return power.reshape(m, a.size * blk)[:, :n]


def _harmonic_sums(w: np.ndarray, c: np.ndarray, t_s: np.ndarray, rows2: np.ndarray | None = None,
                   c2: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``sum_i Re(c_i exp(j w_i t_k))`` of each sea at ``t_k = k dt``, shape (m, n): a chirp z-transform; and the
    same sums of the coefficients ``c2`` (shape (len(rows2), h)) of the seas ``rows2``, shape (len(rows2), n)
    (their chirps and kernel shared).

    Parameters
    ----------
    w : ndarray, shape (m, h)
        Each sea's frequencies, equally spaced: ``w_i = w_0 + i dw`` (:func:`cagetrack.cage.jonswap_harmonics`).
    c : ndarray, shape (m, h)
        ``a_i exp(j phi_i)``.
    t_s : ndarray, shape (n,)

    Each sum is ``Re(exp(j w_0 t_k) X_k)``, ``X_k = sum_i c_i W^(i k)``, ``W = exp(j theta)``, ``theta = dw dt``;
    Bluestein's ``i k = (i^2 + k^2 - (k - i)^2) / 2`` makes X a convolution with the chirp
    ``v_l = exp(-j theta l^2 / 2)`` (even in l), done by FFTs for all seas at once (instead of harmonics x steps
    cosines), and ``exp(j w_0 t_k) exp(j theta k^2 / 2)`` is one more chirp (:func:`_chirp`). It agrees with the
    cage's own sum to about 1e-13 m (the test).
    """
    m, h = w.shape
    n = t_s.size
    dt_s = float(t_s[1] - t_s[0]) if n > 1 else DT_S
    w0 = w[:, :1]
    theta = (w[:, 1:2] - w0) * dt_s if h > 1 else np.zeros((m, 1))
    v = _chirp(np.zeros((m, 1)), -0.5 * theta, max(n, h))  # lags 0 .. max(n, h) - 1
    size = scipy.fft.next_fast_len(n + h - 1)
    kern = np.zeros((m, size), dtype=complex)
    kern[:, :n] = v[:, :n]
    kern[:, size - h + 1:] = v[:, h - 1:0:-1]  # lags -(h - 1) .. -1, wrapped
    kern_f = scipy.fft.fft(kern, axis=1, overwrite_x=True)
    out = _chirp(w0 * dt_s, 0.5 * theta, n)

    def sums(coef: np.ndarray, rows: slice | np.ndarray) -> np.ndarray:
        u = np.zeros((coef.shape[0], size), dtype=complex)
        u[:, :h] = coef * np.conj(v[rows, :h])
        spec = scipy.fft.fft(u, axis=1, overwrite_x=True)
        spec *= kern_f[rows]
        x = scipy.fft.ifft(spec, axis=1, overwrite_x=True)[:, :n]
        o = out[rows]
        return np.asarray(o.real * x.real - o.imag * x.imag)

    first = sums(c, slice(None))
    second = sums(c2, rows2) if rows2 is not None and c2 is not None and rows2.size else np.empty((0, n))
    return first, second


def _noise(table: Any, draws: Sequence[Mapping[str, Any]], n: int) -> np.ndarray:
    """Each mission's sensor noise on depth, pitch and pitch rate (what the thesis's laws read), shape (3, n, m):
    its own generator, drawn in the single mission's order (per step: depth, pitch, pitch rate, depth rate)."""
    m = len(draws)
    out = np.empty((3, n, m))
    sigma0 = np.array([float(table.const("sensors", k)) for k in CHANNELS])
    scale = _column(draws, "sensors.noise_scale")
    sigma = scale[:, None] * sigma0  # (m, 4)
    if np.any(np.any(sigma > 0, axis=1) & ~np.all(sigma > 0, axis=1)):
        raise BatchRefused("sensor noise on only some channels: fly it one by one")
    block = 32  # missions generated per block, then laid step by step (a cache-sized transpose)
    buf = np.zeros((block, n, 4))
    for lo in range(0, m, block):
        hi = min(m, lo + block)
        for i in range(lo, hi):
            if sigma[i, 0] > 0:
                # normal(0, s) is 0 + s * standard_normal (numpy's Generator), drawn in the same order
                np.random.Generator(np.random.PCG64(int(draws[i]["sensors.seed"]))).standard_normal(out=buf[i - lo])
            else:
                buf[i - lo] = 0.0
        np.multiply(buf[: hi - lo, :, :3].transpose(2, 1, 0), sigma[lo:hi, :3].T[:, None, :], out=out[:, :, lo:hi])
    return out


def _loss_draws(draws: Sequence[Mapping[str, Any]], n: int) -> np.ndarray:
    """Which of each mission's n cage readings the link loses, shape (m, n): its own generator, one uniform
    double a reading in order, as :class:`cagetrack.setpoint_link.SetpointDelay` draws them (none when the loss
    is 0)."""
    lost = np.zeros((len(draws), n), dtype=bool)
    for i, d in enumerate(draws):
        if (p := float(d["link.setpoint_loss"])) > 0.0:
            lost[i] = np.random.default_rng(int(d["link.seed"])).random(n) < p
    return lost


def _run_starts(a: np.ndarray) -> np.ndarray:
    """Where each run of equal values of the sorted, non-empty ``a`` (shape (k,)) starts, shape (k,) bool."""
    starts = np.empty(a.size, dtype=bool)
    starts[0] = True
    np.not_equal(a[1:], a[:-1], out=starts[1:])
    return starts


def _targets(draws: Sequence[Mapping[str, Any]], t_s: np.ndarray, cage: np.ndarray, rate: np.ndarray,
             linked: np.ndarray, tracking: np.ndarray, params: Any) -> tuple[np.ndarray, dict[int, str]]:
    """The cage target the vehicle tracks at each step, shape (n, m), and the missions the arrays cannot fly.

    Each cage reading (stamp ``t_k``) crosses the link as :class:`cagetrack.setpoint_link.SetpointDelay` carries
    it: lost, or released at the first step ``t_j`` with ``t_k + latency <= t_j + 1e-9``; the vehicle takes the
    newest released at a step (the in-process loop's ``due[-1]``). The target is then
    :meth:`vehicle_agent.cage_target.CageTarget.depth_at` of the newest: the reading itself at age 0, its
    extrapolation up to SP_STALE_S, past it the sine of the design period fitted to the last period of readings
    (:func:`vehicle_agent.cage_target.sine_fit_windows`). Only the ``linked`` missions (shape (m,): a latency or
    a loss) go through the delay line, and only the ``tracking`` steps (shape (n,)) are asked.
    """
    m, n = cage.shape
    stale_s, period_s = float(params["SP_STALE_S"]), float(params["CAGE_PERIOD_S"])
    if history_length(period_s) < int(period_s / DT_S) + 1:  # a period outgrows CageTarget's history (< 0.5 s)
        raise BatchRefused(f"CAGE_PERIOD_S {period_s:g} s: a period of setpoints outgrows the cage target's history")
    lo_m, hi_m = float(params["DEPTH_MIN_M"]), float(params["DEPTH_MAX_M"])
    target = cage.T.copy()  # a perfect link's target is the cage itself (age 0); so fly the unflown, then dropped
    unflown: dict[int, str] = {}
    latency = _column(draws, "link.setpoint_latency_s")
    sub = np.flatnonzero(linked)  # the missions whose link delays or loses readings
    pushed_all = np.ones((m, n), dtype=bool)
    gap = np.zeros(m, dtype=bool)
    j0 = int(np.argmax(tracking)) if np.any(tracking) else n  # tracking: the steps from j0 on (t >= the hand-off)
    if not np.all(tracking[j0:]):
        raise BatchRefused("tracking steps that are not the mission's last")
    if sub.size:
        pushed, newest = _deliveries(latency[sub], _loss_draws([draws[i] for i in sub.tolist()], n), t_s)
        pushed_all[sub] = pushed
        k_star = newest[:, j0:]  # (r, n - j0): the newest setpoint at each tracking step
        age = np.where(k_star >= 0, t_s[j0:][None, :] - t_s[np.maximum(k_star, 0)], np.inf)
        gap[sub] = np.any(age > float(params["FS_SP_PREDICT_S"]) - 1e-6, axis=1)
    outside = np.any((cage < lo_m) | (cage > hi_m), axis=1)  # a reading out of the limits, then: one pushed?
    for i in np.flatnonzero(outside).tolist():
        outside[i] = bool(np.any(pushed_all[i] & ((cage[i] < lo_m) | (cage[i] > hi_m))))
    for i in np.flatnonzero(outside | gap).tolist():
        unflown[i] = ("a cage setpoint outside the depth limits (the vehicle refuses it)" if outside[i] else
                      "a setpoint gap that reaches FS_SP_PREDICT_S (the setpoint-loss failsafe), or no setpoint "
                      "by the hand-off")
    if not sub.size:
        return target, unflown
    if not np.all(keep := ~(outside | gap)[sub]):
        sub, pushed, k_star, age = sub[keep], pushed[keep], k_star[keep], age[keep]
        if not sub.size:
            return target, unflown
    ks_shape = k_star.shape
    flat = (sub[:, None] * n + k_star).ravel()  # (mission, newest reading) as one index into the (m, n) arrays
    del k_star, newest
    ag = age.ravel()
    out = np.take(rate, flat)  # extrapolated (CageTarget.depth_at): reading + rate * age, made in place
    out *= ag
    out += np.take(cage, flat)
    fresh = ag <= 1e-9
    out[fresh] = np.take(cage, flat[fresh])
    stale = ag > stale_s
    if np.any(stale):
        # one fit a (mission, newest reading); ``flat`` is sorted (rows in order, the newest never older), so
        # its distinct values are where it changes
        asked = flat[stale]
        starts = _run_starts(asked)
        key, where = asked[starts], np.cumsum(starts) - 1
        fr, fk = key // n, key % n
        width = int(math.floor(period_s / DT_S))  # stamps (k* - k) dt <= period: k >= k* - width
        # only the rows and the columns the windows reach
        row_starts = _run_starts(fr)
        fit_rows, fr = fr[row_starts], np.cumsum(row_starts) - 1
        c0 = max(0, int(fk.min()) - width)
        cols = slice(c0, int(fk.max()) + 1)
        on_sub = np.searchsorted(sub, fit_rows)
        mean, a, b = sine_fit_windows(t_s[None, cols], cage[fit_rows, cols], pushed[on_sub, cols], fr,
                                      np.maximum(fk - width, 0) - c0, fk - c0, period_s)
        omega = 2.0 * math.pi / period_s
        ts = t_s[j0 + np.nonzero(stale.reshape(ks_shape))[1]]
        out[stale] = mean[where] + a[where] * np.cos(omega * ts) + b[where] * np.sin(omega * ts)
    if sub.size == m:
        target[j0:] = out.reshape(m, -1).T
    else:
        target[j0:, sub] = out.reshape(sub.size, -1).T
    return target, unflown


def _deliveries(latency: np.ndarray, lost: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What the vehicle receives of r missions' cage readings (one a step, stamped ``t_s``), through each
    mission's delay line (:class:`cagetrack.setpoint_link.SetpointDelay`: ``latency`` shape (r,), ``lost``
    shape (r, n)): which readings it pushes (shape (r, n)) and the newest pushed by each step (shape (r, n);
    -1: none yet)."""
    r, n = lost.shape
    pushed = np.empty((r, n), dtype=bool)
    newest = np.empty((r, n), dtype=int)
    # A latency clear of a step's edge (by far more than t_k + latency's rounding) delays every reading by the
    # same d steps: released at k + d, one a step; only a latency within 1e-11 s of an edge takes the exact way.
    d = np.maximum(np.ceil((latency - 1e-9) / DT_S), 0.0)
    clear = (np.abs(latency - (d * DT_S + 1e-9)) > 1e-11) & (np.abs(latency - ((d - 1) * DT_S + 1e-9)) > 1e-11)
    idx = np.arange(n)
    for steps in np.unique(d[clear]).astype(int).tolist():
        rows = np.flatnonzero(clear & (d == steps))
        p = ~lost[rows] & (idx < n - steps)[None, :]
        pushed[rows] = p
        last = np.maximum.accumulate(np.where(p, idx, -1), axis=1)
        newest[rows, :steps] = -1
        newest[rows, steps:] = last[:, :n - steps] if steps < n else -1
    if np.all(clear):
        return pushed, newest
    edge = np.flatnonzero(~clear)
    pushed[edge], newest[edge] = _deliveries_exact(latency[edge], lost[edge], t_s)
    return pushed, newest


def _deliveries_exact(latency: np.ndarray, lost: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_deliveries` comparison by comparison, as the delay line makes them."""
    r, n = lost.shape
    # each reading's release step: the first j with t_k + latency <= t_j + 1e-9 (n: never), the grid's guess
    # then the exact comparisons the delay line makes
    thresholds = np.append(t_s + 1e-9, np.inf)
    arrive = t_s[None, :] + latency[:, None]
    released = np.clip(np.ceil((arrive - 1e-9) / DT_S).astype(int), 0, n)
    released -= (released > 0) & (thresholds[np.maximum(released - 1, 0)] >= arrive)
    released += thresholds[released] < arrive
    idx = np.arange(n)
    kept = ~lost & (released < n)
    # a reading released at the same step as a later one is never pushed (the loop takes only the newest)
    first_kept = np.minimum.accumulate(np.where(kept, idx, n)[:, ::-1], axis=1)[:, ::-1]  # at or after k
    after = np.concatenate([first_kept[:, 1:], np.full((r, 1), n)], axis=1)
    pushed = kept & ((after == n) | (np.take_along_axis(released, np.minimum(after, n - 1), axis=1) != released))
    last_pushed = np.maximum.accumulate(np.where(pushed, idx, -1), axis=1)
    # the newest reading released by step j: how many readings are released by then, less one
    by_step = np.bincount((np.arange(r)[:, None] * (n + 1) + released).ravel(), minlength=r * (n + 1))
    upto = np.cumsum(by_step.reshape(r, n + 1)[:, :n], axis=1) - 1
    newest = np.where(upto >= 0, np.take_along_axis(last_pushed, np.maximum(upto, 0), axis=1), -1)
    return pushed, newest


def fly_batch(table: Any, draws: Sequence[Mapping[str, Any]]) -> BatchFlight:
    """Fly the missions ``draws`` of ``table`` (a :class:`cagetrack.app.montecarlo.SeaStateTable`) with the
    thesis's controller, all at once.

    Parameters
    ----------
    table : SeaStateTable
    draws : sequence of m dict
        Each as :func:`cagetrack.app.montecarlo.draw_mission` returns it.

    Returns
    -------
    BatchFlight

    Raises
    ------
    BatchRefused
        A draw with a key the batch does not fly (:func:`check_draws`), or a table whose mission it cannot.
    """
    if not draws:
        raise BatchRefused("no missions to fly")
    checked: set[frozenset[str]] = set()
    for i, d in enumerate(draws):
        keys = frozenset(d)
        if keys in checked:  # the same keys as a draw checked already: only the values that matter
            if d["cage.model"] not in ("sine", "jonswap"):
                check_draws(d, i)
        else:
            check_draws(d, i)
            checked.add(keys)
    n = int(round(table.duration_s / DT_S))
    t_s = np.arange(n) * DT_S
    m = len(draws)
    # The thesis's controller exactly as the single mission builds it (the design is the table's, the same for all)
    params = {**CONTROLLER_PRESETS["thesis"], "HANDOFF_S": table.handoff_s,
              "CAGE_PERIOD_S": float(table.const("mission", "design_period_s")), "MIS_DEPTH_M": 3.0}
    core = VehicleCore(load_coefficients(table.truth), default_params(**params))
    es, smc = core.ctx.es, core.ctx.smc
    plan = thesis_mission(3.0, table.handoff_s)
    handoff_s = plan[0].duration_s
    Ad, Bd, bias = _plants(table, draws, DT_S)
    linked = (_column(draws, "link.setpoint_latency_s") > 0.0) | (_column(draws, "link.setpoint_loss") > 0.0)
    cage, rate = _cages(draws, t_s, linked)
    noise_z, noise_theta, noise_q = _noise(table, draws, n)
    tracking = t_s >= handoff_s - 1e-9  # the mission's own test (MissionMode.run)
    # (n, m): a step's row contiguous
    target, unflown = _targets(draws, t_s, cage, rate, linked, tracking, core.ctx.params)
    hold_m = _column(draws, "cage.mean_m")
    # the state as (4, m) and the plant as (4, 4, m): a step's products run along the missions, contiguous
    Ad4 = np.ascontiguousarray(Ad.transpose(1, 2, 0))
    Bd4 = np.ascontiguousarray(Bd.T)
    bias4 = np.ascontiguousarray(bias.T)
    x = np.zeros((4, m))
    x[3] = float(table.const("mission", "initial_depth_m"))
    xcom = (np.zeros(m), np.zeros(m))  # the compensator's (xcom1, xcom2), each shape (m,)
    depth = np.empty((n, m))
    for k in range(n):
        depth[k] = x[3]
        z = x[3] + noise_z[k]
        theta = x[2] + noise_theta[k]
        q = x[1] + noise_q[k]
        if tracking[k]:  # the compensator starts from zero
            planes, _, _, _, xcom = error_space_law(es, xcom, q, theta, z, target[k])
        else:
            planes, _, _ = sliding_mode_law(smc.gains, smc.planes_limit_rad, q, theta, z, hold_m)
        x = np.einsum("ijm,jm->im", Ad4, x) + Bd4 * planes + bias4
    depth = np.ascontiguousarray(depth.T)
    if unflown:
        depth[list(unflown)] = np.nan
    return BatchFlight(t_s, depth, cage, unflown)
