"""Monte Carlo over sea states: many drawn missions, each flown by the product's and the thesis's controller.

``cagetrack montecarlo [TABLE] --runs N --seed S`` (issue 13, "judged over many missions"). A sea-state table
(TOML, the bundled default ``cagetrack/data/sea-states.toml``) gives each mission setting as a constant, a
uniform range or a choice. Each run draws one mission (cage model, period or Tp, amplitude or Hs, period drift,
buoyancy bias, sensor noise as a scale of Appendix A's, setpoint latency and loss, the truth's hydrodynamic
coefficients scaled off the design, the seeds), writes it as a scenario file (so the scenario loader checks
it, and any mission can be flown again with ``cagetrack sim``), and flies the thesis's mission (depth hold to
the cage mean for ``handoff_s``, then cage tracking) in process with ``controller = "product"`` and, on the same
draw, ``controller = "thesis"``, and the oracle (``cagetrack.oracle.fly_oracle``: the best any controller could do
with the same planes limit knowing the cage's next 3 s; it tracks from t = 0, its settle times count from the
handoff too).

Every figure is judged from the truth: ``error_m = depth_m - cage_m`` of the run's trace (:func:`mission_figures`).

Reproducible: each key is drawn from its own generator seeded by (seed, key), run i's value its i-th draw
(reached by ``PCG64.advance``), so the missions do not depend on ``jobs`` (processes), on the batch's chunks or on
the order the runs finish in.
"""

from __future__ import annotations

import collections
import dataclasses
import difflib
import itertools
import json
import math
import tempfile
import threading
import tomllib
import zlib
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from importlib.resources import files
from multiprocessing import get_all_start_methods, get_context
from multiprocessing.context import BaseContext
from pathlib import Path
from typing import Any

import numpy as np

from cagetrack.app.simulate import run_scenario
from cagetrack.errors import CagetrackError, NonFiniteInputError, OutOfRangeError
from cagetrack.metrics import SETTLE_BAND_M
from cagetrack.oracle import fly_oracle
from cagetrack.scenario import CAGE_MODEL_KEYS, CAGE_MODELS, SCHEMA, Key, Scenario, load_scenario
from cagetrack.vehicle import VehicleCoefficients, load_coefficients, save_coefficients

#: The bundled default sea-state table.
DEFAULT_TABLE = Path(str(files("cagetrack") / "data" / "sea-states.toml"))
#: "Within 10 cm": |e| under this for every step of the window.
WITHIN_M = 0.10
ORACLE = "oracle"
#: Who may fly each mission: the two controllers (``[control] controller``) and the oracle (``cagetrack.oracle``);
#: all three by default.
CONTROLLERS = ("product", "thesis", ORACLE)
#: Percentiles of the summary.
PERCENTILES = (50.0, 95.0)
#: The coefficients a table may scale (the hydrodynamic and hydrostatic ones; not speed, size, mass, inertia).
SCALABLE = ("Zw_dot", "Zq_dot", "Mw_dot", "Mq_dot", "Zw", "Zq", "Mw", "Mq", "Mtheta", "Zdpl", "Mdpl")
SENSOR_CHANNELS = ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s")


class SeaStateError(CagetrackError):
    """A sea-state table that cannot be used (missing, bad TOML, unknown key, a value out of range)."""


# --- the table's format -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TableKey:
    """One key of a sea-state table.

    ``key`` carries the kind, default, unit, range and description (the scenario schema's own
    :class:`cagetrack.scenario.Key` where the key is a scenario key); ``drawn`` says whether a
    distribution (uniform, choice) may stand for it, else only a constant.
    """

    key: Key
    drawn: bool = True


def _scenario_key(table: str, key: str, drawn: bool = True, default: Any = None) -> TableKey:
    """A scenario key's spec (its range and meaning), with the table's own default."""
    spec = SCHEMA[table].keys[key]
    return TableKey(dataclasses.replace(spec, default=spec.default if default is None else default), drawn)


TABLE_SCHEMA: dict[str, dict[str, TableKey]] = {
    "mission": {
        "duration_s": TableKey(Key("float", 200.0, "s", "mission length flown", minimum=0.0, above=True), False),
        "handoff_s": TableKey(Key("float", 40.0, "s", "depth hold to the cage mean this long, then cage tracking "
                                  "(HANDOFF_S)", minimum=0.0, maximum=600.0), False),
        "window_s": TableKey(Key("float", 60.0, "s", "the final window RMS, max |e| and 'within 10 cm' judge",
                                 minimum=0.0, above=True), False),
        "design_period_s": TableKey(Key("float", 20.0, "s", "CAGE_PERIOD_S both controllers are given",
                                        minimum=5.0, maximum=120.0), False),
        "initial_depth_m": _scenario_key("vehicle", "initial_depth_m", drawn=False),
    },
    "cage": {
        "model": _scenario_key("cage", "model"),
        "mean_m": TableKey(Key("float", 3.0, "m", "mean cage depth, also the depth hold's target (MIS_DEPTH_M)",
                               minimum=0.0, maximum=15.0)),
        **{k: _scenario_key("cage", k) for k in ("period_s", "amplitude_m", "phase_rad", "period_drift_s_per_min")},
        "tp_s": _scenario_key("cage", "tp_s", default=20.0),
        "hs_m": _scenario_key("cage", "hs_m", default=0.5),
        "gamma": _scenario_key("cage", "gamma"),
        "harmonics": _scenario_key("cage", "harmonics", drawn=False),
    },
    "vehicle": {
        "truth": TableKey(Key("str", "aries", "-", "the design vehicle (name or .toml path, relative to the "
                              "table); the truth is it with its coefficients scaled"), False),
        "heave_force_bias_N": _scenario_key("vehicle", "heave_force_bias_N"),
        "pitch_moment_bias_Nm": _scenario_key("vehicle", "pitch_moment_bias_Nm"),
        "coefficient_scale": TableKey(Key("float", 1.0, "-", "each scaled coefficient of the truth times its own "
                                          "draw of this", minimum=0.5, maximum=1.5)),
        "scaled": TableKey(Key("str", None, "-", "the coefficients scaled (a list of names)", choices=SCALABLE),
                           False),
    },
    "sensors": {
        "noise_scale": TableKey(Key("float", 0.0, "-", "each standard deviation below times this draw",
                                    minimum=0.0, maximum=10.0)),
        **{k: _scenario_key("sensors", k, drawn=False) for k in SENSOR_CHANNELS},
    },
    "link": {k: _scenario_key("link", k) for k in ("setpoint_latency_s", "setpoint_loss")},
}


