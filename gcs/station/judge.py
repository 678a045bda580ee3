"""Judge a flown mission against the criteria its scenario file states, and write the results.

The criteria live in the scenario's ``[expect]`` table, so the pass mark travels with the
mission, not with the code that judges it::

    [expect]
    handoff_s = [39.9, 40.1]          # hand-off to cage tracking inside this window
    settle_after_handoff_max_s = 40.0 # |e| < 1 cm for good within this long after it
    peak_last40_max_m = 0.01          # peak |e| over the last 40 s
    rms_last40_max_m = 0.005
    settle_max_s = 100.0              # |e| < 1 cm for good from this mission time on
    saturated_share_max = 0.2         # share of steps with the planes saturated

``cagetrack mission-check`` flies the mission in process (``cagetrack.app.simulate``);
``cagetrack gcs fly`` (:mod:`gcs.station.fly`) is the ground station flying it with the
three processes and judging its own recording with the same :func:`judge`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cagetrack.errors import CagetrackError
from cagetrack.metrics import TrackingMetrics
from cagetrack.scenario import EXPECT_CRITERIA

# criterion key -> (metric attribute, kind, unit, description); kind "max": value <= limit;
# "window": lo <= value <= hi. The one list, in the shared layer: the scenario loader refuses
# any other [expect] key when it reads the file.
CRITERIA = EXPECT_CRITERIA


@dataclass(frozen=True)
class Criterion:
    """One criterion's verdict: what was asked, what was measured, pass or fail."""

    key: str
    metric: str
    limit: float | list[float]
    measured: float | None
    passed: bool

    def text(self) -> str:
        """One line for a report, e.g. ``peak_last40_m = 0.0041 <= 0.01: pass``."""
        unit = CRITERIA[self.key][2]
        got = "never" if self.measured is None else f"{self.measured:.4g} {unit}".rstrip()
        if isinstance(self.limit, list):
            want = f"in [{self.limit[0]:g}, {self.limit[1]:g}] {unit}".rstrip()
        else:
            want = f"<= {self.limit:g} {unit}".rstrip()
        return f"{self.metric} = {got} {want}: {'pass' if self.passed else 'FAIL'}"


def parse_expect(expect: dict[str, Any], source: str = "scenario") -> dict[str, float | list[float]]:
    """Validate an ``[expect]`` table.

    Raises
    ------
    CagetrackError
        No criteria, an unknown key, a non-finite or non-numeric limit, a bad window.
    """
    if not expect:
        raise CagetrackError(f"{source} has no [expect] criteria: nothing to judge the mission by "
                             f"(keys: {', '.join(CRITERIA)})")
    out: dict[str, float | list[float]] = {}
    for key, value in expect.items():
        if key not in CRITERIA:
            raise CagetrackError(f"{source}: unknown criterion {key!r} (known: {', '.join(CRITERIA)})")
        kind = CRITERIA[key][1]
        try:
            limit = [float(v) for v in value] if kind == "window" else float(value)
        except (TypeError, ValueError) as exc:
            raise CagetrackError(f"{source}: criterion {key} = {value!r} is not "
                                 f"{'[low, high]' if kind == 'window' else 'a number'}") from exc
        values = limit if isinstance(limit, list) else [limit]
        if not all(math.isfinite(v) for v in values):
            raise CagetrackError(f"{source}: criterion {key} = {value!r} is not finite")
        if isinstance(limit, list) and (len(limit) != 2 or limit[0] > limit[1]):
            raise CagetrackError(f"{source}: criterion {key} = {value!r} must be [low, high] with low <= high")
        out[key] = limit
    return out


def judge(metrics: TrackingMetrics, expect: dict[str, Any], source: str = "scenario") -> list[Criterion]:
    """Every criterion of ``expect`` judged on ``metrics``; a metric that never happened fails."""
    verdicts = []
    for key, limit in parse_expect(expect, source).items():
        attr = CRITERIA[key].metric
        measured = getattr(metrics, attr)
        if measured is None:
            passed = False
        elif isinstance(limit, list):
            passed = limit[0] <= measured <= limit[1]
        else:
            passed = measured <= limit
        verdicts.append(Criterion(key, attr, limit, None if measured is None else float(measured), passed))
    return verdicts


def _write_rrd(trace: Any, path: Path) -> None:
    """The run as a Rerun recording: depth, cage, error and planes against simulated time."""
    import rerun as rr

    rec = rr.RecordingStream("cagetrack", recording_id=f"mission-{trace.scenario.name}")
    rec.save(path)
    times = rr.TimeColumn("sim_time", duration=trace.t_s)
    for entity, values in (("depth/vehicle_m", trace.depth_m), ("depth/cage_m", trace.cage_m),
                           ("error_m", trace.error_m), ("planes_rad", trace.planes_rad)):
        rec.send_columns(entity, indexes=[times], columns=rr.Scalars.columns(scalars=np.asarray(values)))
    rec.flush()
    rec.disconnect()


def write_results(trace: Any, verdicts: list[Criterion], out_dir: Path, rrd: bool = True,
                  flown_by: str = "in-process simulation (cagetrack.app.simulate)",
                  extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write ``metrics.json``, ``trace.csv``, ``report.md`` (and ``mission.rrd``) to ``out_dir``.

    ``trace`` is a :class:`cagetrack.app.simulate.Trace` or a :class:`gcs.station.fly.TlogTrace`
    (what the ground station recorded); ``extra`` adds keys to ``metrics.json``.
    Returns the JSON document written to ``metrics.json``.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    sc = trace.scenario
    m = trace.metrics()
    passed = bool(verdicts) and all(v.passed for v in verdicts)
    doc = {
        "scenario": sc.name,
        "title": sc.title,
        "scenario_file": str(sc.path) if sc.path else None,
        "flown_by": flown_by,
        "duration_s": sc.duration_s,
        "dt_s": sc.dt_s,
        "cage": asdict(sc.cage),
        "metrics": {**asdict(m), "settle_after_handoff_s": m.settle_after_handoff_s},
        "criteria": [asdict(v) for v in verdicts],
        "passed": passed,
        "events": [{"t_s": e.t_s, "kind": e.kind, "text": e.text} for e in trace.events],
        **(extra or {}),
    }
    (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    trace.write_csv(out_dir / "trace.csv")
    lines = [f"# Mission check: {sc.name}", "", sc.title, "", f"Flown by: {flown_by}", "",
             f"Verdict: **{'PASS' if passed else 'FAIL'}**", "", "## Criteria", ""]
    lines += [f"- {v.text()}" for v in verdicts]
    lines += ["", "## Metrics", "", "| metric | value |", "| --- | --- |"]
    lines += ["| " + label.replace("|", r"\|") + f" | {value} |" for label, value in m.rows()]
    lines += ["", f"Events: {len(trace.events)}; trace: trace.csv ({trace.t_s.size} rows)", ""]
    (out_dir / "report.md").write_text("\n".join(lines))
    if rrd:
        _write_rrd(trace, out_dir / "mission.rrd")
    return doc
