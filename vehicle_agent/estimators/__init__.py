"""State estimators of the vehicle (pure: no I/O, no clock): the cage's motion from its relayed
readings (:mod:`vehicle_agent.estimators.cage`) and the vehicle's own state and buoyancy/trim
bias from its noisy sensors (:mod:`vehicle_agent.estimators.vehicle`)."""
