"""What every mode sees: the latest measurements, the cage target, the controllers.

Pure data and controllers; no sockets and no clock (time comes in with each sample).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from cagetrack.errors import OutOfRangeError, require_finite
from cagetrack.events import Event as Event  # re-exported: the traces (shared layer) keep the events
from cagetrack.params import ParamStore
from cagetrack.vehicle import VehicleCoefficients, design_model
from vehicle_agent.cage_target import CageTarget
from vehicle_agent.controllers.error_space import ErrorSpaceController, ErrorSpaceDesign, design_error_space
from vehicle_agent.controllers.sliding_mode import SlidingModeController, SlidingModeGains
from vehicle_agent.params import CAGE_PARAMS, ES_CONTROLLER_PARAMS, ES_DESIGN_PARAMS, SMC_PARAMS, poles_from_params

#: Error-space designs kept (by their inputs): a ground station toggling a design parameter
#: between a few values redesigns each once; a sweep through many values keeps memory bounded.
DESIGN_CACHE_SIZE = 32

#: The controllers' sample time (the HIL sensor rate, 8 Hz).
CONTROL_DT_S = 0.125


@functools.lru_cache(maxsize=DESIGN_CACHE_SIZE)
def error_space_design(coeffs: VehicleCoefficients, cage_period_s: float, poles: str | tuple[complex, ...],
                       dt_s: float = CONTROL_DT_S) -> ErrorSpaceDesign:
    """:func:`design_error_space` on the design model of ``coeffs``, memoised by its inputs.

    The cached design is shared by every controller built on it, so its arrays are made
    read-only. A refused design (DesignError) is not cached.
    """
    design = design_error_space(design_model(coeffs), cage_period_s, poles, dt_s)
    for array in (design.E, design.F, design.poles, design.K, design.Ec, design.Fc, design.Ecd, design.Fcd):
        array.flags.writeable = False
    return design

if TYPE_CHECKING:
    from vehicle_agent.failsafe import BlindAscent

#: What any vehicle's sensors can read, per SensorSample field: (min, max). Far wider than ARIES
#: flies; a reading outside is a sensor or link fault, not a state to control on.
PHYSICAL_RANGE: dict[str, tuple[float, float]] = {
    "depth_m": (-100.0, 11_000.0),
    "pitch_rad": (-math.pi, math.pi),
    "pitch_rate_rad_s": (-10.0, 10.0),
    "depth_rate_m_s": (-20.0, 20.0),
}


@dataclass(frozen=True)
class SensorSample:
    """One measurement of the vehicle (the HIL sensor message, decoded).

    Attributes
    ----------
    t_s : float
        Time of the sample.
    depth_m : float
        Depth, positive down.
    pitch_rad : float
    pitch_rate_rad_s : float
    depth_rate_m_s : float
        Depth rate (for telemetry and identification; the controllers do not use it).
    """

    t_s: float
    depth_m: float
    pitch_rad: float
    pitch_rate_rad_s: float
    depth_rate_m_s: float = 0.0

    def __post_init__(self) -> None:
        require_finite(t_s=self.t_s, depth_m=self.depth_m, pitch_rad=self.pitch_rad,
                       pitch_rate_rad_s=self.pitch_rate_rad_s, depth_rate_m_s=self.depth_rate_m_s)
        # A finite but absurd reading (e.g. pitch 1e308) would overflow the controllers' states
        # to inf/NaN for good; no vehicle reads these, so they are refused like NaN.
        for name, (lo, hi) in PHYSICAL_RANGE.items():
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise OutOfRangeError(f"sensor {name} = {value:g} outside any vehicle's range [{lo:g}, {hi:g}]")


@dataclass
class StepOutput:
    """Telemetry of one step (SI units); None where the active controller has no value."""

    planes_rad: float = 0.0
    command_m: float | None = None
    error_m: float | None = None
    ucomp_rad: float | None = None
    ufb_rad: float | None = None
    sigma: float | None = None
    xcom1: float | None = None
    xcom2: float | None = None
    saturated: bool = False
    gate_open: bool | None = None


@dataclass
class VehicleContext:
    """Shared state of the agent, handed to every mode."""

    coeffs: VehicleCoefficients
    params: ParamStore
    sample: SensorSample | None = None
    last_planes_rad: float = 0.0
    #: Whether a planes command has been applied yet (bumpless needs one to continue from).
    planes_applied: bool = False
    manual_planes_rad: float = 0.0
    hold_depth_m: float | None = None
    #: Whether the latest sample's sensors can be trusted (vehicle_agent.failsafe.SensorMonitor); when not,
    #: ``sample`` carries dead-reckoned values and only SURFACE (blind) and MANUAL may run.
    sensors_trusted: bool = True
    #: The blind ascent SURFACE flies while the sensors are not trusted.
    blind: BlindAscent | None = None
    events: list[Event] = field(default_factory=list)
    smc: SlidingModeController = field(init=False)
    es: ErrorSpaceController = field(init=False)
    cage: CageTarget = field(init=False)

    def __post_init__(self) -> None:
        self.rebuild_controllers()
        self.cage = CageTarget(self.params["CAGE_PERIOD_S"], self.params["SP_STALE_S"])

    @property
    def t_s(self) -> float:
        """Time of the latest sample (0 before the first)."""
        return self.sample.t_s if self.sample else 0.0

    def emit(self, kind: str, text: str, severity: str = "info") -> None:
        """Record an event for telemetry."""
        self.events.append(Event(self.t_s, kind, text, severity))

    def rebuild_controllers(self, changed: Iterable[str] | None = None) -> None:
        """(Re)design the controllers from the current parameters.

        Parameters
        ----------
        changed : iterable of str, optional
            The parameters that changed: only what depends on them is rebuilt (the error-space
            design only for its own inputs, :data:`vehicle_agent.params.ES_DESIGN_PARAMS`,
            and then from the memo :func:`error_space_design` when those inputs were seen
            before); nothing for a parameter no controller is built from. None: everything.

        Raises DesignError (and changes nothing) when the parameters give no design.
        """
        names = None if changed is None else set(changed)
        p = self.params

        def touched(group: frozenset[str]) -> bool:
            return names is None or not names.isdisjoint(group)

        limit = min(p["PLANES_LIM_RAD"], self.coeffs.planes_limit_rad)
        es = smc = None
        old = getattr(self, "es", None)
        if old is None or touched(ES_DESIGN_PARAMS | ES_CONTROLLER_PARAMS):
            design = old.design if old is not None and not touched(ES_DESIGN_PARAMS) else None
            if design is None:
                poles = poles_from_params(p)
                key = poles if isinstance(poles, str) else tuple(complex(x) for x in poles)
                design = error_space_design(self.coeffs, float(p["CAGE_PERIOD_S"]), key, CONTROL_DT_S)
            es = ErrorSpaceController(design, gate_m=p["ES_GATE_M"], planes_limit_rad=limit,
                                      anti_windup=bool(p["ES_ANTIWINDUP"]), aw_rate_rad_s=p["ES_AW_RATE"])
            if old is not None:  # a redesign in flight continues the compensator where it was
                es.xcom = old.xcom.copy()
                es.gate_open = old.gate_open
        if getattr(self, "smc", None) is None or touched(SMC_PARAMS):
            gains = SlidingModeGains(gain=p["SMC_GAIN"], eta=p["SMC_ETA"], phi=p["SMC_PHI"])
            smc = SlidingModeController(gains, planes_limit_rad=limit)
        # built all before any is kept: a refusal above changes nothing
        if es is not None:
            self.es = es
        if smc is not None:
            self.smc = smc
        if hasattr(self, "cage") and touched(CAGE_PARAMS):
            self.cage.period_s = p["CAGE_PERIOD_S"]
            self.cage.stale_s = p["SP_STALE_S"]

    def check_depth(self, depth_m: float, what: str) -> float:
        """Refuse a depth target outside [DEPTH_MIN_M, DEPTH_MAX_M] or non-finite."""
        require_finite(**{what: depth_m})
        lo, hi = self.params["DEPTH_MIN_M"], self.params["DEPTH_MAX_M"]
        if not lo <= depth_m <= hi:
            raise OutOfRangeError(f"{what} {depth_m:g} m outside the depth limits [{lo:g}, {hi:g}] m")
        return depth_m