@dataclass(frozen=True)
class Dist:
    """A distribution of one table key: ``"constant"`` (one value), ``"uniform"`` (low, high) or ``"choice"``."""

    kind: str
    values: tuple[Any, ...]

    def values_at(self, u: np.ndarray) -> list[Any]:
        """The values of standard uniform doubles ``u``, shape (r,) (each in [0, 1)): a uniform key's
        ``low + (high - low) u``, a choice's ``values[int(u n)]``, a constant's value (``u`` unused).

        One formula for one run and for many (numpy elementwise: the same bits in either), so a run's value
        does not depend on how many runs are drawn with it.
        """
        if self.kind == "uniform":
            lo, hi = self.values
            return list((lo + (hi - lo) * u).tolist())
        if self.kind == "choice":
            n = len(self.values)
            return [self.values[i] for i in np.minimum((u * n).astype(np.int64), n - 1).tolist()]
        return [self.values[0]] * len(u)

    def text(self) -> str:
        """As the table wrote it."""
        if self.kind == "uniform":
            return f"uniform [{self.values[0]:g}, {self.values[1]:g}]"
        if self.kind == "choice":
            return "choice of " + ", ".join(str(v) for v in self.values)
        return str(self.values[0])


@dataclass(frozen=True)
class SeaStateTable:
    """A checked sea-state table: one :class:`Dist` per key (defaults where the file is silent)."""

    path: Path | None
    dists: dict[str, dict[str, Dist]]
    scaled: tuple[str, ...]
    truth: str

    def const(self, table: str, key: str) -> Any:
        """A constant key's value."""
        return self.dists[table][key].values[0]

    @property
    def duration_s(self) -> float:
        return float(self.const("mission", "duration_s"))

    @property
    def handoff_s(self) -> float:
        return float(self.const("mission", "handoff_s"))

    @property
    def window_s(self) -> float:
        return float(self.const("mission", "window_s"))


def _problem_value(where: str, spec: Key, value: Any) -> str | None:
    """Why ``value`` is not a valid constant for ``spec`` (None when it is)."""
    if spec.kind in ("float", "int"):
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"{where} = {value!r} must be a number"
        if spec.kind == "int" and not isinstance(value, int):
            return f"{where} = {value!r} must be an integer"
        if not math.isfinite(value):
            return f"{where} = {value!r} must be finite"
        lo, hi = spec.minimum, spec.maximum
        if (lo is not None and (value <= lo if spec.above else value < lo)) or (hi is not None and value > hi):
            return f"{where} = {value:g} must be {spec.allowed_text()}"
        return None
    if not isinstance(value, str):
        return f"{where} = {value!r} must be a string"
    if spec.choices and value not in spec.choices:
        close = difflib.get_close_matches(value, spec.choices, n=1)
        hint = f'; did you mean "{close[0]}"?' if close else ""
        return f'{where} = "{value}" is not one of {", ".join(spec.choices)}{hint}'
    return None


def _parse_dist(where: str, tk: TableKey, raw: Any) -> tuple[Dist | None, list[str]]:
    """``raw`` (a constant, ``{uniform = [lo, hi]}`` or ``{choice = [...]}``) checked against ``tk``."""
    spec = tk.key
    if not isinstance(raw, dict):
        problem = _problem_value(where, spec, raw)
        return (None, [problem]) if problem else (Dist("constant", (raw,)), [])
    if not tk.drawn:
        return None, [f"{where} is the same for every mission: give a constant, not {_short(raw)}"]
    if len(raw) != 1 or next(iter(raw)) not in ("uniform", "choice"):
        return None, [f"{where} = {_short(raw)}: a distribution is {{ uniform = [low, high] }} or "
                      "{ choice = [a, b, ...] }"]
    kind, values = next(iter(raw.items()))
    if not isinstance(values, list) or not values:
        return None, [f"{where}.{kind} must be a non-empty list"]
    if kind == "uniform":
        if spec.kind != "float":
            return None, [f"{where}: a uniform range needs a number key; give a choice"]
        if len(values) != 2:
            return None, [f"{where}.uniform must be [low, high], not {values!r}"]
    problems = [p for i, v in enumerate(values) if (p := _problem_value(f"{where}.{kind}[{i}]", spec, v))]
    if not problems and kind == "uniform" and values[0] > values[1]:
        problems.append(f"{where}.uniform = {values!r} must have low <= high")
    if problems:
        return None, problems
    return Dist(kind, tuple(float(v) if kind == "uniform" else v for v in values)), []


def _short(raw: Any) -> str:
    return json.dumps(raw) if isinstance(raw, dict | list) else repr(raw)


