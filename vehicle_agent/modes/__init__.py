"""One file per vehicle mode, each with enter / run / exit and stated preconditions."""
