"""Constants and errors shared by the identification's fits (no I/O)."""

from __future__ import annotations

from cagetrack.errors import CagetrackError

#: Appendix C's planes lag (per sample).
THESIS_LAG_TAU = 0.5
#: H (or the output-error Jacobian, columns scaled) is refused beyond this condition number.
COND_LIMIT = 1e8
#: An estimate whose one-sigma standard error exceeds this share of its size is refused:
#: the data do not even fix its sign. Its size is the smaller of the estimate and the
#: base (prior) value, so a wild estimate cannot make its own error look small.
MAX_RELATIVE_STD_ERROR = 1.0
#: An estimate more than this many times its starting value is refused: the model does
#: not fit the data (a wrong planes lag, kinematics or fixed coefficient), it is not noise.
RUNAWAY_FACTOR = 10.0
#: An estimate whose one-sigma standard error exceeds this share is reported as poorly
#: determined (kept, with a warning).
WARN_RELATIVE_STD_ERROR = 0.10
ESTIMATED = ("Zw", "Zq", "Mw", "Mq")
KINEMATICS = ("linear", "eq35")


class IdentificationError(CagetrackError):
    """Identification cannot be done on these data (the message says why)."""


class ModelMismatchError(IdentificationError):
    """The fitted model cannot describe the data (its estimates run away)."""


class IllConditionedError(IdentificationError):
    """The data do not excite the model: H (or the fit's Jacobian) is ill-conditioned."""
