"""The vehicle's failsafes: rules fed with times and samples, returning what to do. No I/O.

Each rule fires once, when its condition has held for its declared time (the FS_* parameters
of :mod:`vehicle_agent.params`), and clears only as documented in ``docs/safety.md``: a rule
that clears never changes the mode back, the operator re-commands. What a rule asks for is an
:class:`Action` (the mode to enter, the text and MAVLink severity to say); the caller
(:class:`vehicle_agent.step.StepRunner` for the sample rules, :class:`vehicle_agent.node.AgentNode`
for the wall-clock rules) applies it and reports it.

Two clocks, on purpose: the ground link and the sensor link are judged on the wall clock
(heartbeats and sensor frames arrive in wall time, lockstep or not); the sensor values and the
cage setpoints on the vehicle's time (the samples' stamps), so a lockstep run faster than real
time judges them exactly as a real-time one.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

import numpy as np

from cagetrack.modes import Mode
from cagetrack.vehicle import VehicleCoefficients, design_model
from vehicle_agent.context import PHYSICAL_RANGE, SensorSample
from vehicle_agent.params import GCS_ACTIONS as GCS_ACTIONS  # FS_GCS_ENABLE's choices, in order


class GcsAction(IntEnum):
    """What the ground-link failsafe does (FS_GCS_ENABLE)."""

    CONTINUE = 0  # say so, carry on
    DEPTH_HOLD = 1  # hold the depth the vehicle is at
    SURFACE = 2


@dataclass(frozen=True)
class Action:
    """What a failsafe asks of the vehicle: a text to say and, unless ``mode`` is None, a mode.

    Attributes
    ----------
    rule : str
        ``"gcs"``, ``"gcs_never"``, ``"setpoint"``, ``"sensor"``, ``"depth_limit"``, ``"sensor_link"``, ``"time"``.
    text : str
    severity : str
        A key of :data:`cagetrack.messages.SEVERITY` (``"critical"`` when the rule acts).
    mode : Mode or None
        The mode to enter; None to say only (a warning, or a rule clearing).
    hold_depth_m : float or None
        With ``mode`` DEPTH_HOLD: the depth to hold.
    """

    rule: str
    text: str
    severity: str
    mode: Mode | None = None
    hold_depth_m: float | None = None


class Reading(Protocol):
    """A sensor step as it came: any value, NaN where one is missing or unusable."""

    @property
    def t_s(self) -> float: ...
    @property
    def depth_m(self) -> float: ...
    @property
    def pitch_rad(self) -> float: ...
    @property
    def pitch_rate_rad_s(self) -> float: ...
    @property
    def depth_rate_m_s(self) -> float: ...


def _usable(name: str, value: float) -> bool:
    lo, hi = PHYSICAL_RANGE[name]
    return math.isfinite(value) and lo <= value <= hi


# --- the blind ascent --------------------------------------------------------------------------

def _ascent_gains(coeffs: VehicleCoefficients) -> tuple[float, np.ndarray | None]:
    """Design model pieces: steady depth rate per rad of planes, and the coast gain (2,) or None.

    The coast gain g gives the depth still to come with planes neutral from (q, theta):
    z_final - z = g @ (q, theta); None when the attitude dynamics are not stable (no final depth).
    """
    model = design_model(coeffs)
    A, B = model.A, model.B.ravel()
    A2, B2, c = A[:2, :2], B[:2], A[2, :2]  # attitude (q, theta) and zdot = c @ (q, theta)
    rate_per_rad = float(-c @ np.linalg.solve(A2, B2))
    coast = -c @ np.linalg.inv(A2) if np.all(np.linalg.eigvals(A2).real < 0) else None
    return rate_per_rad, coast


def _discrete(coeffs: VehicleCoefficients, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The design model's zero-order hold over ``dt_s`` (:meth:`LinearModel.discretize`): Ad (3, 3), Bd (3,)."""
    Ad, Bd = design_model(coeffs).discretize(dt_s)
    return Ad, Bd.ravel()


