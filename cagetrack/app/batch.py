"""Many Monte Carlo missions at once: the thesis's controller on array-shaped state (issue 14 item 4).

:func:`fly_batch` flies m drawn missions (``cagetrack.app.montecarlo.draw_mission``) of the thesis's mission (depth
hold to the cage mean for HANDOFF_S, then cage tracking) with the thesis's controller, every state an array of
shape (m, ...): the truth's plant (its own coefficients per mission), the sensors' noise (each mission's own
generator, drawn in the single mission's order), the cage, and the control laws. The laws are the agent's own:
:func:`vehicle_agent.controllers.sliding_mode.sliding_mode_law` and
:func:`vehicle_agent.controllers.error_space.error_space_law`, which the single mission calls with one row;
there is no second copy of them here.

What the batch flies (:data:`BATCH_KEYS`): sine and JONSWAP cages (every cage key), buoyancy and trim biases,
the truth's coefficient errors, sensor noise. What it refuses (:class:`BatchRefused`): a setpoint link with
latency or loss (the stale-setpoint prediction and the setpoint-loss failsafe are not array-shaped yet), and
any other controller than the thesis's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cagetrack.cage import JonswapCage
from cagetrack.errors import CagetrackError
from cagetrack.ident.output_error import zoh
from cagetrack.mission import thesis_mission
from cagetrack.vehicle import bias_input_matrix, full_model, load_coefficients
from vehicle_agent.controllers.error_space import error_space_law
from vehicle_agent.controllers.sliding_mode import sliding_mode_law
from vehicle_agent.core import VehicleCore
from vehicle_agent.params import CONTROLLER_PRESETS, default_params

#: The draw keys the batch flies (``truth.NAME``: every scaled coefficient).
BATCH_KEYS = frozenset({"cage.model", "cage.mean_m", "cage.period_s", "cage.amplitude_m", "cage.phase_rad",
                        "cage.period_drift_s_per_min", "cage.tp_s", "cage.hs_m", "cage.gamma", "cage.harmonics",
                        "cage.seed", "vehicle.heave_force_bias_N", "vehicle.pitch_moment_bias_Nm",
                        "sensors.noise_scale", "sensors.seed", "link.seed"})
#: Keys the batch flies only at this value (the link's impairments are not array-shaped yet).
BATCH_ONLY_AT = {"link.setpoint_latency_s": 0.0, "link.setpoint_loss": 0.0}
CHANNELS = ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s")
DT_S = 0.125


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

    @property
    def error_m(self) -> np.ndarray:
        """``depth_m - cage_m``, shape (m, n)."""
        return np.asarray(self.depth_m - self.cage_m)


def check_draws(draws: Mapping[str, Any], index: int | None = None) -> None:
    """Refuse a draw the batch cannot fly, saying which key and why (:class:`BatchRefused`)."""
    where = "" if index is None else f"run {index}: "
    for key, value in draws.items():
        if key in BATCH_ONLY_AT:
            if float(value) != BATCH_ONLY_AT[key]:
                raise BatchRefused(f"{where}{key} = {value:g}: the batch flies only {key} = "
                                   f"{BATCH_ONLY_AT[key]:g} (the stale-setpoint prediction and the setpoint-loss "
                                   "failsafe are not array-shaped yet); fly it one by one")
        elif key not in BATCH_KEYS and not key.startswith("truth."):
            raise BatchRefused(f"{where}{key}: a draw key the batch does not fly; fly it one by one")
    if draws.get("cage.model") not in ("sine", "jonswap"):
        raise BatchRefused(f"{where}cage.model = {draws.get('cage.model')!r}: the batch flies sine and jonswap")


def table_refusal(table: Any) -> str | None:
    """Why the batch cannot fly ``table``'s missions (a link with latency or loss, a cage model it does not fly),
    or None; judged from the table's distributions before anything is drawn."""
    for key, only in BATCH_ONLY_AT.items():
        section, name = key.split(".")
        dist = table.dists[section][name]
        if dist.kind != "constant" or float(dist.values[0]) != only:
            return (f"{key} = {dist.text()}: the batch flies only {key} = {only:g} (the stale-setpoint prediction "
                    "and the setpoint-loss failsafe are not array-shaped yet); fly the table without --batch")
    models = set(table.dists["cage"]["model"].values)
    if not models <= {"sine", "jonswap"}:
        return f"cage.model {', '.join(sorted(models))}: the batch flies sine and jonswap"
    return None


