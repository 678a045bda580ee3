"""Scenario files are checked against one declared schema: typos, wrong types, bad ranges and dt_s refused."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from cagetrack.cage import CageMotion
from cagetrack.errors import CagetrackError, NonFiniteInputError, OutOfRangeError
from cagetrack.modes import Mode
from cagetrack.scenario import (
    CONTROL_DT_S,
    EXPECT_CRITERIA,
    SCHEMA,
    Scenario,
    list_scenarios,
    load_scenario,
    render_schema_docs,
    schema_markdown,
)

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs" / "scenarios.md"


def refused(tmp_path: Path, text: str, error: type[Exception] = CagetrackError) -> str:
    """Load ``text`` as a scenario file; it must be refused with ``error``, naming the file. The message."""
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(error) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    return message


def loads(tmp_path: Path, text: str) -> Scenario:
    path = tmp_path / "good.toml"
    path.write_text(text)
    return load_scenario(path)


@pytest.mark.parametrize("text, key, nearest", [
    ("[scenario]\nduratoin_s = 10.0\n", "scenario.duratoin_s", "scenario.duration_s"),
    ("[vehicle]\nintial_depth_m = 1.0\n", "vehicle.intial_depth_m", "vehicle.initial_depth_m"),
    ('[control]\nmdoe = "depth_hold"\n', "control.mdoe", "control.mode"),
    ("[control]\nfollow_cgae = true\n", "control.follow_cgae", "control.follow_cage"),
    ("[cage]\nperiod = 8.0\n", "cage.period", "cage.period_s"),
    ("[cage]\namplitude = 1.0\n", "cage.amplitude", "cage.amplitude_m"),
    ("[sensors]\npitch_rate = 0.02\n", "sensors.pitch_rate", "sensors.pitch_rate_rad_s"),
])
def test_unknown_key_is_refused_naming_the_file_the_key_and_the_nearest_valid_key(tmp_path, text, key, nearest):
    """A misspelt key (duratoin_s, intial_depth_m, mdoe, a [cage] key) is refused with the key it resembles."""
    message = refused(tmp_path, text)
    assert f"unknown key {key}; did you mean {nearest}?" in message


def test_key_in_the_wrong_table_is_refused_naming_its_table(tmp_path):
    """`mode` under [scenario] is refused and the message points to control.mode."""
    message = refused(tmp_path, '[scenario]\nmode = "depth_hold"\n')
    assert "unknown key scenario.mode; did you mean control.mode (in [control])?" in message


def test_unknown_expect_key_is_refused_at_load_naming_the_nearest_criterion(tmp_path):
    """A typo in [expect] is refused when the file is read instead of dropping the pass criterion."""
    message = refused(tmp_path, "[expect]\npeak_last_40_max_m = 0.01\n")
    assert "unknown key expect.peak_last_40_max_m; did you mean expect.peak_last40_max_m?" in message


def test_unknown_table_is_refused_naming_the_nearest_table(tmp_path):
    """A misspelt table header is refused with the table it resembles and the list of tables."""
    message = refused(tmp_path, '[sceanrio]\nname = "x"\n')
    assert "unknown table [sceanrio]; did you mean [scenario]?" in message
    assert "tables: scenario, vehicle, cage, control, params, sensors, link, thesis, expect" in message


def test_key_outside_any_table_is_refused_naming_its_table(tmp_path):
    """A key written before any header is refused, naming the table it belongs in."""
    assert "it belongs in [scenario]" in refused(tmp_path, "duration_s = 60.0\n")


@pytest.mark.parametrize("text, message", [
    ('[control]\nfollow_cage = "no"\n', 'control.follow_cage = "no" must be true or false, not a string'),
    ("[control]\nfollow_cage = 0\n", "control.follow_cage = 0 must be true or false, not an integer"),
    ("[scenario]\nduration_s = true\n", "scenario.duration_s = true must be a number, not a boolean"),
    ('[scenario]\nduration_s = "150"\n', 'scenario.duration_s = "150" must be a number, not a string'),
    ('[cage]\nperiod_s = "20 s"\n', 'cage.period_s = "20 s" must be a number, not a string'),
    ("[params]\nES_ANTIWINDUP = false\n", "params.ES_ANTIWINDUP = false must be a number, not a boolean"),
    ('[params]\nHANDOFF_S = "40"\n', 'params.HANDOFF_S = "40" must be a number, not a string'),
    ("[sensors]\nseed = 1.5\n", "sensors.seed = 1.5 must be an integer, not a number"),
    ('[vehicle]\ntruth = 3\n', "vehicle.truth = 3 must be a string (in quotes), not an integer"),
    ("[expect]\nhandoff_s = 40.0\n", "expect.handoff_s = 40.0 must be [low, high] (s), not a number"),
    ('[expect]\npeak_last40_max_m = "small"\n', 'expect.peak_last40_max_m = "small" must be a number'),
    ("[cage]\nmean_m = [3.0]\n", "cage.mean_m = [3.0] must be a number, not an array"),
])
def test_wrong_type_is_refused_with_the_key_and_what_it_was_given(tmp_path, text, message):
    """A string or a boolean where a number belongs (and the like) is refused, not coerced."""
    assert message in refused(tmp_path, text)


def test_an_integer_is_a_number(tmp_path):
    """duration_s = 60 (an integer) is accepted as 60 s."""
    sc = loads(tmp_path, "[scenario]\nduration_s = 60\n[cage]\nperiod_s = 20\n")
    assert sc.duration_s == 60.0 and isinstance(sc.duration_s, float)
    assert sc.steps == 480


def test_non_finite_number_is_refused(tmp_path):
    """NaN and infinity are refused as numbers that are not finite."""
    assert "cage.period_s = nan must be finite" in refused(tmp_path, "[cage]\nperiod_s = nan\n", NonFiniteInputError)
    refused(tmp_path, "[params]\nHANDOFF_S = inf\n", NonFiniteInputError)
    refused(tmp_path, "[control]\nmode = \"depth_hold\"\ndepth_schedule = [[0, nan]]\n", NonFiniteInputError)


def test_unknown_mode_is_refused_with_the_modes_and_the_nearest(tmp_path):
    """control.mode = "depth-hold" is refused, listing the modes and suggesting depth_hold."""
    message = refused(tmp_path, '[control]\nmode = "depth-hold"\n')
    assert 'control.mode = "depth-hold" is not one of mission, cage_tracking, depth_hold; did you mean "depth_hold"?' \
        in message


@pytest.mark.parametrize("text, message", [
    ("[scenario]\nduration_s = 0\n", "scenario.duration_s = 0 s must be > 0 s"),
    ("[vehicle]\nplanes_lag_tau = 2.0\n", "vehicle.planes_lag_tau = 2 must be in (0, 1]"),
    ("[vehicle]\ninitial_depth_m = -1.0\n", "vehicle.initial_depth_m = -1 m must be >= 0 m"),
    ("[cage]\namplitude_m = -0.5\n", "cage.amplitude_m = -0.5 m must be >= 0 m"),
    ('[control]\nmode = "depth_hold"\nplanes_dither_rad = 0.9\n', "control.planes_dither_rad = 0.9 rad must be in"),
    ("[sensors]\ndepth_m = -0.1\n", "sensors.depth_m = -0.1 m must be >= 0 m"),
    ("[expect]\nsaturated_share_max = 2\n", "expect.saturated_share_max = 2 must be in [0, 1]"),
])
def test_value_out_of_range_is_refused_with_the_allowed_range(tmp_path, text, message):
    """A value outside the schema's range is an OutOfRangeError stating the range."""
    assert message in refused(tmp_path, text, OutOfRangeError)


