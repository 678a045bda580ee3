"""The onboard software: modes, controllers, estimators, mission, parameters."""

import cagetrack._threads  # noqa: F401  (one BLAS thread: before numpy loads)
