"""Operator side: CLI, links, dashboards, reports."""
