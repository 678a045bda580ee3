"""Stateful property test of the vehicle's control core: any inputs, in any order, never a bad planes command."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from cagetrack.errors import CagetrackError, ModeChangeRefused, NonFiniteInputError, OutOfRangeError
from cagetrack.mission import KINDS, MissionItem
from cagetrack.modes import Mode
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import SensorSample
from vehicle_agent.core import VehicleCore
from vehicle_agent.params import SPECS, default_params

SPEC = {s.name: s for s in SPECS}
DT_S = 0.125


def physical(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Mostly values in a plausible range, sometimes any finite float (a broken sensor, a hostile operator)."""
    return st.one_of(st.floats(lo, hi), st.floats(lo, hi), st.floats(lo, hi),
                     st.floats(allow_nan=False, allow_infinity=False))


any_float = st.floats(allow_nan=True, allow_infinity=True)
depth = physical(-5.0, 60.0)
param_value = st.sampled_from(sorted(SPEC)).flatmap(lambda n: st.tuples(st.just(n), st.one_of(
    st.floats(SPEC[n].minimum, SPEC[n].maximum), st.sampled_from([SPEC[n].minimum, SPEC[n].maximum]),
    st.integers(int(SPEC[n].minimum), int(SPEC[n].maximum)), any_float)))
mission_item = st.builds(MissionItem, st.sampled_from(KINDS),
                         st.one_of(st.just(math.inf), st.floats(0.125, 200.0)), st.floats(0.0, 30.0))


class CoreMachine(RuleBasedStateMachine):
    """Rules feed the core everything a node can: samples, setpoints, parameters, modes, hold depths, manual planes,
    mission plans. After every control step the planes command is finite and within the active limit."""

    @initialize(thesis=st.booleans(),
                planes_lim_rad=st.one_of(st.sampled_from([0.05, 0.4, 0.6]), st.floats(0.05, 0.6)),
                custom_poles=st.booleans(), sensing=st.integers(0, 3))
    def start(self, thesis: bool, planes_lim_rad: float, custom_poles: bool, sensing: int) -> None:
        params = default_params(PLANES_LIM_RAD=planes_lim_rad, ES_POLE_SET=2 if custom_poles else 0)
        if thesis:
            params = default_params(**{**dict(params), "ES_ANTIWINDUP": 0, "ES_BUMPLESS": 0})
        self.core = VehicleCore(params=params)
        self.t_s = 0.0
        self.sampled = False
        self.last_planes: float | None = None
        if sensing:  # mostly a vehicle already sensing (modes need a sample); sometimes commands come first
            self.step(0.125, 3.0, 0.0, 0.0, 0.0)

    def limit(self) -> float:
        """The planes limit the core must respect now."""
        return min(self.core.ctx.params["PLANES_LIM_RAD"], self.core.ctx.coeffs.planes_limit_rad)

    def check_planes(self) -> None:
        """control() on the latest sample: finite planes within the limit (the invariant)."""
        res = self.core.control()
        assert math.isfinite(res.planes_rad), f"non-finite planes {res.planes_rad} in {res.mode.label}"
        assert abs(res.planes_rad) <= self.limit(), f"planes {res.planes_rad} beyond {self.limit()}"
        self.last_planes = res.planes_rad
        event(f"control in {res.mode.label}")

    def step(self, dt_s: float, depth_m: float, pitch_rad: float, q_rad_s: float, w_m_s: float) -> None:
        """A new sensor sample, then a control step."""
        self.t_s += dt_s
        try:
            sample = SensorSample(self.t_s, depth_m, pitch_rad, q_rad_s, w_m_s)
        except OutOfRangeError:  # no vehicle's reading (PHYSICAL_RANGE): never reaches the core
            return
        self.core.sense(sample)
        self.sampled = True
        self.check_planes()

    # control steps are most of what a vehicle does: the same rule twice makes them 2/10 of the rules
    step_rule = sample_rule = rule(
        dt_s=st.one_of(st.just(0.125), st.floats(1e-3, 30.0)), depth_m=depth, pitch_rad=physical(-1.0, 1.0),
        q_rad_s=physical(-1.0, 1.0), w_m_s=physical(-2.0, 2.0))(step)

    @rule(values=st.tuples(any_float, any_float, any_float, any_float))
    def non_finite_sample(self, values: tuple) -> None:
        """A sample with a non-finite value never reaches the core."""
        if all(math.isfinite(v) for v in values):
            return
        with pytest.raises(NonFiniteInputError):
            SensorSample(self.t_s + 0.125, *values)

    @invariant()
    def control_is_sane(self) -> None:
        """Whatever the last input was, control() now (on the latest sample) gives sane planes: the node may run a
        step at any point, and a mode change between sense and control runs it again on the same sample."""
        if self.sampled:
            self.check_planes()

    @rule(depth_m=depth, rate_m_s=physical(-2.0, 2.0), age_s=st.one_of(st.floats(-1.0, 5.0), any_float))
    def push_setpoint(self, depth_m: float, rate_m_s: float, age_s: float) -> None:
        """A relayed cage setpoint measured ``age_s`` before now: accepted or refused with a domain error."""
        try:
            self.core.push_setpoint(CageSetpoint(depth_m, rate_m_s, self.t_s - age_s))
        except CagetrackError:
            pass

    @rule(nv=param_value)
    def set_param(self, nv: tuple[str, float]) -> None:
        """A PARAM_SET: accepted (the controllers redesigned) or refused with a domain error, changing nothing."""
        name, value = nv
        before = dict(self.core.ctx.params)
        try:
            self.core.set_param(name, value)
        except CagetrackError:
            assert dict(self.core.ctx.params) == before

    @rule(mode=st.one_of(st.sampled_from(list(Mode)), st.sampled_from(list(Mode)), st.sampled_from(list(Mode)),
                         st.integers(-1, 25), st.sampled_from(
        ["ALT_HOLD", "auto", "guided", "surface", "manual", "cage-tracking", "bogus", ""])))
    def set_mode(self, mode: Mode | int | str) -> None:
        """A SET_MODE: the new mode is active, or ModeChangeRefused and the old one stays."""
        old = self.core.mode
        try:
            new = self.core.set_mode(mode, "property test")
        except ModeChangeRefused:
            assert self.core.mode is old
            return
        assert self.core.mode is new

    @rule(depth_m=st.one_of(depth, any_float))
    def set_hold_depth(self, depth_m: float) -> None:
        """A depth-hold target: accepted or refused with a domain error."""
        try:
            self.core.set_hold_depth(depth_m)
        except CagetrackError:
            pass

    @rule(planes_rad=st.one_of(physical(-1.0, 1.0), any_float))
    def set_manual_planes(self, planes_rad: float) -> None:
        """An operator's manual planes angle: accepted (clamped when applied) or refused as non-finite."""
        try:
            self.core.set_manual_planes(planes_rad)
        except NonFiniteInputError:
            assert not math.isfinite(planes_rad)

    @rule(plan=st.lists(mission_item, min_size=1, max_size=3))
    def load_mission(self, plan: list[MissionItem]) -> None:
        """A mission upload (the node sets the plan once every item is accepted)."""
        self.core.modes.mission.plan = tuple(plan)


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning", "ignore:invalid value:RuntimeWarning")
@settings(max_examples=20, deadline=None)
@given(absurd=st.tuples(st.one_of(st.floats(-1e308, 1e308).filter(lambda v: abs(v) > 1e200), st.floats(-4.0, 4.0)),
                        st.one_of(st.floats(-1e308, 1e308), st.floats(-12.0, 12.0))))
