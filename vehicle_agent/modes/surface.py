"""Surface: the sliding-mode regulator to zero depth, then planes neutral at the top.

Without a trusted depth (a sensor failsafe) it flies the blind ascent instead
(:class:`vehicle_agent.failsafe.BlindAscent`: planes up for the time the design model says the
surface needs, then neutral); once the sensors are trusted again the regulator takes over.
"""

from __future__ import annotations

from cagetrack.modes import Mode
from vehicle_agent.context import StepOutput, VehicleContext
from vehicle_agent.modes.base import VehicleMode
from vehicle_agent.modes.depth_hold import depth_hold_step

SURFACED_M = 0.2  # shallower than this counts as surfaced


class SurfaceMode(VehicleMode):
    """Always allowed, even without sensors or with untrusted ones: it is the failsafe."""

    mode = Mode.SURFACE

    def refusal(self, ctx: VehicleContext) -> str | None:
        return None

    def enter(self, ctx: VehicleContext, previous: VehicleMode | None) -> None:
        self._announced = False

    def run(self, ctx: VehicleContext) -> StepOutput:
        if ctx.sample is None:
            return StepOutput(planes_rad=0.0)
        if not ctx.sensors_trusted:
            planes = ctx.blind.planes_at(ctx.t_s) if ctx.blind is not None else 0.0
            return StepOutput(planes_rad=planes, command_m=0.0)
        out = depth_hold_step(ctx, 0.0)
        if ctx.sample.depth_m < SURFACED_M and not self._announced:
            self._announced = True
            ctx.emit("surfaced", f"surfaced (depth {ctx.sample.depth_m:.2f} m)")
        return out
