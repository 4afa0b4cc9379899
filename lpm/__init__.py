"""lpm: lumped-parameter crash models identified from NHTSA crash-test exports."""

from lpm.fleet import fleet
from lpm.model.equations import simulate
from lpm.model.parameters import PARAMETER_NAMES, Cest
from lpm.model.vehicle import VehicleModel, load_model, paper_model
from lpm.signal.pulse import CrashSummary, Pulse

__version__ = "0.1.0"

__all__ = [
    "PARAMETER_NAMES",
    "Cest",
    "CrashSummary",
    "Pulse",
    "VehicleModel",
    "fleet",
    "load_model",
    "paper_model",
    "simulate",
]
