"""Layer 3, the model: parameters, equations of motion, effects, the vehicle model, compiled
code and ``simulate_many``."""
