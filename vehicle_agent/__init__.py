"""The onboard software: modes, controllers, estimators, mission, parameters."""
