"""Scenario files (TOML): the plant, the cage, the vehicle's mode and parameters.

The vehicle's part ([control]: mode, hold targets, test signal) is flown by
:class:`vehicle_agent.scenario_program.ScenarioProgram`, in process and in the agent.

Example (``scenarios/sea-trial.toml``)::

    [scenario]
    name = "sea-trial"
    duration_s = 150.0
    [vehicle]
    truth = "aries"            # plant coefficients (name or path)
    design = "aries"           # controller design coefficients
    initial_depth_m = 0.0
    planes_lag_tau = 0.5       # optional planes actuator lag (Appendix C); default none
    [cage]
    mean_m = 3.0
    amplitude_m = 0.5
    period_s = 20.0
    [control]
    mode = "mission"           # mission | cage_tracking | depth_hold
    follow_cage = false        # depth_hold only: hold target follows the cage (Figure 3)
    depth_schedule = [[0, 4.0], [40, 10.0]]  # depth_hold only: [t_s, depth_m] steps
    depth_schedule_repeat_s = 80.0  # optional: the schedule repeats with this period
    planes_dither_rad = 0.1    # identification test signal the vehicle adds to its planes: a
    planes_dither_hold_s = 1.0 #   pseudo-random binary sequence, +-amplitude, held this long
    [params]                   # vehicle-agent tunables (validated)
    ES_ANTIWINDUP = 0
    [thesis]                   # what the thesis reports, for the reproduction report
    figure = "Figures 17-20"
    reports = "..."
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

from cagetrack.cage import CageMotion
from cagetrack.errors import CagetrackError, OutOfRangeError, require_finite
from cagetrack.modes import Mode

# Package data, so a non-editable install finds them too. A Path (not only a Traversable):
# a scenario's relative coefficient references resolve beside its file; wheels install unzipped.
SCENARIO_DIR = Path(str(files("cagetrack") / "data" / "scenarios"))
MODES = {"mission": Mode.MISSION, "cage_tracking": Mode.CAGE_TRACKING, "depth_hold": Mode.DEPTH_HOLD}


@dataclass
class Scenario:
    """A parsed scenario."""

    name: str
    path: Path | None
    duration_s: float = 150.0
    dt_s: float = 0.125
    truth: str = "aries"
    design: str = "aries"
    initial_depth_m: float = 0.0
    cage: CageMotion = field(default_factory=CageMotion)
    mode: Mode = Mode.MISSION
    follow_cage: bool = False
    depth_schedule: list[tuple[float, float]] = field(default_factory=list)
    depth_schedule_repeat_s: float | None = None
    planes_lag_tau: float | None = None
    planes_dither_rad: float = 0.0
    planes_dither_hold_s: float = 1.0
    params: dict[str, float] = field(default_factory=dict)
    noise: dict[str, float] = field(default_factory=dict)
    seed: int = 0
    title: str = ""
    thesis_figure: str = ""
    thesis_reports: str = ""
    expect: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """Number of control steps (rows of the trace)."""
        return int(round(self.duration_s / self.dt_s))

    @property
    def planes_limit_rad(self) -> float:
        """The planes limit the vehicle flies: its PLANES_LIM_RAD (the scenario's or the
        default), never beyond the design vehicle's own limit."""
        from cagetrack.params import PLANES_LIMIT_DEFAULT_RAD
        from cagetrack.vehicle import load_coefficients

        return min(float(self.params.get("PLANES_LIM_RAD", PLANES_LIMIT_DEFAULT_RAD)),
                   load_coefficients(self.design).planes_limit_rad)

    def scheduled_depth_m(self, t_s: float) -> float | None:
        """The depth-hold target the schedule sets at ``t_s`` (None without a schedule)."""
        if self.depth_schedule_repeat_s is not None:
            t_s = t_s % self.depth_schedule_repeat_s
        target = None
        for t_from, depth in self.depth_schedule:
            if t_s + 1e-9 >= t_from:
                target = depth
        return target


def planes_dither(sc: Scenario) -> np.ndarray | None:
    """The scenario's identification test signal per step, shape (steps,), or None.

    A pseudo-random binary sequence of +-``planes_dither_rad``, each level held
    ``planes_dither_hold_s``; seeded from the scenario's sensor seed, so runs repeat.
    The vehicle's software adds it to its planes command
    (:class:`vehicle_agent.scenario_program.ScenarioProgram`).
    """
    if sc.planes_dither_rad <= 0:
        return None
    hold = max(1, int(round(sc.planes_dither_hold_s / sc.dt_s)))
    levels = np.random.default_rng(sc.seed + 7919).choice([-1.0, 1.0], size=sc.steps // hold + 1)
    return sc.planes_dither_rad * np.repeat(levels, hold)[: sc.steps]


def _parse_schedule(raw: object, path: Path) -> list[tuple[float, float]]:
    """``[[t_s, depth_m], ...]`` with increasing times, starting at 0."""
    if not isinstance(raw, list) or not raw:
        raise CagetrackError(f"{path}: control.depth_schedule must be a non-empty list of [t_s, depth_m]")
    out: list[tuple[float, float]] = []
    for item in raw:
        if not (isinstance(item, list) and len(item) == 2
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in item)):
            raise CagetrackError(f"{path}: control.depth_schedule entry {item!r} is not [t_s, depth_m]")
        t_s, depth_m = float(item[0]), float(item[1])
        require_finite(schedule_t_s=t_s, schedule_depth_m=depth_m)
        if out and t_s <= out[-1][0]:
            raise CagetrackError(
                f"{path}: control.depth_schedule times must increase ({t_s} after {out[-1][0]})")
        out.append((t_s, depth_m))
    if out[0][0] != 0.0:
        raise CagetrackError(f"{path}: control.depth_schedule must start at t = 0")
    return out


