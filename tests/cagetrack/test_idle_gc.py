"""IdleGc: the collections moved into the loop's idle time still free the garbage; memory stays bounded."""

from __future__ import annotations

import gc
import weakref

import pytest

from cagetrack.node import IdleGc


class _Cycle:
    """A reference cycle (as a frame's parse or a step's result can make): only the collector frees it."""

    def __init__(self) -> None:
        self.me = self
        self.payload = [[k] for k in range(8)]


def _step(refs: list[weakref.ref]) -> None:
    """One 'step' of a loop: a few cycles made and dropped."""
    for _ in range(3):
        refs.append(weakref.ref(_Cycle()))


@pytest.fixture
def idle_gc():
    g = IdleGc()
    thresholds = gc.get_threshold()
    g.start()
    try:
        yield g
    finally:
        g.stop()
    assert gc.get_threshold() == thresholds and gc.get_freeze_count() == 0  # the process is as it was


def test_idle_collections_free_each_steps_cycles_before_any_automatic_collection(idle_gc):
    """With the automatic threshold raised, the cycles of 1,000 steps (fewer allocations than the backstop) are
    all freed by the idle calls, each by the next step's idle at the latest."""
    refs: list[weakref.ref] = []
    for _ in range(1000):
        _step(refs)
        idle_gc.idle()
    alive = [r for r in refs[:-3 * 40] if r() is not None]  # (idle waits for MIN_ALLOCATIONS: a few steps)
    assert alive == []
    assert idle_gc.collections > 0


def test_without_idle_calls_the_backstop_still_frees_the_garbage(idle_gc):
    """A loop that never steps (no idle call) still has its cycles freed, by the raised automatic threshold:
    of 180,000 cycles (about 2 million objects) made, fewer than a backstop's worth of objects is left."""
    refs: list[weakref.ref] = []
    for _ in range(3 * IdleGc.BACKSTOP):
        _step(refs)
    assert idle_gc.collections == 0
    alive = sum(r() is not None for r in refs)
    # (a cycle being built when a collection runs is reachable then: promoted, freed by a later older collection)
    assert alive * 10 < IdleGc.BACKSTOP, alive


def test_memory_of_many_steps_stays_bounded(idle_gc):
    """Over 20,000 steps the objects the collector tracks do not grow: the count after 20,000 steps is within
    what one backstop's worth of garbage can hold of the count after 2,000."""
    refs: list[weakref.ref] = []
    counts = []
    for k in range(20_000):
        _step(refs)
        idle_gc.idle()
        if k in (1999, 19_999):
            counts.append(len(gc.get_objects()))
        if len(refs) > 300:
            del refs[:150]  # (the weak references themselves are this test's, not the loop's)
    assert counts[1] - counts[0] < IdleGc.BACKSTOP


def test_start_freezes_what_start_up_made(idle_gc):
    """After start, the start-up's objects are in the permanent generation: a full collection no longer walks
    them (the 30 ms a full collection of this process's modules took)."""
    assert gc.get_freeze_count() > 1000
