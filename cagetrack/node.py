"""What every process loop shares: stop flag on SIGINT/SIGTERM, logging, periodic timers, garbage collection and
scheduling for the real-time loops."""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import threading
import time

from cagetrack.errors import CagetrackError


class StopFlag:
    """Set by SIGINT/SIGTERM (or by code); loops poll it between frames."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.reason = ""

    def install(self) -> None:
        """Catch SIGINT and SIGTERM (main thread only)."""
        def handler(signum: int, _frame: object) -> None:
            self.set(signal.Signals(signum).name)
        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def set(self, reason: str) -> None:
        """Ask the loop to stop."""
        if not self.event.is_set():
            self.reason = reason
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()


class Every:
    """A wall-clock timer: ``due()`` is true once per period."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.next = 0.0

    def due(self, now: float | None = None) -> bool:
        """Whether the period has elapsed (and restart it)."""
        now = time.monotonic() if now is None else now
        if now >= self.next:
            self.next = now + self.period_s
            return True
        return False


def setup_logging(name: str, verbose: bool = False) -> logging.Logger:
    """Log lines to stderr as ``[name] LEVEL message``."""
    logging.basicConfig(stream=sys.stderr, level=logging.DEBUG if verbose else logging.INFO,
                        format=f"[{name}] %(levelname)s %(message)s", force=True)
    logging.getLogger("zenoh").setLevel(logging.WARNING)
    return logging.getLogger(name)


class IdleGc:
    """Python's garbage collection moved out of the control path: into the loop's idle time.

    CPython collects when allocations pass a threshold, wherever that happens: a generation-1
    collection took 1 to 6 ms in the agent and the sim bridge, as long as the 2 ms latency
    target, at a random point of a step. :meth:`start` (after start-up) freezes what start-up
    made (never looked at again: the permanent generation) and raises the automatic threshold
    to :attr:`BACKSTOP` allocations; the loop calls :meth:`idle` once the step's planes are sent,
    which collects the generation CPython's own thresholds make due. Garbage stays bounded:
    every step collects, and a loop that stops stepping (no sensor steps) still collects
    automatically past :attr:`BACKSTOP` allocations.

    Attributes
    ----------
    collections : int
        Collections made by :meth:`idle`.
    """

    #: Automatic generation-0 threshold (allocations net of frees) once started: CPython's 700, raised so that
    #: a step's allocations (about a thousand in the agent) never reach it between two idle collections.
    BACKSTOP = 20_000
    #: :meth:`idle` does nothing below this many allocations since the last collection (a cheap no-op
    #: for a loop calling it more often than it allocates).
    MIN_ALLOCATIONS = 200

    def __init__(self) -> None:
        self.collections = 0
        self._thresholds = gc.get_threshold()
        self.started = False

    def start(self) -> None:
        """Collect once, freeze the survivors, and leave the collections to :meth:`idle` (with the backstop)."""
        if self.started:
            return
        gc.collect()
        gc.freeze()
        t0, t1, t2 = self._thresholds
        gc.set_threshold(self.BACKSTOP, t1, t2)
        self.started = True

    def idle(self) -> None:
        """Collect the generation due by CPython's thresholds (the young one, every 10th the next, ...)."""
        if not self.started:
            return
        c0, c1, c2 = gc.get_count()
        if c0 < self.MIN_ALLOCATIONS:
            return
        _, t1, t2 = self._thresholds
        gen = 0
        if c1 + 1 >= t1:  # (a collection of generation n counts one for generation n + 1)
            gen = 2 if c2 + 1 >= t2 else 1
        gc.collect(gen)
        self.collections += 1

    def stop(self) -> None:
        """Back to CPython's automatic collection (a node run again in the same process, or a test)."""
        if self.started:
            gc.set_threshold(*self._thresholds)
            gc.unfreeze()
            self.started = False

    def __enter__(self) -> IdleGc:
        """:meth:`start` for the ``with`` block (a loop's run), :meth:`stop` at its end however it ends."""
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


#: Environment variable: the SCHED_FIFO priority (1..99) of a real-time process's loop; 0: normal scheduling.
RT_PRIORITY_ENV = "CAGETRACK_RT_PRIORITY"
#: The agent's and the sim bridge's priority in real time when :data:`RT_PRIORITY_ENV` is unset: above every
#: normally scheduled process, below the kernel's interrupt threads (50).
RT_PRIORITY_DEFAULT = 10

_log = logging.getLogger("cagetrack.node")


def rt_priority(default: int | None = RT_PRIORITY_DEFAULT) -> int:
    """The priority :data:`RT_PRIORITY_ENV` asks for (``default``, or 0 when None, if it is unset).

    Raises
    ------
    CagetrackError
        Not a whole number in 0..99.
    """
    raw = os.environ.get(RT_PRIORITY_ENV)
    if raw is None:
        return default or 0
    try:
        prio = int(raw)
    except ValueError:
        raise CagetrackError(f"{RT_PRIORITY_ENV}={raw!r}: a SCHED_FIFO priority 1..99, or 0 for normal scheduling"
                             ) from None
    if not 0 <= prio <= 99:
        raise CagetrackError(f"{RT_PRIORITY_ENV}={prio}: a SCHED_FIFO priority 1..99, or 0 for normal scheduling")
    return prio


def realtime_scheduling(default: int | None = RT_PRIORITY_DEFAULT) -> int:
    """Run the calling thread, and the threads it starts from now on (Zenoh's), at SCHED_FIFO :func:`rt_priority`.

    For a loop on the wall clock: it sleeps in its selector almost all the time and must run as soon as its
    frame comes; under normal scheduling a woken loop waited for a core behind other jobs for milliseconds
    (the tail of the setpoint-to-planes latency on a loaded machine). Never for lockstep, which runs flat out.
    The kernel's real-time throttling (``sched_rt_runtime_us``, 95 % of a core by default) still leaves the
    rest of the machine a share should a loop spin. Returns the priority set, 0 when off or not permitted
    (that said once in the log: the process runs, normally scheduled).
    """
    prio = rt_priority(default)
    if prio == 0:
        return 0
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (OSError, AttributeError) as exc:  # not permitted (no CAP_SYS_NICE), or not Linux
        _log.info("real-time scheduling (SCHED_FIFO %d) not permitted: %s; normal scheduling", prio, exc)
        return 0
    return prio


def normal_scheduling() -> None:
    """The calling thread (and the threads it starts from now on) back to normal scheduling."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError) as exc:
        _log.debug("normal scheduling: %s", exc)