@pytest.mark.parametrize("dt_s", ["0.1", "0.25", "1"])
def test_dt_other_than_the_controllers_step_is_refused_with_the_reason(tmp_path, dt_s):
    """dt_s = 0.1 would fly a 16 s internal model: refused, naming the value and the 8 Hz controllers and link."""
    message = refused(tmp_path, f"[scenario]\ndt_s = {dt_s}\n", OutOfRangeError)
    assert f"scenario.dt_s = {float(dt_s):g} s is refused (only 0.125 s flies)" in message
    assert "controllers are discretised at 0.125 s" in message and "8 Hz" in message


def test_dt_of_the_controllers_step_may_be_stated(tmp_path):
    """A file may state dt_s = 0.125."""
    assert loads(tmp_path, "[scenario]\ndt_s = 0.125\n").dt_s == CONTROL_DT_S == 0.125


@pytest.mark.parametrize("control, message", [
    ('mode = "mission"\ndepth_schedule = [[0, 4.0]]', 'control.depth_schedule needs control.mode = "depth_hold"'),
    ('mode = "depth_hold"\nfollow_cage = true\ndepth_schedule = [[0, 4.0]]', "exclude each other"),
    ('mode = "depth_hold"\ndepth_schedule_repeat_s = 10.0', "depth_schedule_repeat_s needs a control.depth_schedule"),
    ('mode = "depth_hold"\ndepth_schedule = [[0, 4.0], [5, 9.0]]\ndepth_schedule_repeat_s = 5.0',
     "must be after the schedule's last time (5 s)"),
    ('mode = "depth_hold"\ndepth_schedule = [[1, 4.0]]', "control.depth_schedule must start at t = 0"),
    ('mode = "depth_hold"\ndepth_schedule = [[0, 4.0], [0, 5.0]]', "control.depth_schedule times must increase"),
    ('mode = "depth_hold"\ndepth_schedule = [[0, true]]',
     "control.depth_schedule entry [0, true] is not [t_s, depth_m]"),
    ('mode = "depth_hold"\ndepth_schedule = []', "control.depth_schedule must be a non-empty list"),
])
def test_rules_between_keys_still_hold(tmp_path, control, message):
    """The schedule's own rules and its rules with mode, follow_cage and the repeat period are kept."""
    assert message in refused(tmp_path, f"[control]\n{control}\n")


