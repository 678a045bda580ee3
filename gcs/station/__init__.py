"""The ground-station process, the launcher of the three processes, the demo, flying and judging missions."""
