"""The truth: plant, cage motion, sensors and the simulation clock."""
