"""Property-based tests of the scenario loader: cagetrack.scenario.load_scenario on generated TOML documents."""

from __future__ import annotations

import datetime as dt
import json
import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from cagetrack.cage import JonswapCage
from cagetrack.errors import CagetrackError
from cagetrack.scenario import CAGE_MODEL_KEYS, MODES, SCHEMA, Key, load_scenario
from tests.toml_text import toml

FAST = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])

#: TOML's integers are 64-bit (the spec); tomllib reads larger ones too, see the huge-integer test below.
toml_int = st.integers(-(2**63), 2**63 - 1)
toml_float = st.floats(allow_nan=True, allow_infinity=True)
toml_scalar = st.one_of(
    toml_float, toml_int, st.booleans(), st.text(max_size=8), st.sampled_from(list(MODES) + ["Mission", "depthhold"]),
    st.datetimes(min_value=dt.datetime(1900, 1, 1), max_value=dt.datetime(2100, 1, 1)), st.dates(), st.times())
toml_value = st.recursive(toml_scalar, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(st.sampled_from(["a", "t_s", "low"]), inner, max_size=2)),
    max_leaves=6)


#: Values of the kinds a schema key most often does not take.
wrong_type = st.one_of(st.booleans(), st.text(max_size=4), st.lists(toml_scalar, max_size=2),
                       st.sampled_from([math.nan, math.inf, -math.inf]), st.dates(), toml_int)


def typos(word: str) -> st.SearchStrategy[str]:
    """Near misses of ``word``: a letter dropped or doubled, a unit left off, another case."""
    cands = {word[:i] + word[i + 1:] for i in range(len(word))} | {word + "s", word.upper(), word.split("_")[0],
                                                                    word.replace("_", "-")}
    cands.discard(word)
    return st.sampled_from(sorted(c for c in cands if c))


def valid_for(key: Key) -> st.SearchStrategy[Any]:
    """Values the schema declares valid for ``key`` (kind, range, choices), near the edges often."""
    if key.kind == "bool":
        return st.booleans()
    if key.kind == "str":
        return st.sampled_from(key.choices) if key.choices else st.text(
            st.characters(min_codepoint=0x20, max_codepoint=0x7E, exclude_characters="/"), max_size=8)
    if key.only is not None:
        return st.just(key.only)
    lo = key.minimum if key.minimum is not None else -1e6
    hi = key.maximum if key.maximum is not None else lo + 1e6
    ilo = math.ceil(lo) + (1 if key.above and math.ceil(lo) == lo else 0)
    ints = st.integers(ilo, math.floor(hi)) if ilo <= math.floor(hi) else st.nothing()
    if key.kind == "int":
        return ints
    num = st.one_of(st.floats(lo, hi, exclude_min=key.above), st.sampled_from([hi] if key.above else [lo, hi]), ints)
    if key.kind == "float":
        return num
    if key.kind == "window":
        return st.tuples(num, num).map(sorted)
    # schedule: increasing times from 0
    return st.lists(st.tuples(st.floats(0.1, 100), st.floats(-5, 50)), max_size=3).map(
        lambda steps: [[0.0, 3.0]] + [[sum(s[0] for s in steps[: i + 1]), s[1]] for i, s in enumerate(steps)])


def schema_keys(name: str) -> dict[str, Key]:
    """The keys of a table (for [params], some parameter names)."""
    table = SCHEMA[name]
    if table.any_key is not None:
        return {n: table.any_key for n in ("ES_ANTIWINDUP", "HANDOFF_S", "PLANES_LIM_RAD", "A" * 16)}
    return dict(table.keys)


def valid_table(name: str) -> st.SearchStrategy[dict[str, Any]]:
    """Some keys of a table, each with a value its declaration allows."""
    keys = schema_keys(name)
    return st.lists(st.sampled_from(sorted(keys)), max_size=4, unique=True).flatmap(
        lambda ks: st.fixed_dictionaries({k: valid_for(keys[k]) for k in ks}))


