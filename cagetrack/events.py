"""The vehicle's events, shared by the vehicle agent (which emits them) and the traces (which keep them)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Event:
    """Something an operator should see: mode changes, handoff, gate, saturation.

    Attributes
    ----------
    t_s : float
        Vehicle time of the event.
    kind : str
        ``"handoff"``, ``"mode"``, ``"saturation"``, ...
    text : str
    severity : str
        ``"info"``, ``"notice"``, ``"warning"``, ``"error"`` or ``"critical"`` (a failsafe acting);
        the keys of :data:`cagetrack.messages.SEVERITY`.
    """

    t_s: float
    kind: str
    text: str
    severity: str = "info"  # info, notice, warning, error, critical