@dataclass(frozen=True)
class BlindAscent:
    """Planes up without a depth sensor, for as long as the design model says the surface needs, then neutral.

    The linear plant has no surface, so planes held up would climb on for ever (and a real vehicle
    would broach pitched up): the planes go neutral once the model, coasting from its predicted
    state, comes to rest at the surface.

    Attributes
    ----------
    start_s : float
        Vehicle time the ascent starts.
    planes_rad : float
        The up angle (its sign from the design model: the one that makes the vehicle rise).
    up_s : float
        How long the planes stay up.
    from_depth_m : float
        The last trusted depth it starts from.
    depth_m : ndarray, shape (n,)
        The model's depth every ``dt_s`` from ``start_s`` (dead reckoning, for telemetry).
    dt_s : float
    """

    start_s: float
    planes_rad: float
    up_s: float
    from_depth_m: float
    depth_m: np.ndarray
    dt_s: float = 0.125

    def planes_at(self, t_s: float) -> float:
        """The planes at ``t_s``: up during the ascent, neutral after (and before it starts)."""
        return self.planes_rad if 0.0 <= t_s - self.start_s < self.up_s - 1e-9 else 0.0

    def depth_at(self, t_s: float) -> float:
        """The model's depth at ``t_s`` (the last one past the end of the prediction)."""
        k = int(round((t_s - self.start_s) / self.dt_s))
        return float(self.depth_m[min(max(k, 0), self.depth_m.size - 1)])


def plan_blind_ascent(coeffs: VehicleCoefficients, start_s: float, depth_m: float, pitch_rad: float,
                      pitch_rate_rad_s: float, up_rad: float, limit_rad: float, max_s: float,
                      dt_s: float = 0.125, coast_s: float = 120.0) -> BlindAscent:
    """The blind ascent from the last trusted state (see :class:`BlindAscent`).

    Parameters
    ----------
    coeffs : VehicleCoefficients
        The design model's (heave-free, eq 53/54).
    start_s : float
    depth_m, pitch_rad, pitch_rate_rad_s : float
        The last trusted state.
    up_rad : float
        Magnitude of the up angle (FS_BLIND_UP_RAD), clipped to ``limit_rad``.
    limit_rad : float
        The planes limit.
    max_s : float
        The longest the planes stay up (FS_BLIND_MAX_S).
    """
    rate_per_rad, coast = _ascent_gains(coeffs)
    planes = -math.copysign(min(abs(up_rad), limit_rad), rate_per_rad)  # rising is a negative depth rate
    Ad, Bd = _discrete(coeffs, dt_s)
    x = np.array([pitch_rate_rad_s, pitch_rad, depth_m])
    zs = [depth_m]
    k = 0
    def arrives(x: np.ndarray) -> bool:
        final = float(x[2]) + (float(coast @ x[:2]) if coast is not None else 0.0)
        return final <= 0.0
    while not arrives(x) and k * dt_s < max_s - 1e-9:
        x = Ad @ x + Bd * planes
        zs.append(float(x[2]))
        k += 1
    for _ in range(int(coast_s / dt_s)):
        x = Ad @ x
        zs.append(float(x[2]))
    return BlindAscent(start_s, planes, k * dt_s, depth_m, np.array(zs), dt_s)


# --- the rules -----------------------------------------------------------------------------------

