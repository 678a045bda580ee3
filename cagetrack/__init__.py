"""Shared pieces of cagetrack: vehicle model, mode numbers, parameters, errors."""

__version__ = "0.1.0"
