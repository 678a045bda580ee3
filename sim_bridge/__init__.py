"""The truth: plant, cage motion, sensors and the simulation clock."""

import cagetrack._threads  # noqa: F401  (one BLAS thread: before numpy loads)
