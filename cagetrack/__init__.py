"""Shared pieces of cagetrack: vehicle model, mode numbers, parameters, errors."""

import cagetrack._threads  # noqa: F401  (one BLAS thread: before numpy loads)

__version__ = "0.1.0"