def load_table(path: str | Path | None = None) -> SeaStateTable:
    """Read and check a sea-state table (the bundled :data:`DEFAULT_TABLE` when ``path`` is None).

    Every problem is reported at once, each naming the ``table.key``.

    Raises
    ------
    SeaStateError
        Missing file, bad TOML, an unknown table or key (with the nearest valid name), a value of the wrong
        type or outside the key's range (the scenario schema's range where the key is a scenario key), a
        malformed distribution, a window that does not fit after the handoff.
    """
    p = DEFAULT_TABLE if path is None else Path(path)
    if not p.is_file():
        raise SeaStateError(f"sea-state table {p} not found (the bundled one is {DEFAULT_TABLE})")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise SeaStateError(f"{p}: {exc}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise SeaStateError(f"{p}: cannot read: {exc}") from exc
    problems: list[str] = []
    dists: dict[str, dict[str, Dist]] = {}
    scaled: tuple[str, ...] = ()
    truth = "aries"
    for table_name, content in doc.items():
        if table_name not in TABLE_SCHEMA:
            close = difflib.get_close_matches(table_name, TABLE_SCHEMA, n=1)
            hint = f"; did you mean [{close[0]}]?" if close else ""
            problems.append(f"unknown table [{table_name}]{hint} (tables: {', '.join(TABLE_SCHEMA)})")
            continue
        if not isinstance(content, dict):
            problems.append(f"{table_name} must be a table [{table_name}]")
            continue
        for key in content:
            if key not in TABLE_SCHEMA[table_name]:
                close = difflib.get_close_matches(key, TABLE_SCHEMA[table_name], n=1)
                hint = f"; did you mean {table_name}.{close[0]}?" if close else ""
                problems.append(f"unknown key {table_name}.{key}{hint} "
                                f"(keys of [{table_name}]: {', '.join(TABLE_SCHEMA[table_name])})")
    for table_name, keys in TABLE_SCHEMA.items():
        content = doc.get(table_name, {}) if isinstance(doc.get(table_name, {}), dict) else {}
        dists[table_name] = {}
        for key, tk in keys.items():
            where = f"{table_name}.{key}"
            if key == "scaled":
                raw = content.get(key, list(SCALABLE))
                if not (isinstance(raw, list) and all(isinstance(v, str) for v in raw)):
                    problems.append(f"{where} must be a list of coefficient names")
                    continue
                bad = [v for v in raw if v not in SCALABLE]
                problems += [f"{where}: {v!r} is not a coefficient that can be scaled (one of {', '.join(SCALABLE)})"
                             for v in bad]
                scaled = tuple(raw)
                continue
            if key not in content:
                if tk.key.default is None:
                    problems.append(f"{where} is required")
                else:
                    dists[table_name][key] = Dist("constant", (tk.key.default,))
                continue
            dist, key_problems = _parse_dist(where, tk, content[key])
            problems += key_problems
            if dist is not None:
                dists[table_name][key] = dist
            if key == "truth" and dist is not None:
                truth = _resolve_ref(str(dist.values[0]), p)
    if not problems:
        mission = dists["mission"]
        duration, handoff, window = (float(mission[k].values[0]) for k in ("duration_s", "handoff_s", "window_s"))
        if handoff + window > duration:
            problems.append(f"mission: handoff_s + window_s ({handoff:g} + {window:g} s) must fit in duration_s "
                            f"({duration:g} s): the figures judge tracking, not the depth hold")
        try:
            load_coefficients(truth)
        except CagetrackError as exc:
            problems.append(f"vehicle.truth: {exc}")
    if problems:
        if len(problems) == 1:
            raise SeaStateError(f"{p}: {problems[0]}")
        raise SeaStateError(f"{p}: {len(problems)} problems:\n" + "\n".join(f"  {m}" for m in problems))
    return SeaStateTable(p, dists, scaled, truth)


def _resolve_ref(ref: str, table_path: Path) -> str:
    """A coefficients path relative to the table's folder; a bundled name as it is."""
    if "/" in ref or ref.endswith(".toml"):
        candidate = (table_path.parent / ref).resolve()
        if candidate.exists():
            return str(candidate)
    return ref


# --- drawing a mission ----------------------------------------------------------------------------------------


#: Per (seed, key): the state of the key's generator before its first draw (:func:`_key_uniforms`).
_BASE_STATES: dict[tuple[int, str], Any] = {}
#: The bit generator the draws are made with, its state set from :data:`_BASE_STATES` each time (one per process;
#: the lock keeps two threads from sharing it mid-draw).
_SCRATCH = np.random.PCG64(0)
_SCRATCH_LOCK = threading.Lock()


def _key_uniforms(seed: int, name: str, first: int, end: int) -> np.ndarray:
    """Runs ``first`` to ``end - 1``'s standard uniform doubles of key ``name``, shape (end - first,).

    Each key has one generator per seed (PCG64 seeded by ``SeedSequence(seed, spawn_key=(crc32(name),))``), and
    run i's value is its i-th double: a double takes exactly one 64-bit output, so ``PCG64.advance(first)``
    reaches run ``first`` exactly, and one vector draw gives the runs after it. Run i's value does not depend
    on which runs are drawn with it, nor on the order.
    """
    base = _BASE_STATES.get((seed, name))
    if base is None:
        ss = np.random.SeedSequence(entropy=seed, spawn_key=(zlib.crc32(name.encode()),))
        base = _BASE_STATES.setdefault((seed, name), np.random.PCG64(ss).state)
    with _SCRATCH_LOCK:
        _SCRATCH.state = base
        _SCRATCH.advance(first)
        return np.random.Generator(_SCRATCH).random(end - first)


#: Keys that are the table's, the same for every mission (not in a mission's draws).
_PER_TABLE = frozenset({*(f"mission.{k}" for k in TABLE_SCHEMA["mission"]), "vehicle.truth",
                        "vehicle.coefficient_scale", *(f"sensors.{k}" for k in SENSOR_CHANNELS)})
#: A drawn seed is ``int(u * SEED_RANGE)`` of one uniform double (exact: u has 53 bits).
SEED_RANGE = 2**31


def draw_missions(table: SeaStateTable, seed: int, first: int, end: int) -> list[dict[str, Any]]:
    """The settings of runs ``first`` to ``end - 1`` (:func:`draw_mission` of each, each key drawn for all of
    them at once)."""
    if seed < 0 or first < 0 or end < first:
        raise OutOfRangeError("seed and run indices must be >= 0 (and end >= first)")
    r = end - first
    cols: dict[str, list[Any]] = {}
    for t, keys in table.dists.items():
        for k, d in keys.items():
            name = f"{t}.{k}"
            if name not in _PER_TABLE:
                cols[name] = d.values_at(_key_uniforms(seed, name, first, end) if d.kind != "constant"
                                         else np.zeros(r))
    models = cols["cage.model"]
    scale = table.dists["vehicle"]["coefficient_scale"]
    truth = {f"truth.{n}": scale.values_at(_key_uniforms(seed, f"vehicle.coefficient_scale.{n}", first, end))
             for n in table.scaled}
    seeds = {n: (_key_uniforms(seed, n, first, end) * SEED_RANGE).astype(np.int64).tolist()
             for n in ("cage.seed", "sensors.seed", "link.seed")}
    # the keys of the models a run does not fly are left out of its draws
    unused = {m: {f"cage.{k}" for other in CAGE_MODELS if other != m for k in CAGE_MODEL_KEYS[other]}
              for m in set(models)}
    out = []
    for j in range(r):
        skip = unused[models[j]]
        got = {name: col[j] for name, col in cols.items() if name not in skip}
        if models[j] == "jonswap":
            got["cage.seed"] = seeds["cage.seed"][j]
        for name, col in truth.items():
            got[name] = col[j]
        got["sensors.seed"] = seeds["sensors.seed"][j]
        got["link.seed"] = seeds["link.seed"][j]
        out.append(got)
    return out


def draw_mission(table: SeaStateTable, seed: int, index: int) -> dict[str, Any]:
    """The settings of run ``index`` of a Monte Carlo with ``seed``: a flat ``{"table.key": value}``.

    Only what the mission flies and the table does not fix for every mission is returned (a sine cage's keys,
    not a jonswap's; not [mission], the sensors' standard deviations at scale 1, the vehicle's name);
    ``truth.NAME`` is each scaled coefficient's factor; ``cage.seed`` (jonswap), ``sensors.seed`` and
    ``link.seed`` are drawn too. Each key's values over the runs are one generator's successive draws
    (:func:`_key_uniforms`): run ``index``'s is the same whether drawn alone or with others
    (:func:`draw_missions`).
    """
    if seed < 0 or index < 0:
        raise OutOfRangeError("seed and run index must be >= 0")
    return draw_missions(table, seed, index, index + 1)[0]


def truth_coefficients(table: SeaStateTable, draws: Mapping[str, Any],
                       base: VehicleCoefficients | None = None) -> VehicleCoefficients:
    """The drawn truth: the table's vehicle (``base``, loaded from the table when None) with each scaled
    coefficient times its draw."""
    base = load_coefficients(table.truth) if base is None else base
    changes: dict[str, float | str] = {name: getattr(base, name) * float(draws[f"truth.{name}"])
                                       for name in table.scaled}
    return base.replace(name=f"{base.name} off the design (Monte Carlo)", **changes)


def _toml_value(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


def mission_toml(table: SeaStateTable, draws: Mapping[str, Any], name: str, truth_file: str,
                 controller: str = "product") -> str:
    """The drawn mission as a scenario file (``truth_file`` relative to it; ``design`` the table's vehicle)."""
    mission = {k: d.values[0] for k, d in table.dists["mission"].items()}
    mean_m = float(draws["cage.mean_m"])
    cage = {k.split(".", 1)[1]: v for k, v in draws.items() if k.startswith("cage.")}
    scale = float(draws["sensors.noise_scale"])
    lines = [
        "# A mission drawn by `cagetrack montecarlo` (cagetrack/app/montecarlo.py): fly it with `cagetrack sim`",
        "[scenario]", f"name = {_toml_value(name)}",
        f"title = {_toml_value('Monte Carlo mission: depth hold to the cage mean, then cage tracking')}",
        f"duration_s = {_toml_value(mission['duration_s'])}", "",
        "[vehicle]", f"truth = {_toml_value(truth_file)}", f"design = {_toml_value(table.truth)}",
        f"initial_depth_m = {_toml_value(mission['initial_depth_m'])}",
        f"heave_force_bias_N = {_toml_value(draws['vehicle.heave_force_bias_N'])}",
        f"pitch_moment_bias_Nm = {_toml_value(draws['vehicle.pitch_moment_bias_Nm'])}", "",
        "[cage]", *(f"{k} = {_toml_value(v)}" for k, v in cage.items()), "",
        "[control]", f"controller = {_toml_value(controller)}", 'mode = "mission"', "",
        "[params]", f"HANDOFF_S = {_toml_value(float(mission['handoff_s']))}",
        f"MIS_DEPTH_M = {_toml_value(mean_m)}", f"CAGE_PERIOD_S = {_toml_value(float(mission['design_period_s']))}",
        "",
        "[sensors]", *(f"{k} = {_toml_value(scale * float(table.const('sensors', k)))}" for k in SENSOR_CHANNELS),
        f"seed = {draws['sensors.seed']}", "",
        "[link]", f"setpoint_latency_s = {_toml_value(draws['link.setpoint_latency_s'])}",
        f"setpoint_loss = {_toml_value(draws['link.setpoint_loss'])}", f"seed = {draws['link.seed']}", "",
    ]
    return "\n".join(lines)


def write_mission(folder: Path, table: SeaStateTable, draws: Mapping[str, Any], name: str) -> Path:
    """Write ``folder/NAME.toml`` and its truth ``folder/NAME-truth.toml``; the scenario file's path."""
    folder.mkdir(parents=True, exist_ok=True)
    truth = folder / f"{name}-truth.toml"
    save_coefficients(truth_coefficients(table, draws), truth, source="cagetrack montecarlo")
    path = folder / f"{name}.toml"
    path.write_text(mission_toml(table, draws, name, truth.name), encoding="utf-8")
    return path


# --- the figures of one run -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Figures:
    """What one flown mission scored, from its truth (SI units; None: never).

    Attributes
    ----------
    rms_m : float
        RMS of ``error_m = depth_m - cage_m`` over the final window.
    rms_pct_heave_std : float
        ``rms_m`` as a percentage of the cage's heave standard deviation over the same window
        (100 %: no better than staying at the mean); NaN for a cage that does not move.
    max_abs_m : float
        Largest ``|error_m|`` over the window.
    within_10cm : bool
        ``|error_m| < 10 cm`` at every step of the window.
    settle_10cm_s, settle_1cm_s : float or None
        Time after the handoff from which ``|error_m|`` stays under 10 cm (1 cm) to the end;
        0 when it always was; None when the last step is outside.
    """

    rms_m: float
    rms_pct_heave_std: float
    max_abs_m: float
    within_10cm: bool
    settle_10cm_s: float | None
    settle_1cm_s: float | None

    def as_json(self) -> dict[str, Any]:
        """JSON-safe (NaN -> null)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in dataclasses.asdict(self).items()}


def settle_after_s(t_s: np.ndarray, error_m: np.ndarray, start_s: float, band_m: float) -> float | None:
    """Time after ``start_s`` from which ``|error_m| < band_m`` to the end (0: always; None: never)."""
    return settle_after_rows(t_s, np.asarray(error_m, dtype=float).reshape(1, -1), start_s, band_m)[0]


def settle_after_rows(t_s: np.ndarray, error_m: np.ndarray, start_s: float, band_m: float) -> list[float | None]:
    """:func:`settle_after_s` of each row of ``error_m``, shape (m, n) (``t_s`` shape (n,))."""
    after = t_s >= start_s - 1e-9
    return _settle_rows(t_s[after], np.abs(error_m[:, after]), start_s, band_m)


def _settle_rows(t: np.ndarray, abs_err: np.ndarray, start_s: float, band_m: float) -> list[float | None]:
    """:func:`settle_after_rows` from the steps after ``start_s`` (``t`` (k,)) and ``|error_m|`` there (m, k)."""
    if t.size == 0:
        return [None] * abs_err.shape[0]
    outside = np.asarray(abs_err >= band_m)
    ever: list[bool] = list(np.any(outside, axis=1).tolist())
    last = t.size - 1 - np.argmax(outside[:, ::-1], axis=1)  # the last step outside (where ``ever``)
    always = float(t[0] - start_s) if t[0] > start_s else 0.0
    end = t.size - 1
    after: list[float] = list((t[np.minimum(last + 1, end)] - start_s).tolist())
    return [always if not e else None if k == end else a
            for e, k, a in zip(ever, last.tolist(), after, strict=True)]


def mission_figures(t_s: np.ndarray, error_m: np.ndarray, cage_m: np.ndarray, handoff_s: float,
                    window_s: float) -> Figures:
    """The :class:`Figures` of one run.

    Parameters
    ----------
    t_s, error_m, cage_m : ndarray, shape (n,)
        The trace's time, ``depth_m - cage_m`` and the true cage depth.
    handoff_s : float
        Where the settle times count from.
    window_s : float
        The final window (the last ``window_s`` of the run: samples with ``t > t[-1] - window_s``).
    """
    t, e, c = (np.asarray(a, dtype=float) for a in (t_s, error_m, cage_m))
    if t.size == 0 or not t.shape == e.shape == c.shape:
        raise OutOfRangeError(f"t_s, error_m, cage_m must be non-empty and of one shape, got {t.shape}, "
                              f"{e.shape}, {c.shape}")
    return mission_figures_rows(t, e.reshape(1, -1), c.reshape(1, -1), handoff_s, window_s)[0]


def mission_figures_rows(t_s: np.ndarray, error_m: np.ndarray, cage_m: np.ndarray, handoff_s: float,
                         window_s: float) -> list[Figures]:
    """:func:`mission_figures` of m runs at once: ``t_s`` shape (n,), ``error_m`` and ``cage_m`` shape (m, n)."""
    t, e, c = (np.asarray(a, dtype=float) for a in (t_s, error_m, cage_m))
    if t.size == 0 or e.ndim != 2 or not e.shape == c.shape or e.shape[1] != t.size:
        raise OutOfRangeError(f"t_s (n,), error_m and cage_m (m, n) of one n, got {t.shape}, {e.shape}, {c.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(e)) and np.all(np.isfinite(c))):
        raise NonFiniteInputError("a trace with non-finite time, error or cage depth")
    last = t >= t[-1] - window_s + 1e-9
    after = t >= handoff_s - 1e-9
    abs_after = np.abs(e[:, after])  # |e| once, for the window (inside it) and the settle times
    window = abs_after[:, last[after]] if np.all(after[last]) else np.abs(e[:, last])
    rms = np.sqrt(np.mean(e[:, last] ** 2, axis=1))
    std = np.std(c[:, last], axis=1)
    big = np.max(window, axis=1)
    within = np.all(window < WITHIN_M, axis=1)
    s10 = _settle_rows(t[after], abs_after, handoff_s, WITHIN_M)
    s1 = _settle_rows(t[after], abs_after, handoff_s, SETTLE_BAND_M)
    pct = np.full(e.shape[0], math.nan)
    np.divide(100.0 * rms, std, out=pct, where=std > 0)
    return [Figures(rms_m=r, rms_pct_heave_std=p, max_abs_m=b, within_10cm=w, settle_10cm_s=a, settle_1cm_s=o)
            for r, p, b, w, a, o in zip(rms.tolist(), pct.tolist(), big.tolist(), within.tolist(), s10, s1,
                                        strict=True)]


# --- flying -----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Flight:
    """One controller's run of a mission: the truth's columns, shape (n,) each."""

    t_s: np.ndarray
    depth_m: np.ndarray
    cage_m: np.ndarray
    error_m: np.ndarray


def fly(sc: Scenario, who: str, window_s: float = 60.0) -> Flight:
    """Fly ``sc`` with the product (``who = "product"``), the thesis's controller or the oracle (its 3 s preview;
    it picks its weight on the last ``window_s``, the window the figures judge)."""
    if who == ORACLE:
        run = fly_oracle(sc, window_s=window_s)
        return Flight(np.asarray(run.t_s), np.asarray(run.depth_m), np.asarray(run.cage_m), np.asarray(run.error_m))
    tr = run_scenario(dataclasses.replace(sc, controller=who))
    return Flight(tr.t_s, tr.depth_m, tr.cage_m, tr.error_m)


@dataclass(frozen=True)
class RunResult:
    """One run: its draws and, per controller, its figures (or why it failed)."""

    index: int
    draws: dict[str, Any]
    figures: dict[str, Figures | None]
    errors: dict[str, str] = field(default_factory=dict)

    def as_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"run": self.index, "draws": self.draws,
                               "figures": {k: (None if f is None else f.as_json()) for k, f in self.figures.items()}}
        if self.errors:
            doc["errors"] = self.errors
        return doc


def mission_scenario(table: SeaStateTable, seed: int, index: int, folder: Path) -> tuple[dict[str, Any], Scenario]:
    """Draw run ``index``, write it into ``folder`` and load it (the scenario loader checks the draw)."""
    draws = draw_mission(table, seed, index)
    return draws, load_scenario(write_mission(folder, table, draws, f"montecarlo-{seed}-{index}"))


def fly_run(table: SeaStateTable, seed: int, index: int, controllers: Sequence[str] = CONTROLLERS) -> RunResult:
    """Draw run ``index`` and fly it with every controller (module level: the process pool pickles it)."""
    figures: dict[str, Figures | None] = {}
    errors: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="cagetrack-mc-") as tmp:
        draws, sc = mission_scenario(table, seed, index, Path(tmp))
        for who in controllers:
            try:
                f = fly(sc, who, table.window_s)
                figures[who] = mission_figures(f.t_s, f.error_m, f.cage_m, table.handoff_s, table.window_s)
            except (CagetrackError, ArithmeticError) as exc:  # one bad run is a result, not the end of the study
                figures[who] = None
                errors[who] = f"{type(exc).__name__}: {exc}"
    return RunResult(index, draws, figures, errors)


#: Missions flown per array in ``run_montecarlo(batch=True)``, at most (bounds the memory: the noise of 2,500
#: missions of 200 s is 115 MB; larger arrays share each step's Python overhead among more missions).
BATCH_CHUNK = 2500


def fly_batch_runs(table: SeaStateTable, seed: int, first: int, end: int) -> list[RunResult]:
    """Draw runs ``first`` to ``end - 1`` and fly them as arrays with the thesis's controller
    (:func:`cagetrack.app.batch.fly_batch`; module level: the process pool pickles it)."""
    from cagetrack.app.batch import fly_batch

    draws = draw_missions(table, seed, first, end)
    f = fly_batch(table, draws)
    flown = [j for j in range(len(draws)) if j not in f.unflown]  # the others flown one by one, as they must be
    figures = dict(zip(flown, mission_figures_rows(f.t_s, f.error_m[flown], f.cage_m[flown], table.handoff_s,
                                                   table.window_s), strict=True)) if flown else {}
    return [RunResult(first + j, d, {"thesis": figures[j]}) if j in figures
            else fly_run(table, seed, first + j, ("thesis",)) for j, d in enumerate(draws)]


def _batch_context() -> BaseContext:
    """The batch's processes: forked when the caller runs no other thread (nothing can be forked holding a
    lock, and a forked child starts with numpy, scipy and the agent imported: about 2 s a spawned child spends),
    else spawned (a fresh interpreter each, as the one-by-one runs' pool)."""
    if threading.active_count() == 1 and "fork" in get_all_start_methods():
        return get_context("fork")
    return get_context("spawn")


def _fly_shared(table: SeaStateTable, seed: int, cuts: Sequence[tuple[int, int]], jobs: int,
                take: Callable[[list[RunResult]], None]) -> None:
    """Fly the chunks ``cuts`` in this process and ``jobs - 1`` others: this one takes them from the front, each
    other process from the back, handed its next the moment it hands one in (a spawned process, still
    importing, takes none until it can fly). So a process that starts late costs nothing but its share."""
    pending = collections.deque(cuts)
    lock = threading.Lock()
    handed: list[Future[list[RunResult]]] = []

    with ProcessPoolExecutor(max_workers=jobs - 1, mp_context=_batch_context()) as pool:

        def hand_out(_done: Future[list[RunResult]] | None = None) -> None:
            with lock:
                if not pending:
                    return
                lo, hi = pending.pop()
                fut = pool.submit(fly_batch_runs, table, seed, lo, hi)
                handed.append(fut)
            fut.add_done_callback(hand_out)  # runs in the pool's thread when the chunk is back

        for _ in range(jobs - 1):
            hand_out()
        taken = 0
        while True:
            with lock:
                chunk = pending.popleft() if pending else None
            if chunk is None:
                break
            take(fly_batch_runs(table, seed, *chunk))
            while taken < len(handed) and handed[taken].done():  # the other processes' chunks, as they come
                take(handed[taken].result())
                taken += 1
        while True:
            with lock:
                rest = handed[taken:]
            if not rest:
                break
            for fut in rest:
                take(fut.result())
            taken += len(rest)


def check_controllers(controllers: Sequence[str]) -> None:
    """Refuse an empty list, a repeated or an unknown name."""
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if not controllers or unknown or len(set(controllers)) != len(controllers):
        raise OutOfRangeError(f"controllers {', '.join(controllers) or '(none)'}: name each of "
                              f"{', '.join(CONTROLLERS)} at most once" + (f" ({', '.join(unknown)} unknown)"
                                                                           if unknown else ""))


def run_montecarlo(table: SeaStateTable, runs: int, seed: int, jobs: int = 1,
                   on_done: Callable[[RunResult], None] | None = None,
                   controllers: Sequence[str] = CONTROLLERS, batch: bool = False) -> list[RunResult]:
    """Fly ``runs`` drawn missions; the results in run order.

    ``jobs > 1`` flies them in that many processes (spawned, so no thread of the caller's, e.g. a progress bar,
    is forked). ``on_done`` is called after each run, in the order they finish. ``controllers``: who flies each
    mission (of :data:`CONTROLLERS`). ``batch``: the thesis's controller only, at most :data:`BATCH_CHUNK`
    missions at a time as arrays (:mod:`cagetrack.app.batch`), the chunks shared between this process and
    ``jobs - 1`` others (:func:`_fly_shared`; forked or spawned, :func:`_batch_context`); a table it cannot fly
    is refused before anything flies (:class:`cagetrack.app.batch.BatchRefused`).
    """
    if runs < 1:
        raise OutOfRangeError(f"runs must be at least 1, got {runs}")
    if jobs < 1:
        raise OutOfRangeError(f"jobs must be at least 1, got {jobs}")
    if seed < 0:
        raise OutOfRangeError(f"seed must be >= 0, got {seed}")
    check_controllers(controllers)
    done: list[RunResult] = []
    if batch:
        from cagetrack.app.batch import BatchRefused, table_refusal

        if list(controllers) != ["thesis"]:
            raise BatchRefused(f"the batch flies the thesis's controller only, not {', '.join(controllers)}")
        if (why := table_refusal(table)) is not None:
            raise BatchRefused(why)
        # chunks of at most BATCH_CHUNK, at least four a process (so the processes end close together)
        count = max(-(-runs // BATCH_CHUNK), 4 * jobs if jobs > 1 else 1)
        edges = [runs * i // count for i in range(count + 1)]
        cuts = [(lo, hi) for lo, hi in itertools.pairwise(edges) if hi > lo]

        def take(chunk: list[RunResult]) -> None:
            done.extend(chunk)
            for r in chunk:
                if on_done:
                    on_done(r)

        if jobs == 1 or len(cuts) == 1:
            for lo, hi in cuts:
                take(fly_batch_runs(table, seed, lo, hi))
        else:
            _fly_shared(table, seed, cuts, jobs, take)
        return sorted(done, key=lambda r: r.index)
    if jobs == 1:
        for i in range(runs):
            done.append(fly_run(table, seed, i, controllers))
            if on_done:
                on_done(done[-1])
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(fly_run, table, seed, i, controllers) for i in range(runs)]
            for fut in as_completed(futures):
                done.append(fut.result())
                if on_done:
                    on_done(done[-1])
    return sorted(done, key=lambda r: r.index)


# --- the summary ----------------------------------------------------------------------------------------------


def percentiles(values: Sequence[float | None]) -> dict[str, float | None]:
    """Median and 95th percentile (numpy's linear interpolation) of ``values``; None counts as never (infinite):
    a percentile that reaches into them is None."""
    if not values:
        return {"median": None, "p95": None}
    big = 1e300  # stands for "never" so the interpolation stays defined; anything that large comes back None
    arr = np.array([big if v is None or not math.isfinite(v) else v for v in values], dtype=float)
    out: dict[str, float | None] = {}
    for name, q in zip(("median", "p95"), PERCENTILES, strict=True):
        v = float(np.percentile(arr, q))
        out[name] = None if v >= big * 1e-3 else v
    return out


def summarize(results: Sequence[RunResult], controllers: Sequence[str]) -> dict[str, Any]:
    """Per controller: the distribution of the runs' figures.

    ``rms_m``, ``rms_pct_heave_std``, ``max_abs_m``: median and p95 over the runs that flew; ``within_10cm_share``:
    the share of *all* runs within 10 cm for the whole window (a failed run is not); ``settle_*``: median and p95
    with a run that never settled as infinite, and the share that never did.
    """
    out: dict[str, Any] = {}
    for who in controllers:
        figs = [r.figures.get(who) for r in results]
        ok = [f for f in figs if f is not None]
        pct = [f.rms_pct_heave_std for f in ok if math.isfinite(f.rms_pct_heave_std)]
        out[who] = {
            "runs": len(figs),
            "failed": len(figs) - len(ok),
            "rms_m": percentiles([f.rms_m for f in ok]),
            "rms_pct_heave_std": percentiles(pct),
            "max_abs_m": percentiles([f.max_abs_m for f in ok]),
            "within_10cm_share": sum(f.within_10cm for f in ok) / len(figs) if figs else None,
            **{key: {**percentiles([getattr(f, key) for f in ok]),
                     "never_share": (sum(getattr(f, key) is None for f in ok) / len(ok)) if ok else None}
               for key in ("settle_10cm_s", "settle_1cm_s")},
        }
    return out


def summary_rows(summary: Mapping[str, Any], controllers: Sequence[str]) -> list[tuple[str, list[str]]]:
    """(label, one cell per controller) rows of the printed table."""
    def cm(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.2f} cm"

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f} %"

    def sec(v: float | None) -> str:
        return "never" if v is None else f"{v:.1f} s"

    rows: list[tuple[str, list[str]]] = [
        ("RMS error, median", [cm(summary[c]["rms_m"]["median"]) for c in controllers]),
        ("RMS error, p95", [cm(summary[c]["rms_m"]["p95"]) for c in controllers]),
        ("RMS / heave std, median", [pct(summary[c]["rms_pct_heave_std"]["median"]) for c in controllers]),
        ("RMS / heave std, p95", [pct(summary[c]["rms_pct_heave_std"]["p95"]) for c in controllers]),
        ("max |e|, p95", [cm(summary[c]["max_abs_m"]["p95"]) for c in controllers]),
        ("within 10 cm (share of runs)", [pct(100 * summary[c]["within_10cm_share"]) for c in controllers]),
        ("|e| < 10 cm after handoff, median", [sec(summary[c]["settle_10cm_s"]["median"]) for c in controllers]),
        ("|e| < 10 cm after handoff, p95", [sec(summary[c]["settle_10cm_s"]["p95"]) for c in controllers]),
        ("|e| < 1 cm after handoff, median", [sec(summary[c]["settle_1cm_s"]["median"]) for c in controllers]),
        ("|e| < 1 cm after handoff, p95", [sec(summary[c]["settle_1cm_s"]["p95"]) for c in controllers]),
        ("never under 1 cm (share)", [pct(100 * (summary[c]["settle_1cm_s"]["never_share"] or 0.0))
                                      for c in controllers]),
    ]
    if any(summary[c]["failed"] for c in controllers):
        rows.append(("failed runs", [str(summary[c]["failed"]) for c in controllers]))
    return rows


def result_doc(table: SeaStateTable, results: Sequence[RunResult], seed: int) -> dict[str, Any]:
    """The JSON document: settings, per-run draws and figures, the summary."""
    controllers = [c for c in CONTROLLERS if any(c in r.figures for r in results)]
    return {
        "tool": "cagetrack montecarlo",
        "table": str(table.path) if table.path else None,
        "table_text": table.path.read_text(encoding="utf-8") if table.path else None,
        "seed": seed,
        "runs": len(results),
        "controllers": controllers,
        "window": {"last_s": table.window_s, "handoff_s": table.handoff_s, "duration_s": table.duration_s,
                   "within_m": WITHIN_M, "settle_band_m": SETTLE_BAND_M,
                   "percentiles": "numpy linear interpolation; a run that never settled counts as infinite",
                   "error": "truth: depth_m - cage_m of the trace"},
        "summary": summarize(results, controllers),
        "missions": [r.as_json() for r in results],
    }


def write_json(doc: Mapping[str, Any], path: Path) -> None:
    """``doc`` as indented JSON (NaN never: the figures turn it into null)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")


# --- the report -------------------------------------------------------------------------------------------------


def pick_typical_and_worst(results: Sequence[RunResult], who: str = "product") -> tuple[RunResult, RunResult]:
    """The run of median RMS (the lower middle of an even count) and the run of largest RMS, for ``who``
    (a failed run is the worst)."""
    def key(r: RunResult) -> float:
        f = r.figures.get(who)
        return math.inf if f is None else f.rms_m
    ordered = sorted(results, key=key)
    return ordered[(len(ordered) - 1) // 2], ordered[-1]


def plot_mission(flights: Mapping[str, Flight], handoff_s: float, window_s: float, title: str, path: Path) -> None:
    """Depth, cage and error against time, one line per controller; PNG at ``path`` (Agg, no display)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 6.5))
    FigureCanvasAgg(fig)
    ax_d, ax_e = fig.subplots(2, 1, sharex=True)
    colours = {"product": "tab:blue", "thesis": "tab:orange", ORACLE: "tab:green"}
    first = next(iter(flights.values()))
    ax_d.plot(first.t_s, first.cage_m, color="black", lw=1.2, label="cage (truth)")
    for who, f in flights.items():
        ax_d.plot(f.t_s, f.depth_m, color=colours.get(who), lw=1.0, label=who)
        ax_e.plot(f.t_s, 100 * f.error_m, color=colours.get(who), lw=1.0, label=who)
    end = float(first.t_s[-1])
    for ax in (ax_d, ax_e):
        ax.axvline(handoff_s, color="grey", ls=":", lw=1)
        ax.axvspan(end - window_s, end, color="grey", alpha=0.12)
        ax.grid(alpha=0.3)
    for band in (-100 * WITHIN_M, 100 * WITHIN_M):
        ax_e.axhline(band, color="red", ls="--", lw=0.8)
    ax_d.invert_yaxis()
    ax_d.set_ylabel("depth (m, down)")
    ax_e.set_ylabel("error depth - cage (cm)")
    ax_e.set_xlabel("time (s); dotted: handoff; shaded: the judged window")
    lim = max(20.0, min(200.0, 1.1 * max(float(np.max(np.abs(100 * f.error_m[f.t_s >= handoff_s])))
                                         for f in flights.values())))
    ax_e.set_ylim(-lim, lim)
    ax_d.legend(loc="upper right", fontsize=8)
    ax_d.set_title(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, metadata={"Software": None})


