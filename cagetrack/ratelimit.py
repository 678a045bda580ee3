"""Rate limits for what the network can make a node say: one line per kind per interval.

Every bad or refused frame used to cost a STATUSTEXT and log lines; under a flood that is a
second flood, out of the vehicle. :class:`KindLimiter` lets the first line of a kind through,
then at most one per ``interval_s``, and the line said next carries the count of those
suppressed in between ("... (37 more since)"). :class:`BadFrameMonitor` turns the links'
per-kind counters (counted in the reader threads, never queued) into such lines.

Pure logic: the clock is passed in (``now``, seconds, monotonic).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

#: The key that stands for every kind beyond ``max_keys`` (kinds can come from the network).
OTHER = "other"


def more_since(suppressed: int) -> str:
    """The suffix naming lines suppressed since the last one ("" if none)."""
    return f" ({suppressed} more since)" if suppressed else ""


class KindLimiter:
    """At most one line per kind per ``interval_s`` (after a burst of ``burst``); the suppressed ones counted.

    A token bucket per kind: ``burst`` tokens, one back every ``interval_s``, one spent per
    line. ``burst`` 1 is a strict one-per-interval; a few let an operator's quick succession
    of distinct refusals through while a flood is still held to one line per interval.

    Parameters
    ----------
    interval_s : float
        Time for one token to come back: the sustained least time between two lines of one kind.
    burst : int
        Lines of one kind that may go out back to back.
    max_keys : int
        Kinds remembered; beyond, every new kind shares the key :data:`OTHER` (memory stays
        bounded whatever kinds a sender makes up).
    """

    def __init__(self, interval_s: float = 1.0, burst: int = 1, max_keys: int = 256) -> None:
        if burst < 1:
            raise ValueError(f"burst {burst} must be >= 1")
        self.interval_s = interval_s
        self.burst = burst
        self.max_keys = max_keys
        self._tokens: dict[str, tuple[float, float]] = {}  # kind -> (tokens, when counted)
        self._seen: dict[str, float] = {}  # when the kind last occurred
        self._suppressed: dict[str, int] = {}

    def key(self, kind: str) -> str:
        """The key ``kind`` is counted under."""
        if kind in self._tokens or len(self._tokens) < self.max_keys:
            return kind
        return OTHER

    def _take(self, k: str, now: float) -> bool:
        tokens, then = self._tokens.get(k, (float(self.burst), now))
        tokens = min(float(self.burst), tokens + max(0.0, now - then) / self.interval_s)
        ok = tokens >= 1.0
        self._tokens[k] = (tokens - 1.0 if ok else tokens, now)
        return ok

    def allow(self, kind: str, now: float, count: int = 1) -> int | None:
        """Whether a line of ``kind`` may be said now, for ``count`` occurrences.

        Returns None when suppressed (all ``count`` counted), else the number suppressed
        before this line (to be said in it, :func:`more_since`); a ``count`` above 1 says
        one and counts the rest, which then go with the next line.
        """
        k = self.key(kind)
        self._seen[k] = now
        if not self._take(k, now):
            self._suppressed[k] = self._suppressed.get(k, 0) + count
            return None
        before = self._suppressed.pop(k, 0)
        if count > 1:
            self._suppressed[k] = count - 1
        return before

    def due(self, now: float) -> list[tuple[str, int]]:
        """Kinds with suppressed lines whose burst is over: (kind, count), each now said.

        For a caller to say "N more" once a burst has ended (no occurrence for an interval, so
        no later line would carry the count); while the burst goes on, the next line allowed
        carries it.
        """
        out = []
        for k in [k for k in self._suppressed if now - self._seen[k] >= self.interval_s]:
            if self._take(k, now):
                out.append((k, self._suppressed.pop(k)))
        return out

    def suppressed(self) -> int:
        """Lines suppressed and not yet reported."""
        return sum(self._suppressed.values())


class BadFrameMonitor:
    """Rate-limited report lines from the links' bad-frame and inbox-drop counters.

    Parameters
    ----------
    links : mapping of str to Link
        The node's links (:class:`cagetrack.link.Link`: ``bad_by_kind``, ``last_bad``).
    inbox : Inbox
        Their inbox (``dropped`` per link: frames a full queue turned away).
    limiter : KindLimiter, optional
        Its own (default: one line per link and kind per second); not shared, as :meth:`poll`
        hands out every kind's due counts.
    """

    def __init__(self, links: Mapping[str, Any], inbox: Any, limiter: KindLimiter | None = None) -> None:
        self.links = links
        self.inbox = inbox
        self.limiter = limiter or KindLimiter()
        self._seen: dict[tuple[str, str], int] = {}

    def counts(self) -> dict[tuple[str, str], int]:
        """(link, kind) -> frames dropped so far; kinds are the bad kinds and ``queue_full``."""
        out: dict[tuple[str, str], int] = {}
        for name, link in self.links.items():
            for kind, n in link.bad_by_kind.items():
                out[name, kind] = n
            out[name, "queue_full"] = self.inbox.dropped.get(name, 0)
        return out

    def poll(self, now: float) -> list[tuple[str, str]]:
        """(link, line) for every (link, kind) with new drops that may be said now."""
        from cagetrack.link import BAD_KIND_LABELS

        lines: list[tuple[str, str]] = []
        for (name, kind), n in self.counts().items():
            new = n - self._seen.get((name, kind), 0)
            if new <= 0:
                continue
            self._seen[name, kind] = n
            before = self.limiter.allow(f"{name}:{kind}", now, new)
            if before is None:
                continue
            if kind == "queue_full":
                what = f"{name} link: dropped frame: queue full ({self.inbox.maxlen} frames waiting)"
            else:
                reason = self.links[name].last_bad.get(kind, "")
                what = f"{name} link: dropped bad frame: {BAD_KIND_LABELS.get(kind, kind)}: {reason}"
            lines.append((name, what + more_since(before)))
        for key, n in self.limiter.due(now):
            name, _, kind = key.partition(":")
            if name in self.links and kind:
                lines.append((name, f"{name} link: {n} more dropped ({kind}) since"))
        return lines