def _plants(table: Any, draws: Sequence[Mapping[str, Any]], dt_s: float) -> tuple[np.ndarray, ...]:
    """Each mission's ZOH plant: Ad (m, 4, 4), Bd (m, 4), the bias step (m, 4), U (m,)."""
    from cagetrack.app.montecarlo import truth_coefficients

    m = len(draws)
    As = np.zeros((m, 4, 4))
    Bs = np.zeros((m, 4, 3))  # the planes, then the heave-force and pitch-moment biases
    U = np.empty(m)
    forcing = np.zeros((m, 2))
    base = load_coefficients(table.truth)  # read once, not per mission
    for i, d in enumerate(draws):
        c = truth_coefficients(table, d, base)
        full = full_model(c)
        As[i] = full.A
        Bs[i, :, 0] = full.B.ravel()
        Bs[i, :, 1:] = bias_input_matrix(c)
        U[i] = c.U
        forcing[i] = (float(d["vehicle.heave_force_bias_N"]), float(d["vehicle.pitch_moment_bias_Nm"]))
    Ad, Bd_all = zoh(As, Bs, dt_s)  # the stack in one expm, as python-control's c2d does each
    Bd = Bd_all[:, :, 0]
    bias = np.einsum("mij,mj->mi", Bd_all[:, :, 1:], forcing)
    return np.ascontiguousarray(Ad), np.ascontiguousarray(Bd), bias, U


def _cages(draws: Sequence[Mapping[str, Any]], t_s: np.ndarray) -> np.ndarray:
    """Each mission's cage depth at every step, shape (m, n) (cagetrack.cage's models, on arrays)."""
    m = len(draws)
    cage = np.empty((m, t_s.size))
    sine = [i for i, d in enumerate(draws) if d["cage.model"] == "sine"]
    if sine:
        keys = ("mean_m", "amplitude_m", "period_s", "phase_rad", "period_drift_s_per_min")
        mean, amp, period, phase, drift = (np.array([float(draws[i][f"cage.{k}"]) for i in sine])[:, None]
                                           for k in keys)
        a = drift / 60.0
        with np.errstate(divide="ignore", invalid="ignore"):
            drifting = 2.0 * math.pi / a * np.log1p(a * t_s / period) + phase
        steady = 2.0 * math.pi / period * t_s + phase
        cage[sine] = mean + amp * np.sin(np.where(a == 0.0, steady, drifting))
    jonswap = [i for i, d in enumerate(draws) if d["cage.model"] == "jonswap"]
    if jonswap:
        seas = [JonswapCage(mean_m=float(draws[i]["cage.mean_m"]), hs_m=float(draws[i]["cage.hs_m"]),
                            tp_s=float(draws[i]["cage.tp_s"]), gamma=float(draws[i]["cage.gamma"]),
                            seed=int(draws[i]["cage.seed"]), harmonics=int(draws[i]["cage.harmonics"]))
                for i in jonswap]
        cage[jonswap] = np.array([[jc.mean_m] for jc in seas]) + _harmonic_sums(seas, t_s)
    return cage