def test_every_problem_of_a_file_is_reported_at_once(tmp_path):
    """Three mistakes in one file give one error listing all three."""
    message = refused(tmp_path, '[scenario]\nduratoin_s = 10.0\n[control]\nmode = "x"\nfollow_cage = "no"\n')
    assert "3 problems" in message
    assert "scenario.duratoin_s" in message and "control.mode" in message and "control.follow_cage" in message


def test_unknown_parameter_name_passes_the_load_and_the_vehicle_refuses_it_with_the_known_names(tmp_path):
    """The shared layer cannot know the vehicle's names: the vehicle's table refuses a typo, naming the nearest."""
    from vehicle_agent.params import default_params

    sc = loads(tmp_path, "[params]\nES_ANTIWINDUPP = 0\n")
    with pytest.raises(CagetrackError, match=r"unknown parameter 'ES_ANTIWINDUPP'; did you mean ES_ANTIWINDUP\? "
                                             r"\(known: ES_POLE_SET, .*HANDOFF_S"):
        default_params(**sc.params)


def test_parameter_name_longer_than_mavlink_param_id_is_refused(tmp_path):
    """A [params] name over 16 characters cannot be a vehicle parameter."""
    assert "params.A_NAME_OF_17_CHRS: a parameter name has 1 to 16 characters" in refused(
        tmp_path, "[params]\nA_NAME_OF_17_CHRS = 1\n")


def test_values_are_read_as_the_file_states_them(tmp_path):
    """Every table's values reach the Scenario's fields (and coefficient paths resolve beside the file)."""
    sc = loads(tmp_path, '[scenario]\nname = "n"\ntitle = "t"\nduration_s = 30.0\n'
                         '[vehicle]\ninitial_depth_m = 4.0\nplanes_lag_tau = 0.5\n'
                         '[cage]\nmean_m = 5.0\namplitude_m = 1.0\nperiod_s = 8.0\nphase_rad = 0.5\n'
                         '[control]\nmode = "depth_hold"\ndepth_schedule = [[0, 4.0], [10, 6]]\n'
                         'depth_schedule_repeat_s = 20\nplanes_dither_rad = 0.2\nplanes_dither_hold_s = 2\n'
                         '[params]\nHANDOFF_S = 30\n[sensors]\npitch_rad = 0.04\nseed = 3\n'
                         '[thesis]\nfigure = "F"\nreports = "R"\n[expect]\nsettle_max_s = 100\n')
    assert (sc.name, sc.title, sc.duration_s, sc.initial_depth_m, sc.planes_lag_tau) == ("n", "t", 30.0, 4.0, 0.5)
    assert sc.cage == CageMotion(5.0, 1.0, 8.0, 0.5)
    assert sc.mode is Mode.DEPTH_HOLD and sc.depth_schedule == [(0.0, 4.0), (10.0, 6.0)]
    assert (sc.depth_schedule_repeat_s, sc.planes_dither_rad, sc.planes_dither_hold_s) == (20.0, 0.2, 2.0)
    assert sc.params == {"HANDOFF_S": 30} and sc.noise == {"pitch_rad": 0.04} and sc.seed == 3
    assert (sc.thesis_figure, sc.thesis_reports, sc.expect) == ("F", "R", {"settle_max_s": 100})


