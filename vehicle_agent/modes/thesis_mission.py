"""Mission (AUTO): runs a mission plan; by default the thesis's sea-trial mission.

Default plan (section V.B): depth hold to the cage mean depth (MIS_DEPTH_M) for HANDOFF_S
seconds, then cage tracking. The hand-off is reported as an event at the moment it happens.

An entry starts at item 0 unless :meth:`MissionMode.start_at` named another item (and a last
one) for the next entry: MAV_CMD_MISSION_START's first and last items, or a current item set
while not flying the mission (MISSION_SET_CURRENT). While flying, :meth:`MissionMode.jump`
continues at another item.
"""

from __future__ import annotations

from cagetrack.errors import OutOfRangeError
from cagetrack.mission import MissionItem, thesis_mission
from cagetrack.modes import Mode
from vehicle_agent.context import StepOutput, VehicleContext
from vehicle_agent.modes.base import VehicleMode
from vehicle_agent.modes.cage_tracking import cage_tracking_step, start_tracking
from vehicle_agent.modes.depth_hold import depth_hold_step


class MissionMode(VehicleMode):
    """Executes ``plan`` (or the thesis mission built from the parameters).

    Preconditions: sensor data; every hold depth inside the depth limits; a cage setpoint
    already received if the plan starts by tracking the cage.
    """

    mode = Mode.MISSION

    def __init__(self) -> None:
        self.plan: tuple[MissionItem, ...] | None = None
        self._active: tuple[MissionItem, ...] = ()
        self.index = 0
        self._item_start_s = 0.0
        self.started_s = 0.0
        self.finished = False
        #: The item after which the mission ends (MISSION_START's last item); None: the plan's last.
        self.last_index: int | None = None
        self._next_start: tuple[int, int | None] = (0, None)

    def load(self, plan: tuple[MissionItem, ...] | None) -> None:
        """A new plan (None: the thesis mission from the parameters) for the next entry, from its item 0."""
        self.plan = plan
        self._next_start = (0, None)

    def start_at(self, first: int = 0, last: int | None = None) -> None:
        """Start the next entry at item ``first`` and end the mission after item ``last`` (None: the plan's last).

        Checked against the plan when the mission is entered (:meth:`refusal`).
        """
        self._next_start = (first, last)

    @property
    def next_start(self) -> tuple[int, int | None]:
        """(first, last) item of the next entry."""
        return self._next_start

    @staticmethod
    def item_range_refusal(plan: tuple[MissionItem, ...], first: int, last: int | None) -> str | None:
        """Why ``first`` (and ``last``) are no items of ``plan`` to fly, or None."""
        n = len(plan)
        if not 0 <= first < n:
            return f"mission item {first} does not exist (0..{n - 1})"
        if last is not None and not first <= last < n:
            return f"last mission item {last} must be in {first}..{n - 1}"
        return None

    def current_plan(self, ctx: VehicleContext) -> tuple[MissionItem, ...]:
        """The uploaded plan, or the thesis mission from MIS_DEPTH_M and HANDOFF_S."""
        if self.plan:
            return self.plan
        return thesis_mission(ctx.params["MIS_DEPTH_M"], ctx.params["HANDOFF_S"])

    def refusal(self, ctx: VehicleContext) -> str | None:
        if (why := super().refusal(ctx)) is not None:
            return why
        plan = self.current_plan(ctx)
        first, last = self._next_start
        if (why := self.item_range_refusal(plan, first, last)) is not None:
            return why
        for i, item in enumerate(plan):
            if item.kind == "hold_depth":
                try:
                    ctx.check_depth(item.depth_m, f"mission item {i} depth")
                except ValueError as exc:
                    return str(exc)
        if plan[first].kind == "track_cage" and ctx.cage.latest is None:
            return "mission starts by tracking the cage but no cage-depth setpoint was received"
        return None

    def enter(self, ctx: VehicleContext, previous: VehicleMode | None) -> None:
        self._active = self.current_plan(ctx)
        self.index, self.last_index = self._next_start
        self._next_start = (0, None)
        self.started_s = self._item_start_s = ctx.t_s
        self.finished = False
        self._begin_item(ctx)

    def shift_time(self, delta_s: float) -> None:
        """Move the mission's timers by ``delta_s`` (the vehicle's time was re-based)."""
        self.started_s += delta_s
        self._item_start_s += delta_s

    @property
    def tracking(self) -> bool:
        """Whether the item being flown tracks the cage."""
        return bool(self._active) and self.item.kind == "track_cage"

    def jump(self, ctx: VehicleContext, seq: int) -> None:
        """Continue the mission being flown at item ``seq`` (MISSION_SET_CURRENT), from now.

        Raises
        ------
        OutOfRangeError
            No such item in the plan being flown; nothing changes.
        """
        if (why := self.item_range_refusal(self._active, seq, None)) is not None:
            raise OutOfRangeError(why)
        self.index = seq
        if self.last_index is not None and seq > self.last_index:
            self.last_index = None  # asked past MISSION_START's last item: the plan's end is the end again
        self._item_start_s = ctx.t_s
        self.finished = False
        self._begin_item(ctx)

    @property
    def item(self) -> MissionItem:
        """The item being flown."""
        return self._active[self.index]

    def _begin_item(self, ctx: VehicleContext) -> None:
        item = self.item
        ctx.emit("mission", f"mission item {self.index}: {item.kind}"
                 + (f" to {item.depth_m:g} m" if item.kind == "hold_depth" else ""))
        if item.kind == "track_cage":
            start_tracking(ctx)

    def _advance(self, ctx: VehicleContext) -> None:
        before = self.item.kind
        last = len(self._active) - 1 if self.last_index is None else self.last_index
        if self.index >= last:
            if not self.finished:
                self.finished = True
                ctx.emit("mission", "mission complete; holding the last item")
            return
        self.index += 1
        self._item_start_s = ctx.t_s
        if before == "hold_depth" and self.item.kind == "track_cage":
            ctx.emit("handoff", f"handoff: depth hold -> cage tracking at "
                     f"t = {ctx.t_s - self.started_s:.3f} s into the mission", "notice")
        self._begin_item(ctx)

    def run(self, ctx: VehicleContext) -> StepOutput:
        # Small epsilon: 40 s at 8 Hz is exactly step 320; float sums must not slip a step.
        while ctx.t_s - self._item_start_s >= self.item.duration_s - 1e-9 and not self.finished:
            self._advance(ctx)
        item = self.item
        if item.kind == "hold_depth":
            return depth_hold_step(ctx, item.depth_m)
        if item.kind == "track_cage":
            if ctx.cage.latest is None:
                # No cage yet: hold the last commanded depth rather than guess.
                return depth_hold_step(ctx, ctx.hold_depth_m or ctx.params["MIS_DEPTH_M"])
            return cage_tracking_step(ctx)
        return depth_hold_step(ctx, 0.0)
