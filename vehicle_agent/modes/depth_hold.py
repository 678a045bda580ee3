"""Depth hold (mode 0 of the thesis): the sliding-mode regulator to a fixed depth."""

from __future__ import annotations

from cagetrack.modes import Mode
from vehicle_agent.context import StepOutput, VehicleContext
from vehicle_agent.modes.base import VehicleMode


def depth_hold_step(ctx: VehicleContext, target_m: float) -> StepOutput:
    """Sliding-mode planes command toward ``target_m`` from the latest sample (or the estimates, EST_ENABLE).

    With EST_BIAS the estimated bias's trim is fed forward: the surface regulates pitch about the trim
    pitch and the trim planes are added, so at rest on the target the command is the trim and a heavy
    or light vehicle holds its depth without offset.
    """
    s = ctx.sample
    assert s is not None
    if ctx.at_sea is None:  # the thesis's path, exactly
        out = ctx.smc.update(s.pitch_rate_rad_s, s.pitch_rad, s.depth_m, target_m)
        return StepOutput(planes_rad=out.planes_rad, command_m=target_m, error_m=out.error_m,
                          sigma=out.sigma, saturated=out.saturated)
    q, theta, z = ctx.measured()
    trim_planes, trim_pitch = ctx.at_sea.trim()
    out = ctx.smc.update(q, theta - trim_pitch, z, target_m)
    limit = ctx.smc.planes_limit_rad
    raw = out.planes_rad + trim_planes
    planes = max(-limit, min(limit, raw))
    return StepOutput(planes_rad=planes, command_m=target_m, error_m=out.error_m,
                      sigma=out.sigma, saturated=out.saturated or planes != raw)


class DepthHoldMode(VehicleMode):
    """Regulate to ``ctx.hold_depth_m`` (else the HOLD_DEPTH_M parameter).

    Preconditions: sensor data; a target inside the depth limits.
    """

    mode = Mode.DEPTH_HOLD

    def refusal(self, ctx: VehicleContext) -> str | None:
        if (why := super().refusal(ctx)) is not None:
            return why
        target = ctx.hold_depth_m if ctx.hold_depth_m is not None else ctx.params["HOLD_DEPTH_M"]
        try:
            ctx.check_depth(target, "hold depth")
        except ValueError as exc:
            return str(exc)
        return None

    def enter(self, ctx: VehicleContext, previous: VehicleMode | None) -> None:
        if ctx.hold_depth_m is None:
            ctx.hold_depth_m = ctx.params["HOLD_DEPTH_M"]

    def run(self, ctx: VehicleContext) -> StepOutput:
        assert ctx.hold_depth_m is not None
        return depth_hold_step(ctx, ctx.hold_depth_m)
