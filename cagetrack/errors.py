"""Domain exceptions shared by every cagetrack package.

All subclass :class:`ValueError` (python-control's habit), so a caller that only knows
"bad value" can still catch them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np


class CagetrackError(ValueError):
    """Base class of every cagetrack domain error."""


class NonFiniteInputError(CagetrackError):
    """A NaN or infinite value reached an input that must be finite."""


class OutOfRangeError(CagetrackError):
    """A value is finite but outside its declared range."""


class DesignError(CagetrackError):
    """A controller design cannot be made (not controllable, unstable pole, ...)."""


class ModeChangeRefused(CagetrackError):
    """A mode change was refused; the message says why."""


def require_finite(**values: float) -> None:
    """Refuse non-finite scalars, naming the first bad one.

    Parameters
    ----------
    **values : float
        Named scalars, e.g. ``require_finite(depth_m=d, q_rad_s=q)``.

    Raises
    ------
    NonFiniteInputError
        If any value is NaN or infinite (or not a number at all).
    """
    for name, value in values.items():
        try:
            ok = math.isfinite(value)
        except TypeError:
            raise NonFiniteInputError(f"{name} must be a finite number, got {value!r}") from None
        if not ok:
            raise NonFiniteInputError(f"{name} must be finite, got {value!r}")


def require_finite_array(name: str, values: Iterable[complex] | np.ndarray) -> np.ndarray:
    """Return ``values`` as a float array, refusing NaN and inf.

    Parameters
    ----------
    name : str
        Name used in the error message.
    values : array_like
        Values to check.

    Returns
    -------
    numpy.ndarray
        The values as a float (or complex) array.
    """
    arr = np.asarray(values)
    if arr.dtype.kind not in "fciu":
        raise NonFiniteInputError(f"{name} must be numeric, got dtype {arr.dtype}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteInputError(f"{name} must be finite, got {arr!r}")
    return arr