def keep_rules(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` made to keep the rules between keys (schedule needs depth_hold, no follow_cage, repeat after it;
    the [cage] keys of its model only, a jonswap sea with Hs and Tp, a drift that keeps the period >= 1 s)."""
    cage = doc.get("cage")
    if cage is not None:
        model = cage.get("model", "sine")
        for other, keys in CAGE_MODEL_KEYS.items():
            for k in keys if other != model else ():
                cage.pop(k, None)
        if model == "jonswap":
            cage.setdefault("hs_m", 0.5)
            cage.setdefault("tp_s", 12.0)
        duration = doc.get("scenario", {}).get("duration_s", 150.0)
        period, drift = cage.get("period_s", 20.0), cage.get("period_drift_s_per_min", 0.0)
        if drift < 0 and period + drift * duration / 60.0 < 1.0:
            cage.pop("period_drift_s_per_min", None)
    ctl = doc.get("control")
    if ctl is None:
        return doc
    if ctl.get("depth_schedule"):
        ctl["mode"] = "depth_hold"
        ctl["follow_cage"] = False
        if "depth_schedule_repeat_s" in ctl:
            ctl["depth_schedule_repeat_s"] = max(ctl["depth_schedule_repeat_s"], ctl["depth_schedule"][-1][0] + 1.0)
    else:
        ctl.pop("depth_schedule", None)
        ctl.pop("depth_schedule_repeat_s", None)
    return doc


#: The plain tables ([name]); the array of tables [[faults]] has its own property below.
PLAIN_TABLES = sorted(name for name, table in SCHEMA.items() if not table.array)

valid_document = st.lists(st.sampled_from(PLAIN_TABLES), max_size=6, unique=True).flatmap(
    lambda names: st.fixed_dictionaries({n: valid_table(n) for n in names})).map(keep_rules)


@st.composite
def mutated(draw: st.DrawFn, doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` with one change: a key renamed to a near miss, a value of another type, a table renamed, a stray key."""
    doc = {k: dict(v) for k, v in doc.items()}
    how = draw(st.sampled_from(["key typo", "value", "table typo", "stray"]))
    tables = sorted(t for t, c in doc.items() if c)
    if how in ("key typo", "value") and tables:
        t = draw(st.sampled_from(tables))
        k = draw(st.sampled_from(sorted(doc[t])))
        if how == "key typo":
            doc[t][draw(typos(k))] = doc[t].pop(k)
        else:
            doc[t][k] = draw(st.one_of(wrong_type, toml_value))
    elif how == "table typo" and doc:
        t = draw(st.sampled_from(sorted(doc)))
        doc[draw(typos(t))] = doc.pop(t)
    else:
        stray = sorted({k for t in SCHEMA.values() if not t.array for k in t.keys}) + ["x"]
        doc[draw(st.sampled_from(stray))] = draw(toml_value)
    return doc


document = st.one_of(valid_document, valid_document.flatmap(mutated))


def write_doc(doc: dict[str, Any], path: Path) -> None:
    """``doc`` as a TOML file: non-table values first (outside any table), then one [table] each."""
    lines = [f"{json.dumps(k)} = {toml(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for name, content in doc.items():
        if isinstance(content, dict):
            lines.append(f"[{json.dumps(name)}]")
            lines += [f"{json.dumps(k)} = {toml(v)}" for k, v in content.items()]
    path.write_text("\n".join(lines) + "\n")


#: table.key -> how the Scenario shows it
FIELDS = {
    ("scenario", "name"): lambda sc: sc.name, ("scenario", "title"): lambda sc: sc.title,
    ("scenario", "duration_s"): lambda sc: sc.duration_s, ("scenario", "dt_s"): lambda sc: sc.dt_s,
    ("vehicle", "truth"): lambda sc: sc.truth, ("vehicle", "design"): lambda sc: sc.design,
    ("vehicle", "initial_depth_m"): lambda sc: sc.initial_depth_m,
    ("vehicle", "planes_lag_tau"): lambda sc: sc.planes_lag_tau,
    ("vehicle", "heave_force_bias_N"): lambda sc: sc.heave_force_bias_N,
    ("vehicle", "pitch_moment_bias_Nm"): lambda sc: sc.pitch_moment_bias_Nm,
    ("control", "mode"): lambda sc: next(k for k, m in MODES.items() if m is sc.mode),
    ("control", "controller"): lambda sc: sc.controller,
    ("control", "follow_cage"): lambda sc: sc.follow_cage,
    ("control", "depth_schedule"): lambda sc: [list(s) for s in sc.depth_schedule],
    ("control", "depth_schedule_repeat_s"): lambda sc: sc.depth_schedule_repeat_s,
    ("control", "planes_dither_rad"): lambda sc: sc.planes_dither_rad,
    ("control", "planes_dither_hold_s"): lambda sc: sc.planes_dither_hold_s,
    ("sensors", "seed"): lambda sc: sc.seed,
    ("link", "setpoint_latency_s"): lambda sc: sc.setpoint_latency_s,
    ("link", "setpoint_loss"): lambda sc: sc.setpoint_loss, ("link", "seed"): lambda sc: sc.link_seed,
    ("thesis", "figure"): lambda sc: sc.thesis_figure, ("thesis", "reports"): lambda sc: sc.thesis_reports,
}


def shown(sc: Any, table: str, key: str) -> Any:
    """The value the Scenario holds for ``table.key``."""
    if table == "cage":
        model = "jonswap" if isinstance(sc.cage, JonswapCage) else "sine"
        if key == "model":
            return model
        if any(key in keys for other, keys in CAGE_MODEL_KEYS.items() if other != model):
            return SCHEMA["cage"].keys[key].default  # the other model's key: not flown
        return getattr(sc.cage, key)
    if table == "params":
        return sc.params[key]
    if table == "expect":
        return sc.expect[key]
    if table == "sensors" and key != "seed":
        return sc.noise[key]
    return FIELDS[table, key](sc)


def in_schema(key: Key, v: Any) -> bool:
    """Whether ``v`` is what the schema's declaration of ``key`` allows (type, choices, range)."""
    if key.kind == "bool":
        return isinstance(v, bool)
    if key.kind == "str":
        return isinstance(v, str) and (not key.choices or v in key.choices)
    if key.kind == "schedule":
        return isinstance(v, list) and len(v) > 0
    values = v if key.kind == "window" else [v]
    if key.kind == "window" and not (isinstance(v, list) and len(v) == 2 and v[0] <= v[1]):
        return False
    for x in values:
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            return False
        if key.kind == "int" and not isinstance(x, int):
            return False
        if key.only is not None and x != key.only:
            return False
        if key.minimum is not None and (x <= key.minimum if key.above else x < key.minimum):
            return False
        if key.maximum is not None and x > key.maximum:
            return False
    return True


@FAST
@given(doc=valid_document)
def test_every_document_the_schema_allows_loads_with_its_values(tmp_path_factory, doc: dict[str, Any]):
    """Any document of schema tables and keys whose values the schema declares valid (keeping the rules between
    keys): load_scenario returns a Scenario holding exactly the document's values, the schema's defaults elsewhere."""
    path = Path(tmp_path_factory.mktemp("sc")) / "generated.toml"
    write_doc(doc, path)
    check_scenario(load_scenario(path), doc)


@FAST
@given(doc=document)
def test_any_document_is_a_scenario_with_its_values_or_a_domain_error_naming_the_file(tmp_path_factory,
                                                                                     doc: dict[str, Any]):
    """Any TOML document of schema tables and keys, near-miss typos and values of any type: load_scenario returns a
    Scenario whose every field is the document's value (or the schema's default), each value allowed by the schema,
    or raises a CagetrackError naming the file; never another exception."""
    path = Path(tmp_path_factory.mktemp("sc")) / "generated.toml"
    write_doc(doc, path)
    try:
        sc = load_scenario(path)
    except CagetrackError as exc:
        assert str(path) in str(exc)
        event("refused")
        return
    event("loaded")
    check_scenario(sc, doc)


def check_scenario(sc: Any, doc: dict[str, Any]) -> None:
    """``sc`` holds the values of ``doc``, each one the schema allows, and the schema's defaults elsewhere."""
    for table, content in doc.items():
        assert table in SCHEMA and isinstance(content, dict)
        spec = SCHEMA[table]
        for key, value in content.items():
            declared = spec.keys.get(key, spec.any_key)
            assert declared is not None, f"{table}.{key} is not in the schema"
            assert in_schema(declared, value), f"{table}.{key} = {value!r} accepted against the schema"
            assert shown(sc, table, key) == value
    assert sc.faults == ()  # no [[faults]] in these documents
    for table, spec in SCHEMA.items():
        if spec.array:
            continue
        for key, declared in spec.keys.items():
            if key in doc.get(table, {}) or (table, key) == ("scenario", "name"):
                continue
            if table == "expect":
                assert key not in sc.expect
            elif table == "sensors" and key != "seed":
                assert key not in sc.noise
            else:
                assert shown(sc, table, key) == declared.default, f"{table}.{key} is not its default"
    if "name" not in doc.get("scenario", {}):
        assert sc.name == "generated"


@FAST
@given(digits=st.integers(310, 400), key=st.sampled_from([("scenario", "duration_s"), ("cage", "mean_m"),
                                                           ("params", "HANDOFF_S"), ("expect", "handoff_s")]))
@example(digits=400, key=("cage", "mean_m"))
def test_an_integer_beyond_float_range_is_a_domain_error(tmp_path_factory, digits: int, key: tuple[str, str]):
    """An integer too large for a float in any number key is refused with a CagetrackError naming the file."""
    path = Path(tmp_path_factory.mktemp("sc")) / "huge.toml"
    value = "9" * digits
    path.write_text(f"[{key[0]}]\n{key[1]} = {f'[0, {value}]' if key[0] == 'expect' else value}\n")
    with pytest.raises(CagetrackError, match="huge.toml"):
        load_scenario(path)


@FAST
@given(raw=st.binary(min_size=1, max_size=40).filter(lambda b: not _is_utf8(b)))
def test_a_file_that_is_not_utf8_is_a_domain_error(tmp_path_factory, raw: bytes):
    """Any bytes that are not UTF-8 as a scenario file: a CagetrackError naming the file."""
    path = Path(tmp_path_factory.mktemp("sc")) / "binary.toml"
    path.write_bytes(b"[scenario]\ntitle = \"" + raw + b"\"\n")
    with pytest.raises(CagetrackError, match="binary.toml"):
        load_scenario(path)


def _is_utf8(b: bytes) -> bool:
    try:
        b.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


def valid_fault() -> st.SearchStrategy[dict[str, Any]]:
    """One [[faults]] entry the schema and its rules allow: the kind, the keys it takes, values in range."""
    from cagetrack.faults import CHANNELS, FAULT_KINDS, FAULT_LINKS, LINK_KINDS, MAX_LATENCY_S, NEEDS_VALUE

    def entry(kind: str) -> st.SearchStrategy[dict[str, Any]]:
        parts: dict[str, st.SearchStrategy[Any]] = {"kind": st.just(kind)}
        optional: dict[str, st.SearchStrategy[Any]] = {"at_s": st.floats(0, 1e4), "for_s": st.floats(1e-3, 1e4)}
        if kind in LINK_KINDS:
            parts["link"] = st.sampled_from(FAULT_LINKS)
        elif kind != "time_jump":
            optional["channel"] = st.sampled_from(CHANNELS)
        if kind in NEEDS_VALUE:
            parts["value"] = st.floats(0, 1) if kind == "link_loss" else st.floats(0, MAX_LATENCY_S) \
                if kind == "link_latency" else st.floats(-1e3, 1e3)
        return st.fixed_dictionaries(parts, optional=optional)

    return st.sampled_from(FAULT_KINDS).flatmap(entry)


@FAST
@given(entries=st.lists(valid_fault(), max_size=4))
def test_every_fault_list_the_schema_allows_loads_as_declared(tmp_path_factory, entries: list[dict[str, Any]]):
    """Any [[faults]] entries the schema allows load, in order, each Fault holding the entry's values or the
    schema's defaults (at_s 0, for_s none, channel depth_m)."""
    from cagetrack.faults import Fault

    path = Path(tmp_path_factory.mktemp("sc")) / "generated.toml"
    path.write_text("".join("[[faults]]\n" + "".join(f"{k} = {toml(v)}\n" for k, v in e.items()) for e in entries))
    sc = load_scenario(path)
    assert sc.faults == tuple(Fault(e["kind"], e.get("at_s", 0.0), e.get("for_s"), e.get("channel", "depth_m"),
                                    e.get("value"), e.get("link")) for e in entries)