def test_empty_file_is_the_defaults(tmp_path):
    """An empty file loads as every schema default, named after the file."""
    sc = loads(tmp_path, "")
    assert sc.name == "good" and sc == Scenario("good", sc.path)


def test_schema_defaults_are_the_scenario_defaults():
    """Each key's declared default equals the Scenario (or CageMotion) field it fills."""
    fields = {f.name: f for f in dataclasses.fields(Scenario)}

    def default(name):
        f = fields[name]
        return f.default_factory() if f.default is dataclasses.MISSING else f.default

    mapping = {("scenario", "title"): "title", ("scenario", "duration_s"): "duration_s", ("scenario", "dt_s"): "dt_s",
               ("vehicle", "truth"): "truth", ("vehicle", "design"): "design",
               ("vehicle", "initial_depth_m"): "initial_depth_m", ("vehicle", "planes_lag_tau"): "planes_lag_tau",
               ("vehicle", "heave_force_bias_N"): "heave_force_bias_N",
               ("vehicle", "pitch_moment_bias_Nm"): "pitch_moment_bias_Nm",
               ("control", "follow_cage"): "follow_cage", ("control", "depth_schedule"): "depth_schedule",
               ("control", "depth_schedule_repeat_s"): "depth_schedule_repeat_s",
               ("control", "planes_dither_rad"): "planes_dither_rad",
               ("control", "planes_dither_hold_s"): "planes_dither_hold_s", ("sensors", "seed"): "seed",
               ("link", "setpoint_latency_s"): "setpoint_latency_s", ("link", "setpoint_loss"): "setpoint_loss",
               ("link", "seed"): "link_seed",
               ("thesis", "figure"): "thesis_figure", ("thesis", "reports"): "thesis_reports"}
    for (table, key), name in mapping.items():
        assert SCHEMA[table].keys[key].default == default(name), f"{table}.{key}"
    assert Mode[SCHEMA["control"].keys["mode"].default.upper()] is default("mode")
    from cagetrack.cage import JonswapCage
    from cagetrack.scenario import CAGE_MODEL_KEYS

    cage = SCHEMA["cage"].keys
    sine = {k for k in cage if k not in CAGE_MODEL_KEYS["jonswap"] and k != "model"}
    assert {k: cage[k].default for k in sine} == dataclasses.asdict(CageMotion())
    jonswap = {f.name: f.default for f in dataclasses.fields(JonswapCage)}
    assert {k: cage[k].default for k in CAGE_MODEL_KEYS["jonswap"] if cage[k].default is not None} == {
        k: v for k, v in jonswap.items() if k in ("gamma", "seed", "harmonics")}


def test_sensor_keys_are_the_simulators_channels():
    """[sensors] declares exactly the noise channels the sensor model has (plus the seed)."""
    from sim_bridge.sensors import APPENDIX_A_NOISE

    assert set(SCHEMA["sensors"].keys) - {"seed"} == set(APPENDIX_A_NOISE)


def test_the_judge_uses_the_one_list_of_criteria():
    """The [expect] keys the loader accepts are the judge's criteria, and each names a tracking metric."""
    from cagetrack.metrics import TrackingMetrics
    from gcs.station.judge import CRITERIA

    assert CRITERIA is EXPECT_CRITERIA
    assert set(SCHEMA["expect"].keys) == set(EXPECT_CRITERIA)
    for c in EXPECT_CRITERIA.values():
        assert hasattr(TrackingMetrics, c.metric) or c.metric in TrackingMetrics.__dataclass_fields__


def bundled() -> list[Path]:
    return [*list_scenarios(), *sorted((REPO / "docker" / "scenarios").glob("*.toml"))]


def test_there_are_bundled_scenarios():
    """The bundled scenario lists are found (so the next test checks something)."""
    names = {p.stem for p in bundled()}
    assert {"sea-trial", "fig10", "ident-excitation", "must-fail-cage-period"} <= names and len(names) >= 16