class GroundLinkRule:
    """Ground-station heartbeat loss (FS_GCS_ENABLE, FS_GCS_TIMEOUT, FS_GCS_NEVER_S), on the wall clock.

    Once a ground heartbeat was heard: FS_GCS_TIMEOUT without one fires FS_GCS_ENABLE's action; the
    next heartbeat clears it (the mode stays). Never heard one: a warning FS_GCS_TIMEOUT after the
    first sensor step, and FS_GCS_ENABLE's action FS_GCS_NEVER_S after it (0: never); a heartbeat
    clears that too.
    """

    def __init__(self) -> None:
        self.last_heartbeat_s: float | None = None
        self.first_sample_s: float | None = None
        self.fired = False
        self._never_warned = False
        self._never_fired = False

    def sample(self, wall_s: float) -> None:
        """A sensor step arrived at ``wall_s`` (the never-heard rule counts from the first)."""
        if self.first_sample_s is None:
            self.first_sample_s = wall_s

    def heartbeat(self, wall_s: float) -> Action | None:
        """A ground heartbeat at ``wall_s``; the clearing to say, if one was active."""
        was_lost = self.fired and self.last_heartbeat_s is not None
        gap = wall_s - self.last_heartbeat_s if self.last_heartbeat_s is not None else None
        cleared = self.fired or self._never_fired
        self.last_heartbeat_s = wall_s
        self.fired = self._never_fired = False
        if not cleared:
            return None
        what = f"after {gap:.1f} s" if was_lost and gap is not None else "for the first time"
        return Action("gcs", f"failsafe cleared: ground heartbeat {what}; mode unchanged (re-command)", "notice")

    def tick(self, wall_s: float, p: Mapping[str, float]) -> Action | None:
        """The rule at ``wall_s``: an action the moment it fires, else None."""
        timeout = p["FS_GCS_TIMEOUT"]
        action = GcsAction(int(p["FS_GCS_ENABLE"]))
        if self.last_heartbeat_s is not None:
            if not self.fired and wall_s - self.last_heartbeat_s > timeout:
                self.fired = True
                return _gcs_action(action, f"no ground heartbeat for {timeout:g} s")
            return None
        if self.first_sample_s is None:
            return None
        waited = wall_s - self.first_sample_s
        never = p["FS_GCS_NEVER_S"]
        if never > 0 and not self._never_fired and waited > never:
            self._never_fired = self._never_warned = True
            return _gcs_action(action, f"no ground station heard in {never:g} s since the first sensor step")
        if not self._never_warned and waited > timeout:
            self._never_warned = True
            what = f"; FS_GCS_NEVER_S = {never:g} s acts" if never > 0 else " (FS_GCS_NEVER_S = 0: no action)"
            return Action("gcs_never", f"no ground station heard {timeout:g} s after the first sensor step{what}",
                          "warning")
        return None


def _gcs_action(action: GcsAction, why: str) -> Action:
    if action is GcsAction.CONTINUE:
        return Action("gcs", f"failsafe: {why}: continuing (FS_GCS_ENABLE = continue)", "warning")
    mode = Mode.DEPTH_HOLD if action is GcsAction.DEPTH_HOLD else Mode.SURFACE
    return Action("gcs", f"failsafe: {why}: {mode.label}", "critical", mode)


class SensorLinkRule:
    """Sensor link silent (FS_SENS_TIMEOUT): no sensor step for that long on the wall clock -> blind SURFACE.

    Armed by the first sensor step; the next sensor step clears it (the depth is trusted again only
    after FS_GOOD_N good samples, :class:`SensorMonitor`).
    """

    def __init__(self) -> None:
        self.last_sample_s: float | None = None
        self.fired = False

    def sample(self, wall_s: float) -> Action | None:
        """A sensor step arrived; the clearing to say, if the rule had fired."""
        gap = wall_s - self.last_sample_s if self.last_sample_s is not None else 0.0
        self.last_sample_s = wall_s
        if self.fired:
            self.fired = False
            return Action("sensor_link", f"failsafe cleared: sensor steps again after {gap:.1f} s; "
                          "depth trusted after FS_GOOD_N good samples", "notice")
        return None

    def tick(self, wall_s: float, p: Mapping[str, float]) -> Action | None:
        """The rule at ``wall_s``: an action the moment it fires, else None."""
        timeout = p["FS_SENS_TIMEOUT"]
        if self.last_sample_s is None or self.fired or wall_s - self.last_sample_s <= timeout:
            return None
        self.fired = True
        return Action("sensor_link", f"failsafe: no sensor step for {timeout:g} s: SURFACE, blind ascent",
                      "critical", Mode.SURFACE)