@example(absurd=(1e308, -1e308))
@example(absurd=(3.14159, 10.0))  # the edge of PHYSICAL_RANGE: taken, and the loop recovers
@example(absurd=(0.25, 0.0))  # a plausible pitch the vehicle does not have: taken by the estimator, and outlived
def test_one_absurd_sample_does_not_pin_the_planes(absurd: tuple[float, float]):
    """After any one finite pitch and pitch-rate reading, however absurd, the true vehicle flying on its true readings
    again holds the cage's depth: the controller state is finite and the planes are not stuck at a limit.

    Judged on the plant's truth, closed loop: open-loop "ordinary" samples (a depth that jumps with no pitch to move
    it) are not what a vehicle reads, and the product's estimator rightly distrusts them.
    """
    plant = LinearPlant(load_coefficients("aries"), DT_S, 3.0)
    core = VehicleCore()
    core.step(SensorSample(DT_S, 3.0, 0.0, 0.0))
    core.push_setpoint(CageSetpoint(3.0, 0.0, DT_S))
    core.set_mode(Mode.CAGE_TRACKING, "property test")
    planes_rad = 0.0
    try:  # refused as no vehicle's reading (vehicle_agent.context.PHYSICAL_RANGE), or taken: either way ...
        planes_rad = core.step(SensorSample(2 * DT_S, plant.depth_m, absurd[0], absurd[1])).planes_rad
    except ValueError:
        pass
    planes, error_m = [], []
    for k in range(3, 3 + int(40.0 / DT_S)):  # 40 s on the truth's own readings
        plant.step(planes_rad)
        t_s = k * DT_S
        core.push_setpoint(CageSetpoint(3.0, 0.0, t_s))
        x = plant.x
        planes_rad = core.step(SensorSample(t_s, plant.depth_m, float(x[2]), float(x[1]))).planes_rad
        planes.append(planes_rad)
        error_m.append(plant.depth_m - 3.0)
    last = int(10.0 / DT_S)
    assert np.all(np.isfinite(core.ctx.es.xcom)), f"compensator state {core.ctx.es.xcom}"
    assert max(abs(e) for e in error_m[-last:]) < 0.05, f"true depth error {error_m[-last:]}"
    assert not all(abs(p) >= core.ctx.params["PLANES_LIM_RAD"] for p in planes[-last:]), "planes stuck at a limit"


CoreMachine.TestCase.settings = settings(max_examples=30, stateful_step_count=40, deadline=None,
                                         suppress_health_check=[HealthCheck.too_slow])
# absurd samples are refused before the controllers (PHYSICAL_RANGE); the filters stay for the machine's own draws
test_core_never_commands_bad_planes = pytest.mark.filterwarnings(
    "ignore:overflow:RuntimeWarning", "ignore:invalid value:RuntimeWarning")(CoreMachine.TestCase)
