"""Operator side: CLI, links, dashboards, reports."""

import cagetrack._threads  # noqa: F401  (one BLAS thread: before numpy loads)
