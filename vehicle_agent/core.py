"""The agent's control core: one call per sensor sample, no I/O.

The transport node (HIL link, ground link) wraps this; the in-process simulation calls it
directly. Same code in lockstep, in real time and in process.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from cagetrack.errors import ModeChangeRefused, OutOfRangeError
from cagetrack.modes import Mode
from cagetrack.params import ParamStore
from cagetrack.vehicle import VehicleCoefficients, load_coefficients
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import Event, SensorSample, StepOutput, VehicleContext
from vehicle_agent.mode_manager import ModeManager
from vehicle_agent.params import default_params


@dataclass
class StepResult:
    """What one step produced: planes command, active mode, telemetry, new events."""

    planes_rad: float
    mode: Mode
    output: StepOutput
    events: list[Event]
    stale_setpoint: bool


class VehicleCore:
    """Modes, controllers and the cage target behind a ``step`` call.

    Parameters
    ----------
    coeffs : VehicleCoefficients, optional
        Design model source; ARIES by default.
    params : ParamStore, optional
        Tunables; product defaults if omitted.
    initial_mode : Mode
    """

    def __init__(self, coeffs: VehicleCoefficients | None = None, params: ParamStore | None = None,
                 initial_mode: Mode = Mode.SURFACE) -> None:
        self.ctx = VehicleContext(coeffs or load_coefficients("aries"), params or default_params())
        self.modes = ModeManager(self.ctx, initial_mode)
        self._stale = False
        self._saturated = False

    @property
    def mode(self) -> Mode:
        """The active mode."""
        return self.modes.mode

    def set_mode(self, new: Mode | int | str, reason: str) -> Mode:
        """See :meth:`ModeManager.set_mode`."""
        return self.modes.set_mode(new, reason)

    def start_mission(self, first: int = 0, last: int | None = None, reason: str = "mission start") -> Mode:
        """Fly the mission from item ``first`` to item ``last`` (MAV_CMD_MISSION_START; None: the plan's end).

        Enters MISSION, or restarts it when it is being flown: the explicit restart, since MISSION
        asked for again by a mode change is a no-op.

        Raises
        ------
        ModeChangeRefused
            With the reason (no such item, a precondition); nothing changes.
        """
        mission = self.modes.mission
        pending = mission.next_start
        mission.start_at(first, last)
        try:
            if self.mode is Mode.MISSION:
                return self.modes.restart(reason)
            return self.modes.set_mode(Mode.MISSION, reason)
        except ModeChangeRefused:
            mission.start_at(*pending)
            raise

    def set_mission_current(self, seq: int) -> None:
        """The current mission item (MISSION_SET_CURRENT): flying the mission, it continues at ``seq`` now;
        otherwise the next entry starts there (no mode change, as the mission protocol asks).

        Raises
        ------
        OutOfRangeError
            No such item in the plan; nothing changes.
        """
        mission = self.modes.mission
        if self.mode is Mode.MISSION:
            mission.jump(self.ctx, seq)
            return
        why = mission.item_range_refusal(mission.current_plan(self.ctx), seq, None)
        if why is not None:
            raise OutOfRangeError(why)
        mission.start_at(seq)

    def set_param(self, name: str, value: float) -> float:
        """Set a tunable, rebuilding what is built from it; refused values change nothing.

        The value a parameter already has changes nothing (no redesign); a parameter no
        controller is built from rebuilds nothing (:meth:`VehicleContext.rebuild_controllers`).
        Raises ValueError with the reason (range, a rule between parameters, no design).
        """
        store = self.ctx.params
        old = store[name]
        accepted = store.set(name, value)
        if accepted == old:
            return accepted
        try:
            self.ctx.rebuild_controllers((name,))
        except ValueError:
            store.set(name, old)  # the controllers were not touched: nothing to rebuild back
            raise
        return accepted

    def set_hold_depth(self, depth_m: float) -> None:
        """New depth-hold target (refused outside the depth limits)."""
        self.ctx.hold_depth_m = self.ctx.check_depth(depth_m, "hold depth")

    def set_manual_planes(self, planes_rad: float) -> None:
        """Operator's planes angle for manual mode (clamped to the limit when applied)."""
        from cagetrack.errors import require_finite

        require_finite(planes_rad=planes_rad)
        self.ctx.manual_planes_rad = planes_rad

    def push_setpoint(self, sp: CageSetpoint) -> None:
        """Accept a relayed cage depth; out-of-limit depths are refused (ValueError).

        So is one stamped more than FS_TIME_JUMP_S after the vehicle's time: kept, it would be the
        newest for good and every later setpoint "older" (the stamp guard's rule, on the setpoint path).
        """
        self.ctx.check_depth(sp.depth_m, "cage setpoint depth")
        ahead = sp.stamp_s - self.ctx.t_s
        if self.ctx.sample is not None and ahead > self.ctx.params["FS_TIME_JUMP_S"]:
            raise OutOfRangeError(f"cage setpoint stamped {ahead:.3f} s after the vehicle's time "
                                  f"(FS_TIME_JUMP_S {self.ctx.params['FS_TIME_JUMP_S']:g} s)")
        if self.ctx.cage.push(sp) and self.ctx.at_sea is not None:
            self.ctx.at_sea.on_setpoint(sp.depth_m, sp.stamp_s)

    def step(self, sample: SensorSample) -> StepResult:
        """Take a new sample and run the active mode on it: ``sense`` then ``control``."""
        self.sense(sample)
        return self.control()

    def sense(self, sample: SensorSample) -> None:
        """Record a sample (mode changes between ``sense`` and ``control`` see it).

        Time only moves forward here; the agent's stamp guard (:class:`vehicle_agent.clock.StampGuard`)
        has already refused samples from the future or the far past, and a re-base of the vehicle's
        time comes through :meth:`rebase`, never through one sample.
        """
        if self.ctx.sample is not None and sample.t_s <= self.ctx.sample.t_s:
            raise ValueError(f"sample at t = {sample.t_s} s is not newer than {self.ctx.sample.t_s} s")
        self.ctx.sample = sample

    def rebase(self, delta_s: float) -> None:
        """Move every vehicle time the core keeps by ``delta_s`` (the sensors' clock was re-based).

        The latest sample, the cage setpoints, the mission's timers and the blind ascent move with
        it, so a re-base does not count as time passing (a mission item's time and a setpoint's age
        go on from where they were).
        """
        ctx = self.ctx
        if ctx.sample is not None:
            ctx.sample = dataclasses.replace(ctx.sample, t_s=ctx.sample.t_s + delta_s)
        ctx.cage.shift_time(delta_s)
        if ctx.at_sea is not None:  # the cage estimator keeps no times to shift: rebuilt from the shifted readings
            ctx.at_sea.restart_cage(((s.depth_m, s.stamp_s) for s in ctx.cage.history), ctx.t_s)
            ctx.wire_cage()
        self.modes.mission.shift_time(delta_s)
        if ctx.blind is not None:
            ctx.blind = dataclasses.replace(ctx.blind, start_s=ctx.blind.start_s + delta_s)

    def control(self) -> StepResult:
        """Run the active mode on the latest sample and return the planes command."""
        sample = self.ctx.sample
        if sample is None:
            raise ValueError("control() before any sensor sample")
        if self.ctx.at_sea is not None:  # untrusted sensors: the estimator predicts without updating
            if (news := self.ctx.at_sea.sense(sample, self.ctx.sensors_trusted, self.ctx.last_planes_rad)) is not None:
                self.ctx.emit("cage_id", news)
        stale = self.ctx.cage.latest is not None and self.ctx.cage.is_stale(sample.t_s)
        if stale != self._stale:
            self._stale = stale
            if stale:
                self.ctx.emit("stale", "cage setpoint stale: predicting from the internal cage model",
                              "warning")
            else:
                self.ctx.emit("stale", "cage setpoint fresh again")
        was_saturated = self._saturated
        out = self.modes.run()
        if out.saturated and not was_saturated:
            self.ctx.emit("saturation", f"planes saturated at {out.planes_rad:+.3f} rad", "notice")
        self._saturated = out.saturated
        self.ctx.last_planes_rad = out.planes_rad
        self.ctx.planes_applied = True
        events, self.ctx.events = self.ctx.events, []
        return StepResult(out.planes_rad, self.mode, out, events, stale)
