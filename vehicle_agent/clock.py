"""The vehicle's time, from the sensor steps' stamps: one frame can never move it. No I/O.

Rule (FS_TIME_JUMP_S, FS_TIME_REBASE_N): a stamp is accepted when it is newer than the last
accepted one by at most FS_TIME_JUMP_S (lost frames make gaps of a few steps legitimate). The
stamp last accepted again is a resend. A stamp older by at most FS_TIME_JUMP_S is a late or
reordered frame, dropped quietly. Anything else (the future or the far past) is refused and
reported once per episode; the next good stamp is used. A genuine re-base (the sim or the
sensor driver restarted its clock) is accepted only when FS_TIME_REBASE_N refused stamps in a
row agree on one new timeline (each newer than the one before by at most FS_TIME_JUMP_S, no
accepted stamp between them).
"""

from __future__ import annotations

from enum import Enum

from cagetrack.errors import OutOfRangeError, require_finite


class Stamp(Enum):
    """What :meth:`StampGuard.offer` makes of a stamp."""

    NEW = "new"  # take the step
    REPEAT = "repeat"  # the last accepted stamp again: a resend
    LATE = "late"  # a little older than the last accepted: reordered, drop quietly
    REFUSED = "refused"  # the future or the far past
    REBASED = "rebased"  # the last of FS_TIME_REBASE_N agreeing refused stamps: the new timeline


class StampGuard:
    """Accepts, drops or refuses each sensor stamp (microseconds); see the module docstring.

    Parameters
    ----------
    jump_s : float
        FS_TIME_JUMP_S.
    rebase_n : int
        FS_TIME_REBASE_N.
    quiet_s : float
        A refusal after this much accepted vehicle time without one starts a new episode (reported again).
    """

    def __init__(self, jump_s: float = 2.0, rebase_n: int = 4, quiet_s: float = 10.0) -> None:
        self.last_us: int | None = None
        self.set_rule(jump_s, rebase_n)
        self.quiet_s = quiet_s
        self._chain: list[int] = []  # refused stamps in a row on one candidate timeline
        self.refused = 0  # in all
        self.episode_refused = 0  # in the current episode
        self._last_refusal_us: int | None = None  # the accepted stamp at the last refusal

    def set_rule(self, jump_s: float, rebase_n: int) -> None:
        """New FS_TIME_JUMP_S and FS_TIME_REBASE_N (the parameters may change in flight)."""
        require_finite(jump_s=jump_s)
        if jump_s <= 0 or rebase_n < 2:
            raise OutOfRangeError(f"stamp guard needs jump_s > 0 and rebase_n >= 2, got {jump_s}, {rebase_n}")
        self.jump_us = int(round(jump_s * 1e6))
        self.rebase_n = int(rebase_n)

    def offer(self, t_us: int) -> Stamp:
        """Judge the stamp ``t_us`` of a sensor step; NEW and REBASED move the vehicle's time to it."""
        last = self.last_us
        if last is None:
            self.last_us = t_us
            return Stamp.NEW
        if t_us == last:
            return Stamp.REPEAT
        if last < t_us <= last + self.jump_us:
            self._chain.clear()
            self.last_us = t_us
            return Stamp.NEW
        if last - self.jump_us <= t_us < last:
            self._chain.clear()  # the current timeline is alive
            return Stamp.LATE
        chain = self._chain
        if chain and chain[-1] < t_us <= chain[-1] + self.jump_us:
            chain.append(t_us)
        else:
            chain[:] = [t_us]
        if len(chain) >= self.rebase_n:
            chain.clear()
            self.last_us = t_us
            self.episode_refused = 0
            self._last_refusal_us = None
            return Stamp.REBASED
        self.refused += 1
        if self._last_refusal_us is None or last - self._last_refusal_us > self.quiet_s * 1e6:
            self.episode_refused = 0
        self.episode_refused += 1
        self._last_refusal_us = last
        return Stamp.REFUSED

    @property
    def first_of_episode(self) -> bool:
        """Whether the latest refusal is the first of its episode (the one to report)."""
        return self.episode_refused == 1


#: MAVLink's ``time_boot_ms`` is a uint32 of milliseconds: it wraps after 2^32 ms (49.7 days).
MS_WRAP = 1 << 32


def unwrap_ms(time_boot_ms: int, ref_s: float) -> float:
    """``time_boot_ms`` on the vehicle's timeline: the time (s) it stands for nearest ``ref_s`` (the vehicle's).

    The field is the vehicle time modulo 2^32 ms; read as the time nearest the vehicle's own, a stamp past the wrap
    is in the past or the future by what it really is (2^32 - 1 at t = 10 s is 1 ms before boot), never 49.7 days.

    Parameters
    ----------
    time_boot_ms : int
        0 .. 2^32 - 1.
    ref_s : float
        The vehicle's time, s (finite).
    """
    require_finite(ref_s=ref_s)
    ref_ms = int(round(ref_s * 1e3))
    delta = (int(time_boot_ms) - ref_ms) % MS_WRAP
    if delta >= MS_WRAP // 2:
        delta -= MS_WRAP
    return (ref_ms + delta) / 1e3
