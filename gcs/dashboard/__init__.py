"""The Rerun dashboard and the decoded telemetry it draws."""
