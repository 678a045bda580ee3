"""``set_mode(new, reason)``: the one way modes change (ArduSub's ``Sub::set_mode``).

It checks the new mode's preconditions, refuses loudly with the reason, and emits an event
for every change, accepted or refused.
"""

from __future__ import annotations

from cagetrack.errors import ModeChangeRefused
from cagetrack.modes import Mode
from vehicle_agent.context import StepOutput, VehicleContext
from vehicle_agent.modes.base import VehicleMode
from vehicle_agent.modes.cage_tracking import CageTrackingMode
from vehicle_agent.modes.depth_hold import DepthHoldMode
from vehicle_agent.modes.manual import ManualMode
from vehicle_agent.modes.surface import SurfaceMode
from vehicle_agent.modes.thesis_mission import MissionMode


class ModeManager:
    """Owns one instance of each mode and the active one."""

    def __init__(self, ctx: VehicleContext, initial: Mode = Mode.SURFACE) -> None:
        self.ctx = ctx
        self.modes: dict[Mode, VehicleMode] = {
            m.mode: m for m in (DepthHoldMode(), CageTrackingMode(), MissionMode(), ManualMode(), SurfaceMode())
        }
        self.active: VehicleMode = self.modes[initial]
        self.active.enter(ctx, None)

    @property
    def mode(self) -> Mode:
        """The active mode."""
        return self.active.mode

    @property
    def mission(self) -> MissionMode:
        """The mission mode (to load a plan into)."""
        mode = self.modes[Mode.MISSION]
        assert isinstance(mode, MissionMode)
        return mode

    def set_mode(self, new: Mode | int | str, reason: str) -> Mode:
        """Change mode, or refuse with the reason; the active mode asked for again changes nothing.

        Parameters
        ----------
        new : Mode, int or str
            The mode (number, name, or ArduSub name).
        reason : str
            Why the change is asked for (operator command, failsafe, mission ...).

        Returns
        -------
        Mode
            The new active mode.

        Raises
        ------
        ModeChangeRefused
            With the precondition that failed; the active mode stays.
        """
        try:
            target = Mode.parse(new) if not isinstance(new, Mode) else new
        except ValueError as exc:
            self.ctx.emit("mode_refused", str(exc), "warning")
            raise ModeChangeRefused(str(exc)) from None
        if target is self.active.mode:
            # ArduSub's Sub::set_mode returns at once for the active mode: a re-entry would reset the
            # compensator or restart the mission (and a ground station's retransmission repeats it)
            return target
        mode = self.modes[target]
        why = mode.refusal(self.ctx)
        if why is not None:
            text = f"mode {target.label} refused: {why}"
            self.ctx.emit("mode_refused", text, "warning")
            raise ModeChangeRefused(text)
        previous = self.active
        previous.exit(self.ctx)
        self.active = mode
        mode.enter(self.ctx, previous)
        self.ctx.emit("mode", f"mode {previous.mode.label} -> {target.label} ({reason})", "notice")
        return target

    def restart(self, reason: str) -> Mode:
        """Leave the active mode and enter it again, after its preconditions.

        The one explicit re-entry (MAV_CMD_MISSION_START while flying the mission):
        :meth:`set_mode` of the active mode never re-enters it.

        Raises
        ------
        ModeChangeRefused
            With the precondition that failed; the mode goes on as it was.
        """
        mode = self.active
        why = mode.refusal(self.ctx)
        if why is not None:
            text = f"mode {mode.mode.label} restart refused: {why}"
            self.ctx.emit("mode_refused", text, "warning")
            raise ModeChangeRefused(text)
        mode.exit(self.ctx)
        mode.enter(self.ctx, mode)
        self.ctx.emit("mode", f"mode {mode.mode.label} restarted ({reason})", "notice")
        return mode.mode

    def run(self) -> StepOutput:
        """One step of the active mode."""
        return self.active.run(self.ctx)