def _draws_text(draws: Mapping[str, Any]) -> str:
    def one(k: str, v: Any) -> str:
        return f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
    return ", ".join(one(k, v) for k, v in draws.items() if not k.startswith("truth."))


def _brief(draws: Mapping[str, Any]) -> str:
    """One line of what matters most in a mission's draws."""
    if draws["cage.model"] == "jonswap":
        cage = f"JONSWAP Tp {draws['cage.tp_s']:.1f} s, Hs {draws['cage.hs_m']:.2f} m"
    else:
        cage = (f"sine {draws['cage.period_s']:.1f} s ({draws['cage.period_drift_s_per_min']:+.2f} s/min), "
                f"{draws['cage.amplitude_m']:.2f} m")
    return (f"{cage}; bias {draws['vehicle.heave_force_bias_N']:.1f} N; noise x{draws['sensors.noise_scale']:.2f}; "
            f"latency {draws['link.setpoint_latency_s']:.2f} s, loss {100 * draws['link.setpoint_loss']:.0f} %")


def write_report(folder: Path, table: SeaStateTable, results: Sequence[RunResult], seed: int,
                 doc: Mapping[str, Any] | None = None) -> Path:
    """``folder``: ``montecarlo.json``, ``summary.md``, ``typical.png``, ``worst.png`` (the runs of median and of
    largest RMS of the product, or of the first controller flown) and the two missions as scenario files
    (``missions/``, fly again with ``cagetrack sim``). Returns the markdown's path."""
    folder.mkdir(parents=True, exist_ok=True)
    doc = doc if doc is not None else result_doc(table, results, seed)
    write_json(doc, folder / "montecarlo.json")
    controllers = list(doc["controllers"])
    judged = controllers[0]  # the product when it flew
    typical, worst = pick_typical_and_worst(results, judged)
    md = [f"# Monte Carlo: {len(results)} missions from {table.path}", "",
          f"`cagetrack montecarlo {table.path} --runs {len(results)} --seed {seed}`. Each mission: depth hold to "
          f"the cage mean for {table.handoff_s:g} s, then cage tracking, {table.duration_s:g} s in all; figures "
          f"from the truth (`depth_m - cage_m`) over the last {table.window_s:g} s; settle times counted from the "
          "handoff; median and p95 by numpy's linear interpolation.", "",
          "| figure | " + " | ".join(controllers) + " |", "| --- |" + " --- |" * len(controllers)]
    md += [f"| {label} | " + " | ".join(cells) + " |" for label, cells in summary_rows(doc["summary"], controllers)]
    missions = folder / "missions"
    for label, r in (("typical", typical), ("worst", worst)):
        path = write_mission(missions, table, r.draws, label)
        sc = load_scenario(path)
        flights = {}
        for who in controllers:
            try:
                flights[who] = fly(sc, who, table.window_s)
            except (CagetrackError, ArithmeticError):
                continue
        f = r.figures.get(judged)
        score = "failed" if f is None else f"{judged} RMS {100 * f.rms_m:.2f} cm"
        title = f"{label} mission (run {r.index}, {score})\n{_brief(r.draws)}"
        if flights:
            plot_mission(flights, table.handoff_s, table.window_s, title, folder / f"{label}.png")
        md += ["", f"## The {label} mission (run {r.index}, {score})", "",
               _draws_text(r.draws), "",
               f"![{label}]({label}.png)", "",
               f"Fly it again: `cagetrack sim {path}` (the product; `controller = \"thesis\"` in the file for the "
               "thesis's controller)."]
    out = folder / "summary.md"
    out.write_text("\n".join(md) + "\n", encoding="utf-8")
    return out
