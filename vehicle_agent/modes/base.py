"""The contract every mode keeps (ArduSub's mode_*.cpp pattern)."""

from __future__ import annotations

from cagetrack.modes import Mode
from vehicle_agent.context import StepOutput, VehicleContext


class VehicleMode:
    """A vehicle mode.

    ``refusal`` states the preconditions: it returns None when the mode may be entered,
    else the reason it may not. ``run`` is called once per sample and returns the
    planes command with its telemetry.
    """

    mode: Mode

    def refusal(self, ctx: VehicleContext) -> str | None:
        """Why this mode cannot be entered now, or None."""
        if ctx.sample is None:
            return "no sensor data yet"
        if not ctx.sensors_trusted:
            return "sensors not trusted (failsafe): only SURFACE or MANUAL"
        return None

    def enter(self, ctx: VehicleContext, previous: VehicleMode | None) -> None:
        """Called once when the mode becomes active."""

    def run(self, ctx: VehicleContext) -> StepOutput:
        """One control step."""
        raise NotImplementedError

    def exit(self, ctx: VehicleContext) -> None:
        """Called once when the mode stops being active."""
