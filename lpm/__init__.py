"""lpm: lumped-parameter crash models identified from NHTSA crash-test exports."""

from lpm.fleet import fleet
from lpm.model.effects import EFFECTS, Effect, EffectParameter, Motion, MotionPoint
from lpm.model.fastsim import simulate_many
from lpm.model.parameters import PARAMETER_NAMES, Cest, ParameterInfo
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel, load_model, paper_model
from lpm.signal.pulse import CrashSummary, Pulse

__version__ = "0.1.0"

__all__ = [
    "EFFECTS",
    "PARAMETER_NAMES",
    "Cest",
    "CrashSummary",
    "Effect",
    "EffectParameter",
    "Motion",
    "MotionPoint",
    "ParameterInfo",
    "Pulse",
    "VehicleModel",
    "fleet",
    "load_model",
    "paper_model",
    "simulate",
    "simulate_many",
]
