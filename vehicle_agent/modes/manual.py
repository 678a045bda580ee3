"""Manual planes: the operator sets the planes angle directly (clamped to the limit)."""

from __future__ import annotations

from cagetrack.modes import Mode
from vehicle_agent.context import StepOutput, VehicleContext
from vehicle_agent.modes.base import VehicleMode


class ManualMode(VehicleMode):
    """Planes = ``ctx.manual_planes_rad``, saturated. No preconditions beyond sensors."""

    mode = Mode.MANUAL

    def refusal(self, ctx: VehicleContext) -> str | None:
        # the operator's planes need no depth: allowed while the sensors are not trusted
        return "no sensor data yet" if ctx.sample is None else None

    def enter(self, ctx: VehicleContext, previous: VehicleMode | None) -> None:
        ctx.manual_planes_rad = 0.0  # never inherit a stale manual command

    def run(self, ctx: VehicleContext) -> StepOutput:
        limit = ctx.smc.planes_limit_rad
        raw = ctx.manual_planes_rad
        planes = max(-limit, min(limit, raw))
        return StepOutput(planes_rad=planes, saturated=planes != raw)
