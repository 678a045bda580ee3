"""The composition root: the `cagetrack` command and what wires the apps together.

The in-process simulation, the thesis-reproduction report and the tracking envelope run the
plant (sim_bridge) and the onboard core (vehicle_agent) in one loop, so they live here.
"""