@dataclass
class _Trusted:
    t_s: float
    depth_m: float
    pitch_rad: float
    pitch_rate_rad_s: float


class SensorMonitor:
    """Whether each sensor step can be trusted, on the vehicle's time.

    A step is refused (not trusted) when a value is missing or not finite, outside
    :data:`vehicle_agent.context.PHYSICAL_RANGE`, when the depth moved from the last trusted one
    faster than FS_DRATE_MAX allows, or when the depth has been bit-identical for FS_FROZEN_S while
    the vehicle must have moved more than FS_FROZEN_M: by the measured depth rate integrated over
    the last FS_FROZEN_S, or by the design model driven by the change of the planes since the depth froze (a
    noise-free simulation at rest reads bit-identical depths too: without that evidence it is not a
    fault). One refused step makes the sensor untrusted; FS_GOOD_N good steps in a row trust it again.
    """

    def __init__(self, coeffs: VehicleCoefficients) -> None:
        self.coeffs = coeffs
        self._disc: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.trusted = True
        self.good = 0
        self.last: _Trusted | None = None  # the last trusted step
        self._prev_t_s: float | None = None
        # the frozen-depth window: since when the depth has not changed, and the evidence against it
        self._same: tuple[float, float] | None = None  # (t_s, depth_m) the depth froze at
        self._rate_steps: deque[tuple[float, float]] = deque()  # (t_s, depth rate x dt) in the window
        self._dx = np.zeros(3)
        self._u0 = 0.0
        self.fault: str | None = None  # why the sensor is untrusted
        self._missing_since: float | None = None  # vehicle time the values began to be missing
        self.holding = False  # this step runs on the last trusted values (some missing, not yet for long)

    def _step_matrices(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        key = int(round(dt_s * 1e6))
        if key not in self._disc:
            if len(self._disc) > 64:
                self._disc.clear()
            self._disc[key] = _discrete(self.coeffs, dt_s)
        return self._disc[key]

    def reset_time(self) -> None:
        """The vehicle's time was re-based: time windows start again."""
        self._prev_t_s = None
        self._same = None
        self.last = None

    def _why_not(self, r: Reading, planes_rad: float, p: Mapping[str, float]) -> str | None:
        """Why this step cannot be trusted, or None; keeps the frozen-depth and missing windows."""
        missing = tuple(getattr(r, "missing", ()))
        self.holding = bool(missing)
        if missing:
            # a lost frame is not a broken sensor: the step runs on the last values until they have been
            # missing FS_SENS_TIMEOUT (vehicle time)
            if self._missing_since is None:
                self._missing_since = r.t_s
            gone = r.t_s - self._missing_since
            if gone >= p["FS_SENS_TIMEOUT"] - 1e-9 or self.last is None:
                return f"{', '.join(missing)} missing for {gone:.2f} s"
            return None
        self._missing_since = None
        for name in ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s"):
            value = float(getattr(r, name))
            if not math.isfinite(value):
                return f"{name} missing or not finite ({value})"
            if not _usable(name, value):
                lo, hi = PHYSICAL_RANGE[name]
                return f"{name} = {value:g} outside any vehicle's range [{lo:g}, {hi:g}]"
        dt = r.t_s - self._prev_t_s if self._prev_t_s is not None else None
        self._prev_t_s = r.t_s
        ref = self.last
        if ref is not None and r.t_s > ref.t_s:
            allowed = p["FS_DRATE_MAX"] * (r.t_s - ref.t_s)
            if abs(r.depth_m - ref.depth_m) > allowed:
                return (f"depth jumped {r.depth_m - ref.depth_m:+.2f} m in {r.t_s - ref.t_s:.3f} s "
                        f"(FS_DRATE_MAX {p['FS_DRATE_MAX']:g} m/s)")
        if self._same is None or r.depth_m != self._same[1] or dt is None or dt <= 0:
            self._same = (r.t_s, r.depth_m)
            self._rate_steps.clear()
            self._dx = np.zeros(3)
            self._u0 = planes_rad
            return None
        # still bit-identical: gather the evidence that it should have moved. The measured rate over the
        # last FS_FROZEN_S only (a noisy rate sensor summed over a long rest would walk away from zero);
        # the model since the depth froze, driven by the planes' change only (a constant trim is no motion).
        window = p["FS_FROZEN_S"]
        self._rate_steps.append((r.t_s, r.depth_rate_m_s * dt))
        while self._rate_steps and self._rate_steps[0][0] <= r.t_s - window + 1e-9:
            self._rate_steps.popleft()
        Ad, Bd = self._step_matrices(dt)
        self._dx = Ad @ self._dx + Bd * (planes_rad - self._u0)
        held = r.t_s - self._same[0]
        moved = max(abs(sum(d for _, d in self._rate_steps)), abs(float(self._dx[2])))
        if held >= p["FS_FROZEN_S"] - 1e-9 and moved > p["FS_FROZEN_M"]:
            return (f"depth frozen at {r.depth_m:.3f} m for {held:.2f} s while the vehicle must have moved "
                    f"{moved:.2f} m")
        return None

    def check(self, r: Reading, planes_rad: float, p: Mapping[str, float]) -> tuple[bool, str | None]:
        """Judge step ``r`` (``planes_rad``: the planes applied since the previous step).

        Returns
        -------
        trusted : bool
            Whether the controllers may use this step.
        change : str or None
            ``"lost"`` when this step made the sensor untrusted, ``"back"`` when it trusted it
            again, else None.
        """
        why = self._why_not(r, planes_rad, p)
        if why is not None:
            self.good = 0
            self.fault = why
            if self.trusted:
                self.trusted = False
                return False, "lost"
            return False, None
        if self.holding:
            return self.trusted, None  # neither good nor bad: nothing learnt from a step without its values
        if self.trusted:
            self.last = _Trusted(r.t_s, r.depth_m, r.pitch_rad, r.pitch_rate_rad_s)
            return True, None
        self.good += 1
        # while untrusted the jump check runs against the previous good step
        self.last = _Trusted(r.t_s, r.depth_m, r.pitch_rad, r.pitch_rate_rad_s)
        if self.good >= int(p["FS_GOOD_N"]):
            self.trusted = True
            self.fault = None
            return True, "back"
        return False, None

    def untrust(self, why: str) -> bool:
        """Mark the sensor untrusted from outside (the sensor link fell silent); True if it was trusted."""
        self.good = 0
        self.fault = why
        was = self.trusted
        self.trusted = False
        return was


class DepthLimitRule:
    """Depth beyond DEPTH_MAX_M + FS_DEPTH_MARGIN (trusted depth) -> SURFACE; re-armed back within DEPTH_MAX_M."""

    def __init__(self) -> None:
        self.fired = False

    def check(self, depth_m: float, p: Mapping[str, float]) -> Action | None:
        """The rule on a trusted depth; an action the moment it fires."""
        limit = p["DEPTH_MAX_M"] + p["FS_DEPTH_MARGIN"]
        if self.fired:
            if depth_m <= p["DEPTH_MAX_M"]:
                self.fired = False
                return Action("depth_limit", f"failsafe cleared: depth {depth_m:.2f} m within DEPTH_MAX_M "
                              "again; mode unchanged (re-command)", "notice")
            return None
        if depth_m > limit:
            self.fired = True
            return Action("depth_limit", f"failsafe: depth {depth_m:.2f} m beyond DEPTH_MAX_M + FS_DEPTH_MARGIN "
                          f"({limit:g} m): SURFACE", "critical", Mode.SURFACE)
        return None


class SetpointLossRule:
    """Cage setpoints lost while tracking (vehicle time): predict, then depth hold at the cage's mean, then surface.

    While the vehicle tracks the cage (CAGE_TRACKING, or MISSION flying a track_cage item) and the newest
    setpoint is older than FS_SP_PREDICT_S, the cage target's prediction is no longer trusted: DEPTH_HOLD
    at the cage's fitted mean depth. After FS_SP_HOLD_S more without a setpoint: SURFACE. A fresh setpoint
    clears the rule (the mode stays: the operator re-commands tracking); so does the operator choosing
    another mode while it holds.
    """

    def __init__(self) -> None:
        self.stage = 0  # 0 armed, 1 holding at the mean, 2 surfaced
        self._hold_mode: Mode | None = None

    def check(self, tracking: bool, mode: Mode, age_s: float | None, mean_m: Callable[[], float | None],
              stale_s: float, p: Mapping[str, float]) -> Action | None:
        """The rule at one step.

        Parameters
        ----------
        tracking : bool
            Whether the active mode tracks the cage now.
        mode : Mode
            The active mode.
        age_s : float or None
            Age of the newest setpoint (None: none yet).
        mean_m : callable
            The cage's mean depth, fitted to the recent setpoints (or None); called only when the rule
            fires (the fit is a least-squares solve, not work for every step).
        stale_s : float
            SP_STALE_S: a setpoint younger than this is fresh.
        """
        if age_s is None:
            return None
        predict, hold = p["FS_SP_PREDICT_S"], p["FS_SP_HOLD_S"]
        if self.stage and age_s <= stale_s:
            self.stage = 0
            return Action("setpoint", f"failsafe cleared: cage setpoints again; mode {mode.label} unchanged "
                          "(re-command tracking)", "notice")
        if self.stage == 1 and mode is not Mode.DEPTH_HOLD:
            self.stage = 0  # the operator took over
            return None
        if self.stage == 0 and tracking and age_s > predict:
            self.stage = 1
            mean = mean_m() if hold > 0 else None
            if mean is None:
                self.stage = 2
                return Action("setpoint", f"failsafe: no cage setpoint for {predict:g} s: SURFACE",
                              "critical", Mode.SURFACE)
            return Action("setpoint", f"failsafe: no cage setpoint for {predict:g} s: DEPTH_HOLD at the "
                          f"cage's mean depth {mean:.2f} m", "critical", Mode.DEPTH_HOLD, mean)
        if self.stage == 1 and age_s > predict + hold:
            self.stage = 2
            return Action("setpoint", f"failsafe: no cage setpoint for {predict + hold:g} s: SURFACE",
                          "critical", Mode.SURFACE)
        return None


def substitute(r: Reading, trusted: bool, last: _Trusted | None, blind: BlindAscent | None,
               holding: bool = False) -> SensorSample:
    """The sample the controllers and telemetry see for step ``r``.

    A trusted step as it is; one with values missing (not yet for long, ``holding``) with the last
    trusted ones in their place; an untrusted one with the blind ascent's dead-reckoned depth (else the
    last trusted one, else 0) and any unusable attitude value replaced the same way.
    """
    if trusted and not holding:
        if type(r) is SensorSample:  # already one (validated when made, and immutable): as it is
            return r
        return SensorSample(r.t_s, r.depth_m, r.pitch_rad, r.pitch_rate_rad_s, r.depth_rate_m_s)
    if blind is not None and not trusted:
        depth = blind.depth_at(r.t_s)
    else:
        depth = last.depth_m if last is not None else 0.0
    lo, hi = PHYSICAL_RANGE["depth_m"]
    depth = min(max(depth, lo), hi)
    def keep(name: str, fallback: float) -> float:
        value = float(getattr(r, name))
        return value if _usable(name, value) else fallback
    return SensorSample(r.t_s, depth, keep("pitch_rad", last.pitch_rad if last else 0.0),
                        keep("pitch_rate_rad_s", last.pitch_rate_rad_s if last else 0.0),
                        keep("depth_rate_m_s", 0.0))