def _harmonic_sums(seas: Sequence[JonswapCage], t_s: np.ndarray) -> np.ndarray:
    """``sum_i a_i cos(w_i t_k + phi_i)`` of each sea at ``t_k = k dt``, shape (len(seas), n): a chirp z-transform.

    A sea's frequencies are ``w_i = w_0 + i dw`` (:class:`cagetrack.cage.JonswapCage`), so its sum is
    ``Re(exp(j w_0 t_k) X_k)``, ``X_k = sum_i c_i W^(i k)``, ``c_i = a_i exp(j phi_i)``, ``W = exp(j dw dt)``;
    Bluestein's ``i k = (i^2 + k^2 - (k - i)^2) / 2`` makes X a convolution, done by FFTs for all seas at once
    (instead of harmonics x steps cosines). It agrees with the cage's own sum to about 1e-13 m (the test).
    """
    n = t_s.size
    dt_s = float(t_s[1] - t_s[0]) if n > 1 else DT_S
    h = max(jc.harmonics for jc in seas)
    c = np.zeros((len(seas), h), dtype=complex)
    w0, dw = np.empty(len(seas)), np.zeros(len(seas))
    for r, jc in enumerate(seas):
        w, a, phi = jc.omega_rad_s, jc.harmonic_amplitudes_m, jc._series[2]
        c[r, : w.size] = a * np.exp(1j * phi)
        w0[r] = w[0]
        dw[r] = w[1] - w[0] if w.size > 1 else 0.0
    theta = (dw * dt_s)[:, None]
    size = 1 << int(math.ceil(math.log2(h + n - 1)))
    i = np.arange(h)
    k = np.arange(n)
    u = np.zeros((len(seas), size), dtype=complex)
    u[:, :h] = c * np.exp(0.5j * theta * i**2)
    j = np.arange(size)
    j = np.where(j < n, j, j - size)  # lags -(h - 1) .. n - 1, wrapped
    v = np.exp(-0.5j * theta * j.astype(float) ** 2)
    x = np.fft.ifft(np.fft.fft(u, axis=1) * np.fft.fft(v, axis=1), axis=1)[:, :n]
    return np.asarray(np.real(np.exp(1j * (0.5 * theta * k**2 + w0[:, None] * t_s)) * x))


def _noise(table: Any, draws: Sequence[Mapping[str, Any]], n: int) -> np.ndarray:
    """Each mission's sensor noise, shape (m, n, 4): its own generator, drawn in the single mission's order."""
    out = np.zeros((len(draws), n, 4))
    sigma0 = np.array([float(table.const("sensors", k)) for k in CHANNELS])
    for i, d in enumerate(draws):
        sigma = float(d["sensors.noise_scale"]) * sigma0
        if np.all(sigma > 0):
            # normal(0, s) is 0 + s * standard_normal (numpy's Generator), drawn in the same order
            np.random.default_rng(int(d["sensors.seed"])).standard_normal(out=out[i])
            out[i] *= sigma
        elif np.any(sigma > 0):
            raise BatchRefused("sensor noise on only some channels: fly it one by one")
    return out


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
    for i, d in enumerate(draws):
        check_draws(d, i)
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
    Ad, Bd, bias, U = _plants(table, draws, DT_S)
    cage = _cages(draws, t_s)
    noise = _noise(table, draws, n)
    hold_m = np.array([float(d["cage.mean_m"]) for d in draws])
    x = np.zeros((m, 4))
    x[:, 3] = float(table.const("mission", "initial_depth_m"))
    xcom = np.zeros((m, 2))
    depth = np.empty((m, n))
    AdT = Ad.transpose(0, 2, 1)
    for k in range(n):
        t = k * DT_S
        depth[:, k] = x[:, 3]
        z = x[:, 3] + noise[:, k, 0]
        theta = x[:, 2] + noise[:, k, 1]
        q = x[:, 1] + noise[:, k, 2]
        if t >= handoff_s - 1e-9:  # the mission's own test (MissionMode.run): the compensator starts from zero
            planes, _, _, _, nxt = error_space_law(es, (xcom[:, 0], xcom[:, 1]), q, theta, z, cage[:, k])
            xcom = np.stack(nxt, axis=1)
        else:
            planes, _, _ = sliding_mode_law(smc.gains, smc.planes_limit_rad, q, theta, z, hold_m)
        x = np.einsum("mj,mji->mi", x, AdT) + Bd * planes[:, None] + bias
    return BatchFlight(t_s, depth, cage)