@pytest.mark.parametrize("path", bundled(), ids=lambda p: p.stem)
def test_every_bundled_scenario_loads(path):
    """Each scenario shipped (scenarios/, docker/scenarios/) passes the schema."""
    sc = load_scenario(path)
    assert sc.dt_s == CONTROL_DT_S and sc.name


def test_docs_key_table_is_the_generated_one():
    """docs/scenarios.md holds exactly schema_markdown()'s tables (regenerate with render_schema_docs)."""
    text = DOCS.read_text()
    assert render_schema_docs(text) == text, "docs/scenarios.md is stale: see its 'Regenerate' command"
    assert schema_markdown() in text


def test_docs_table_covers_every_key():
    """The generated tables have one row per declared key and a section per table."""
    md = schema_markdown()
    for table_name, table in SCHEMA.items():
        assert f"### [{table_name}]" in md
        for key in table.keys:
            assert re.search(rf"^\| `{re.escape(key)}` \|", md, re.M), f"{table_name}.{key}"


# --- [[faults]] ------------------------------------------------------------------------------

def test_faults_load_as_declared(tmp_path):
    """[[faults]] entries load in order, with their defaults (channel depth_m, at_s 0, for_s to the end)."""
    from cagetrack.faults import Fault

    sc = loads(tmp_path, '[[faults]]\nkind = "sensor_bias"\nat_s = 60\nfor_s = 10.0\nvalue = 0.5\n'
               '[[faults]]\nkind = "link_loss"\nlink = "ground"\nvalue = 0.25\n[[faults]]\nkind = "sensor_frozen"\n')
    assert sc.faults == (Fault("sensor_bias", 60.0, 10.0, "depth_m", 0.5, None),
                         Fault("link_loss", 0.0, None, "depth_m", 0.25, "ground"),
                         Fault("sensor_frozen", 0.0, None, "depth_m", None, None))
    assert loads(tmp_path, "").faults == ()


@pytest.mark.parametrize("entry, message", [
    ('kind = "sensor_biass"', 'faults[0].kind = "sensor_biass" is not one of'),
    ('kind = "sensor_biass"', 'did you mean "sensor_bias"?'),
    ('kind = "sensor_nan"\nchanel = "depth_m"', "faults[0]: unknown key faults.chanel; did you mean faults.channel?"),
    ('kind = "sensor_nan"\nchannel = "depth"', 'faults[0].channel = "depth" is not one of depth_m'),
    ('kind = "link_cut"\nlink = "radio"', 'faults[0].link = "radio" is not one of hil, cage, ground'),
    ('kind = "sensor_bias"\nvalue = "0.5"', 'faults[0].value = "0.5" must be a number, not a string'),
    ('kind = "sensor_bias"\nvalue = true', "must be a number, not a boolean"),
    ('kind = "sensor_nan"\nat_s = -1.0', "faults[0].at_s = -1 s must be >= 0 s"),
    ('kind = "sensor_nan"\nfor_s = 0.0', "faults[0].for_s = 0 s must be > 0 s"),
    ('kind = "sensor_bias"\nvalue = nan', "faults[0].value = nan must be finite"),
    ("at_s = 1.0", "faults[0].kind is required"),
    ('kind = "sensor_bias"', "faults[0]: sensor_bias needs a value"),
    ('kind = "time_jump"', "faults[0]: time_jump needs a value"),
    ('kind = "sensor_frozen"\nvalue = 1.0', "faults[0]: sensor_frozen takes no value (given 1.0)"),
    ('kind = "link_cut"', "faults[0]: link_cut needs a link (hil, cage, ground)"),
    ('kind = "link_cut"\nlink = "hil"\nchannel = "depth_m"', "link_cut acts on a link, it takes no channel"),
    ('kind = "sensor_dropout"\nlink = "hil"', "sensor_dropout acts on the sensors, it takes no link"),
    ('kind = "time_jump"\nvalue = 5.0\nchannel = "pitch_rad"', "time_jump shifts the whole step"),
    ('kind = "link_loss"\nlink = "hil"\nvalue = 1.5', "faults[0].value = 1.5: a loss share must be in [0, 1]"),
    ('kind = "link_latency"\nlink = "hil"\nvalue = -0.1', "a latency must be >= 0 s"),
    ('kind = "link_latency"\nlink = "hil"\nvalue = 1e9', "a latency must be <= 60 s"),
])
def test_bad_fault_entries_are_refused_with_the_reason(tmp_path, entry, message):
    """A [[faults]] entry with an unknown kind or key, a wrong type, a bad range or a missing or misplaced
    key is refused, naming the entry and the reason."""
    assert message in refused(tmp_path, f"[[faults]]\n{entry}\n")


