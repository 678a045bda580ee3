"""The Monte Carlo's draws: one generator per (seed, key), run i its i-th value; a run alone is its batch's row."""

from __future__ import annotations

import itertools
import zlib

import numpy as np
import pytest
from scipy import stats

from cagetrack.app import montecarlo as mc

RUNS = 20_000


@pytest.fixture(scope="module")
def table() -> mc.SeaStateTable:
    return mc.load_table()


@pytest.fixture(scope="module")
def many(table: mc.SeaStateTable) -> list[dict]:
    return mc.draw_missions(table, 5, 0, RUNS)


def _uniform_keys(table: mc.SeaStateTable) -> dict[str, tuple[float, float]]:
    """Every key drawn from a uniform range, with its range (a cage model's own keys are in its runs only)."""
    keys = {f"{t}.{k}": d.values for t, ks in table.dists.items() for k, d in ks.items()
            if d.kind == "uniform" and f"{t}.{k}" not in mc._PER_TABLE}
    scale = table.dists["vehicle"]["coefficient_scale"].values
    keys.update({f"truth.{n}": scale for n in table.scaled})
    return keys


def test_a_run_drawn_alone_is_its_row_of_any_batch(table: mc.SeaStateTable) -> None:
    """``draw_mission(i)`` equals row i of batches drawn from any first run, near run 0 and a million runs on,
    and splitting a batch in two changes no run."""
    for first, end in ((0, 60), (37, 41), (999_990, 1_000_010), (123_456, 123_470)):
        rows = mc.draw_missions(table, 9, first, end)
        assert [mc.draw_mission(table, 9, i) for i in range(first, end)] == rows
    whole = mc.draw_missions(table, 9, 0, 100)
    assert mc.draw_missions(table, 9, 0, 37) + mc.draw_missions(table, 9, 37, 100) == whole
    assert mc.draw_mission(table, 9, 50) != mc.draw_mission(table, 9, 51)


def test_a_keys_values_are_its_generators_successive_doubles(table: mc.SeaStateTable, many: list[dict]) -> None:
    """Over the runs, a uniform key is low + (high - low) u with u numpy's PCG64 doubles in sequence, the
    generator seeded by SeedSequence(seed, spawn_key=(crc32(key),)); a drawn seed is int(u 2^31)."""
    for key, (lo, hi) in (("vehicle.heave_force_bias_N", (-30.0, 30.0)), ("sensors.noise_scale", (0.0, 1.0))):
        ss = np.random.SeedSequence(entropy=5, spawn_key=(zlib.crc32(key.encode()),))
        u = np.random.Generator(np.random.PCG64(ss)).random(RUNS)
        np.testing.assert_array_equal([d[key] for d in many], lo + (hi - lo) * u)
    ss = np.random.SeedSequence(entropy=5, spawn_key=(zlib.crc32(b"sensors.seed"),))
    u = np.random.Generator(np.random.PCG64(ss)).random(RUNS)
    assert [d["sensors.seed"] for d in many] == [int(v * 2**31) for v in u]


def test_keys_runs_and_seeds_are_uncorrelated(table: mc.SeaStateTable, many: list[dict]) -> None:
    """Between any two keys, between a run and the next, and between seeds 5 and 6, the draws' correlation is
    within noise (|r| < 0.04 over 20,000 runs, where chance gives about 0.007 a pair)."""
    keys = [k for k in _uniform_keys(table) if all(k in d for d in many)]  # the keys every run has
    cols = {k: np.array([d[k] for d in many]) for k in keys}
    assert len(cols) >= 15
    worst = max(abs(np.corrcoef(cols[a], cols[b])[0, 1]) for a, b in itertools.combinations(cols, 2))
    assert worst < 0.04
    assert max(abs(np.corrcoef(c[:-1], c[1:])[0, 1]) for c in cols.values()) < 0.04
    other = mc.draw_missions(table, 6, 0, RUNS)
    assert max(abs(np.corrcoef(c, [d[k] for d in other])[0, 1]) for k, c in cols.items()) < 0.04


def test_draws_are_uniform_on_their_ranges(table: mc.SeaStateTable, many: list[dict]) -> None:
    """Each uniform key passes a Kolmogorov-Smirnov test on its range (p > 1e-4, fixed seed), the cage model
    is a fair choice, and the drawn seeds are uniform and almost never repeat."""
    for key, (lo, hi) in _uniform_keys(table).items():
        values = np.array([d[key] for d in many if key in d])
        assert values.size > RUNS // 3, key
        assert values.min() >= lo and values.max() < hi, key
        assert stats.kstest(values, "uniform", args=(lo, hi - lo)).pvalue > 1e-4, key
    sine = sum(d["cage.model"] == "sine" for d in many) / RUNS
    assert abs(sine - 0.5) < 0.02
    seeds = np.array([d["sensors.seed"] for d in many])
    assert stats.kstest(seeds / 2**31, "uniform").pvalue > 1e-4
    assert len(set(seeds.tolist())) >= RUNS - 2


def test_a_choice_of_three_takes_each_value_a_third_of_the_time(table: mc.SeaStateTable) -> None:
    """A choice is values[int(u n)]: each of three values about a third of 30,000 uniform doubles, never out of
    the list (u up to the largest double below 1)."""
    dist = mc.Dist("choice", ("a", "b", "c"))
    u = np.random.default_rng(3).random(30_000)
    got = dist.values_at(np.append(u, np.nextafter(1.0, 0.0)))
    assert got[-1] == "c"
    shares = [got.count(v) / len(got) for v in ("a", "b", "c")]
    assert all(abs(s - 1 / 3) < 0.015 for s in shares)
