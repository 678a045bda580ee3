"""Scenario files (TOML): the plant, the cage, the vehicle's mode and parameters.

Example (``scenarios/sea-trial.toml``)::

    [scenario]
    name = "sea-trial"
    duration_s = 150.0
    [vehicle]
    truth = "aries"            # plant coefficients (name or path)
    design = "aries"           # controller design coefficients
    initial_depth_m = 0.0
    [cage]
    mean_m = 3.0
    amplitude_m = 0.5
    period_s = 20.0
    [control]
    mode = "mission"           # mission | cage_tracking | depth_hold
    follow_cage = false        # depth_hold only: hold target follows the cage (Figure 3)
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
from pathlib import Path
from typing import Any

from cagetrack.errors import CagetrackError, OutOfRangeError, require_finite
from cagetrack.modes import Mode
from sim_bridge.cage import CageMotion

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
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
        params=dict(doc.get("params", {})),
        noise=sensors,
        seed=seed,
        title=sc.get("title", ""),
        thesis_figure=thesis.get("figure", ""),
        thesis_reports=thesis.get("reports", ""),
        expect=dict(doc.get("expect", {})),
    )
    require_finite(duration_s=s.duration_s, dt_s=s.dt_s, initial_depth_m=s.initial_depth_m)
    if s.duration_s <= 0 or s.dt_s <= 0:
        raise OutOfRangeError(f"{path}: duration_s and dt_s must be positive")
    return s