def test_faults_as_a_plain_table_is_refused(tmp_path):
    """[faults] (one table, not [[faults]]) is refused saying an array of tables is needed."""
    assert "faults must be an array of tables, one [[faults]] per entry" in refused(
        tmp_path, '[faults]\nkind = "sensor_nan"\n')


def test_the_second_bad_entry_is_named_by_its_index(tmp_path):
    """Problems in a later entry name that entry's index."""
    assert "faults[1].kind" in refused(tmp_path, '[[faults]]\nkind = "sensor_nan"\n[[faults]]\nkind = "x"\n')


def test_cage_models_load(tmp_path):
    """[cage] model = "sine" (the default, with a drift) and "jonswap" load into the cage models the sim flies."""
    from cagetrack.cage import JonswapCage

    assert loads(tmp_path, "[cage]\nperiod_drift_s_per_min = 0.5\n").cage == CageMotion(3.0, 0.5, 20.0, 0.0, 0.5)
    sc = loads(tmp_path, '[cage]\nmodel = "jonswap"\nmean_m = 4.0\nhs_m = 0.5\ntp_s = 12\nseed = 3\n')
    assert sc.cage == JonswapCage(4.0, 0.5, 12.0, 3.3, 3, 200)


@pytest.mark.parametrize("text, reason", [
    ('[cage]\nmodel = "jonswp"\n', 'cage.model = "jonswp" is not one of sine, jonswap; did you mean "jonswap"?'),
    ('[cage]\nmodel = "jonswap"\nhs_m = 0.5\n', 'cage.model = "jonswap" needs cage.tp_s'),
    ('[cage]\nmodel = "jonswap"\nhs_m = 0.5\ntp_s = 12.0\nperiod_s = 12.0\n',
     'cage.period_s belongs to cage.model = "sine", not "jonswap"'),
    ('[cage]\nhs_m = 0.5\n', 'cage.hs_m belongs to cage.model = "jonswap", not "sine"'),
    ('[cage]\nmodel = "jonswap"\nhs_m = 0.5\ntp_s = 12.0\ngamma = 0.5\n', "cage.gamma = 0.5 must be in [1, 7]"),
    ('[cage]\nmodel = "jonswap"\nhs_m = 0.5\ntp_s = 1.0\n', "cage.tp_s = 1 s must be in [2, 60] s"),
    ('[cage]\nmodel = "jonswap"\nhs_m = "0.5"\ntp_s = 12.0\n', 'cage.hs_m = "0.5" must be a number, not a string'),
    ('[cage]\nmodel = "jonswap"\nhs_m = 0.5\ntp_s = 12.0\nseed = 1.5\n', "cage.seed = 1.5 must be an integer"),
    ("[scenario]\nduration_s = 150\n[cage]\nperiod_s = 10.0\nperiod_drift_s_per_min = -4.0\n",
     "takes the period from 10 s to 0 s in 150 s; it must stay >= 1 s"),
])
def test_cage_model_keys_refused_with_the_reason(tmp_path, text, reason):
    """A wrong model, a key of the other model, a missing Hs/Tp, a bad kind or range, a drift to no period: refused."""
    assert reason in refused(tmp_path, text)


def test_trace_cage_column_is_the_models_true_depth(tmp_path):
    """The in-process trace's cage_m is the true cage depth of a jonswap and a drifting sine cage, step by step."""
    import numpy as np

    from cagetrack.app.simulate import run_scenario

    for cage in ('model = "jonswap"\nhs_m = 0.6\ntp_s = 12\nseed = 9', "period_s = 12\nperiod_drift_s_per_min = 3"):
        sc = loads(tmp_path, f'[scenario]\nduration_s = 20\n[control]\nmode = "cage_tracking"\n[cage]\n{cage}\n')
        tr = run_scenario(sc)
        np.testing.assert_array_equal(tr.cage_m, [sc.cage.depth_m(t) for t in tr.t_s])
        np.testing.assert_array_equal(tr.error_m, tr.depth_m - tr.cage_m)