def with_params(scenario: Scenario, **params: float) -> Scenario:
    """A copy of ``scenario`` with some vehicle-agent parameters overridden."""
    return dataclasses.replace(scenario, params={**scenario.params, **params})


def _resolve_coeffs_ref(ref: str, base: Path | None) -> str:
    if base is not None and ("/" in ref or ref.endswith(".toml")):
        candidate = (base.parent / ref).resolve()
        if candidate.exists():
            return str(candidate)
    return ref


def find_scenario(name_or_path: str | Path) -> Path:
    """A scenario by name (``sea-trial``, ``fig10``) or path; clear error if missing."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    candidate = SCENARIO_DIR / f"{name_or_path}.toml"
    if candidate.is_file():
        return candidate
    known = ", ".join(sorted(q.stem for q in SCENARIO_DIR.glob("*.toml")))
    raise CagetrackError(f"scenario {name_or_path!r} not found (a path, or one of: {known})")


def list_scenarios() -> list[Path]:
    """Every bundled scenario file, sorted by name."""
    return sorted(SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Parse and validate a scenario file.

    Raises
    ------
    CagetrackError
        Missing file, bad TOML, unknown keys or modes, non-finite numbers.
    """
    path = find_scenario(name_or_path)
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CagetrackError(f"{path}: {exc}") from exc
    allowed = {"scenario", "vehicle", "cage", "control", "params", "sensors", "thesis", "expect"}
    if unknown := set(doc) - allowed:
        raise CagetrackError(f"{path}: unknown tables {', '.join(sorted(unknown))}")
    sc, veh, ctl = doc.get("scenario", {}), doc.get("vehicle", {}), doc.get("control", {})
    mode_name = ctl.get("mode", "mission")
    if mode_name not in MODES:
        raise CagetrackError(f"{path}: control.mode {mode_name!r} not one of {', '.join(MODES)}")
    try:
        cage = CageMotion(**doc.get("cage", {}))
    except TypeError as exc:
        raise CagetrackError(f"{path}: [cage]: {exc}") from exc
    sensors = dict(doc.get("sensors", {}))
    seed = int(sensors.pop("seed", 0))
    thesis = doc.get("thesis", {})
    schedule = _parse_schedule(ctl["depth_schedule"], path) if "depth_schedule" in ctl else []
    if schedule and mode_name != "depth_hold":
        raise CagetrackError(f"{path}: control.depth_schedule needs mode = \"depth_hold\"")
    if schedule and ctl.get("follow_cage", False):
        raise CagetrackError(f"{path}: control.depth_schedule and follow_cage exclude each other")
    lag = veh.get("planes_lag_tau")
    repeat = ctl.get("depth_schedule_repeat_s")
    if repeat is not None:
        if not schedule:
            raise CagetrackError(f"{path}: control.depth_schedule_repeat_s needs a depth_schedule")
        require_finite(depth_schedule_repeat_s=repeat)
        if repeat <= schedule[-1][0]:
            raise CagetrackError(f"{path}: control.depth_schedule_repeat_s ({repeat}) must be after the "
                                 f"schedule's last time ({schedule[-1][0]})")
    s = Scenario(
        name=sc.get("name", path.stem),
        path=path,
        duration_s=float(sc.get("duration_s", 150.0)),
        dt_s=float(sc.get("dt_s", 0.125)),
        truth=_resolve_coeffs_ref(veh.get("truth", "aries"), path),
        design=_resolve_coeffs_ref(veh.get("design", "aries"), path),
        initial_depth_m=float(veh.get("initial_depth_m", 0.0)),
        cage=cage,
        mode=MODES[mode_name],
        follow_cage=bool(ctl.get("follow_cage", False)),
        depth_schedule=schedule,
        depth_schedule_repeat_s=None if repeat is None else float(repeat),
        planes_lag_tau=None if lag is None else float(lag),
        planes_dither_rad=float(ctl.get("planes_dither_rad", 0.0)),
        planes_dither_hold_s=float(ctl.get("planes_dither_hold_s", 1.0)),
        params=dict(doc.get("params", {})),
        noise=sensors,
        seed=seed,
        title=sc.get("title", ""),
        thesis_figure=thesis.get("figure", ""),
        thesis_reports=thesis.get("reports", ""),
        expect=dict(doc.get("expect", {})),
    )
    require_finite(duration_s=s.duration_s, dt_s=s.dt_s, initial_depth_m=s.initial_depth_m,
                   planes_dither_rad=s.planes_dither_rad, planes_dither_hold_s=s.planes_dither_hold_s)
    if s.planes_lag_tau is not None:
        require_finite(planes_lag_tau=s.planes_lag_tau)
        if not 0.0 < s.planes_lag_tau <= 1.0:
            raise OutOfRangeError(f"{path}: vehicle.planes_lag_tau must be in (0, 1], got {s.planes_lag_tau}")
    if not 0.0 <= s.planes_dither_rad <= 0.4 or s.planes_dither_hold_s <= 0:
        raise OutOfRangeError(f"{path}: planes_dither_rad must be in [0, 0.4] rad and "
                              "planes_dither_hold_s positive")
    if s.duration_s <= 0 or s.dt_s <= 0:
        raise OutOfRangeError(f"{path}: duration_s and dt_s must be positive")
    return s
