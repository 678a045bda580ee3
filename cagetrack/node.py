"""What every process loop shares: stop flag on SIGINT/SIGTERM, logging, periodic timers."""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time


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
