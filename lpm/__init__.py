"""lpm: lumped-parameter crash models identified from NHTSA crash-test exports."""

from lpm.model import simulate
from lpm.parameters import PARAMETER_NAMES, Cest
from lpm.pulse import CrashSummary, Pulse
from lpm.vehicle import VehicleModel, load_model, paper_model

__version__ = "0.1.0"

__all__ = [
    "PARAMETER_NAMES",
    "Cest",
    "CrashSummary",
    "Pulse",
    "VehicleModel",
    "load_model",
    "paper_model",
    "simulate",
]
