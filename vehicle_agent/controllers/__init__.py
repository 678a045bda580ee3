"""Control laws: pure classes, no I/O."""
