"""metaheur: Firefly, Harmony Search and the hybrid Firefly/Harmony Search.

A generic optimisation package: bounds, constraints, budgets that count every evaluation, one
random generator per run, vectorised evaluation of whole populations, save and resume.
"""

from metaheur.base import State
from metaheur.firefly import FireflyAlgorithm
from metaheur.harmony import HarmonySearch
from metaheur.hybrid import HybridFireflyHarmony
from metaheur.minimize import MinimizeResult, load_state, minimize, save_state
from metaheur.options import FireflyOptions, HarmonyOptions, HybridOptions

__all__ = [
    "FireflyAlgorithm",
    "FireflyOptions",
    "HarmonyOptions",
    "HarmonySearch",
    "HybridFireflyHarmony",
    "HybridOptions",
    "MinimizeResult",
    "State",
    "load_state",
    "minimize",
    "save_state",
]
