"""Link impairment: the ``link_*`` faults applied to the datagrams of one :class:`cagetrack.link.Link`.

Set as ``link.impair``; the link hands it every datagram it sends and every one it receives
(both directions at this end), with the function that passes the datagram on. Which faults
act is asked of the schedule clock (``clock()``, seconds: the sim time at the sim bridge,
the vehicle time at the ground station). Per datagram, the active faults apply in this order:

- ``link_cut``: dropped;
- ``link_loss``: dropped with probability ``value`` (seeded, so runs repeat);
- ``link_duplicate``: passed on twice;
- ``link_reorder``: every other datagram is held until the next one has passed (adjacent
  pairs swapped), at most :data:`cagetrack.faults.REORDER_HOLD_S` of the clock;
- ``link_latency``: held for ``value`` s of the clock (the sum of active latencies).

Held datagrams leave in :meth:`Impairment.poll`, which the node's loop calls; when a cut
starts, nothing already held is dropped (it was on the wire).
"""

from __future__ import annotations

import heapq
import itertools
import threading
from collections.abc import Callable, Iterable

import numpy as np

from cagetrack.faults import REORDER_HOLD_S, Fault

Forward = Callable[[bytes], object]


class Impairment:
    """The link faults of one link (see the module docstring).

    Parameters
    ----------
    faults : iterable of Fault
        Link faults for this link (others are ignored by the caller's choice: pass only this link's).
    clock : callable returning float
        The schedule clock (s).
    seed : int
        Seeds the loss draws.
    """

    def __init__(self, faults: Iterable[Fault], clock: Callable[[], float], seed: int = 0) -> None:
        self.faults: list[Fault] = [f for f in faults if f.is_link]
        self.clock = clock
        self.rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._held: list[tuple[float, int, Forward, bytes]] = []  # heap of (release time, order, forward, data)
        self._order = itertools.count()
        self._reorder_waiting: dict[Forward, tuple[int, bytes]] = {}  # per direction: the datagram held for the next
        self.dropped = 0
        self.duplicated = 0
        self.delayed = 0

    def add(self, fault: Fault) -> None:
        """A fault more (a live injection)."""
        with self._lock:
            self.faults.append(fault)

    def clear(self) -> None:
        """End every fault now (held datagrams still leave on time)."""
        with self._lock:
            self.faults.clear()

    def outgoing(self, data: bytes, forward: Forward) -> None:
        """A datagram this end sends; ``forward`` puts it on the wire."""
        self._apply(data, forward)

    def incoming(self, data: bytes, forward: Forward) -> int:
        """A datagram this end received; ``forward`` parses and queues it (returns its good frames)."""
        return self._apply(data, forward)

    def _apply(self, data: bytes, forward: Forward) -> int:
        now = self.clock()
        out: list[tuple[float, bytes]] = []  # (delay, data) to pass on
        with self._lock:
            active = [f for f in self.faults if f.active(now)]
            kinds = {f.kind for f in active}
            if "link_cut" in kinds:
                self.dropped += 1
                return 0
            for f in active:
                if f.kind == "link_loss" and self.rng.random() < (f.value or 0.0):
                    self.dropped += 1
                    return 0
            copies = 2 if "link_duplicate" in kinds else 1
            self.duplicated += copies - 1
            delay = sum(f.value or 0.0 for f in active if f.kind == "link_latency")
            batch = [data] * copies
            if "link_reorder" in kinds:
                waiting = self._reorder_waiting.pop(forward, None)
                if waiting is None:
                    # hold this one for the next; released by poll() if none comes
                    order = next(self._order)
                    self._reorder_waiting[forward] = (order, data)
                    heapq.heappush(self._held, (now + delay + REORDER_HOLD_S, order, forward, data))
                    batch = batch[1:]
                else:
                    self._cancel(waiting[0])
                    batch = [*batch, waiting[1]]
            elif forward in self._reorder_waiting:
                # the reorder ended with one datagram held: it follows this one, completing the swap
                order, held = self._reorder_waiting.pop(forward)
                self._cancel(order)
                batch = [*batch, held]
            if delay > 0:
                for d in batch:
                    heapq.heappush(self._held, (now + delay, next(self._order), forward, d))
                    self.delayed += 1
            else:
                out = [(0.0, d) for d in batch]
        good = 0
        for _, d in out:
            n = forward(d)
            good += n if isinstance(n, int) else 0
        return good

    def _cancel(self, order: int) -> None:
        self._held = [h for h in self._held if h[1] != order]
        heapq.heapify(self._held)

    def poll(self) -> int:
        """Pass on the held datagrams whose time has come; how many."""
        now = self.clock()
        due: list[tuple[Forward, bytes]] = []
        with self._lock:
            while self._held and self._held[0][0] <= now + 1e-9:
                _, order, forward, data = heapq.heappop(self._held)
                w = self._reorder_waiting.get(forward)
                if w is not None and w[0] == order:
                    del self._reorder_waiting[forward]
                due.append((forward, data))
        for forward, data in due:
            forward(data)
        return len(due)

    @property
    def held(self) -> int:
        """Datagrams waiting to leave."""
        with self._lock:
            return len(self._held)
