"""A complete single-mass vehicle model: parameters plus everything the simulation needs.

This is what ``model.json`` holds and what ``lpm simulate`` runs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lpm.errors import LpmInputError
from lpm.io.atomic import atomic_write_json
from lpm.model.parameters import (
    PAPER_CEST,
    PAPER_MASS_KG,
    PAPER_SCALING_SPEEDS_KMH,
    PAPER_VALUES,
    Cest,
    theta_from_mapping,
    theta_to_mapping,
)

Integrator = Literal["euler", "rk4"]
MODEL_FORMAT = "lpm-single-mass-1"


@dataclass(frozen=True)
class VehicleModel:
    """The paper's single-mass model with its settings.

    Attributes
    ----------
    theta : numpy.ndarray
        The 18 parameters in Table 1 order.
    mass_kg : float
        Test mass [kg].
    cest : Cest
        Estimated maximum crush as a function of impact speed.
    scaling_speeds_kmh : tuple of float
        The three speeds [km/h] through which the scaling functions Sk, Sc pass.
    dt_s : float
        Simulation step [s].
    integrator : {"euler", "rk4"}
        Forward Euler as in the paper, or classical Runge-Kutta.
    source_tests : list of str
        Paths of the tests the model was identified from (empty for presets).
    name : str
        A label for reports.
    effect : str or None
        A named extension from :data:`lpm.model.effects.EFFECTS` (None: the paper's model).
    effect_parameters : dict
        Its parameters by name.
    """

    theta: np.ndarray
    mass_kg: float = PAPER_MASS_KG
    cest: Cest = PAPER_CEST
    scaling_speeds_kmh: tuple[float, float, float] = PAPER_SCALING_SPEEDS_KMH
    dt_s: float = 1.25e-3
    integrator: Integrator = "euler"
    source_tests: list[str] = field(default_factory=list)
    name: str = "model"
    effect: str | None = None
    effect_parameters: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        theta = np.asarray(self.theta, dtype=float)
        if theta.shape != (18,) or not np.all(np.isfinite(theta)):
            raise ValueError("theta must be 18 finite numbers in Table 1 order")
        if not self.mass_kg > 0:
            raise ValueError("mass_kg must be positive")
        if not self.dt_s > 0:
            raise ValueError("dt_s must be positive")
        if self.integrator not in ("euler", "rk4"):
            raise ValueError("integrator must be 'euler' or 'rk4'")
        speeds = tuple(float(s) for s in self.scaling_speeds_kmh)
        if len(speeds) != 3 or not speeds[0] < speeds[1] < speeds[2]:
            raise ValueError("scaling_speeds_kmh must be three increasing speeds")
        if self.effect is not None:
            from lpm.model.effects import EFFECTS

            if self.effect not in EFFECTS:
                raise ValueError(f"unknown effect {self.effect!r}")
            missing = set(EFFECTS[self.effect].parameter_names) - set(self.effect_parameters)
            if missing:
                raise ValueError(f"effect parameters missing: {', '.join(sorted(missing))}")
        object.__setattr__(self, "theta", theta)
        object.__setattr__(self, "scaling_speeds_kmh", speeds)

    @property
    def parameters(self) -> dict[str, float]:
        """The parameters as a name-to-value mapping."""
        return theta_to_mapping(self.theta)

    def with_theta(self, theta: np.ndarray) -> VehicleModel:
        """A copy with other parameter values."""
        return replace(self, theta=np.asarray(theta, dtype=float))

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of ``model.json``."""
        return {
            "format": MODEL_FORMAT,
            "name": self.name,
            "parameters": self.parameters,
            "mass_kg": self.mass_kg,
            "cest": {"a": self.cest.a, "b": self.cest.b, "c": self.cest.c, "r2": self.cest.r2},
            "scaling_speeds_kmh": list(self.scaling_speeds_kmh),
            "dt_s": self.dt_s,
            "integrator": self.integrator,
            "source_tests": list(self.source_tests),
            "effect": self.effect,
            "effect_parameters": dict(self.effect_parameters),
        }

    def save(self, path: Path) -> None:
        """Write ``model.json`` atomically."""
        atomic_write_json(Path(path), self.to_dict())

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "model") -> VehicleModel:
        """Build a model from the JSON form; bad content raises LpmInputError."""
        try:
            cest = data["cest"]
            return cls(
                theta=theta_from_mapping(data["parameters"]),
                mass_kg=float(data["mass_kg"]),
                cest=Cest(float(cest["a"]), float(cest["b"]), float(cest["c"]), cest.get("r2")),
                scaling_speeds_kmh=tuple(data["scaling_speeds_kmh"]),
                dt_s=float(data["dt_s"]),
                integrator=data.get("integrator", "euler"),
                source_tests=list(data.get("source_tests", [])),
                name=str(data.get("name", "model")),
                effect=data.get("effect"),
                effect_parameters={
                    k: float(v) for k, v in (data.get("effect_parameters") or {}).items()
                },
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise LpmInputError(source, f"not a valid model file ({exc})") from None


def paper_model() -> VehicleModel:
    """The published model: Table 2, Eq. 7 and 1591 kg (preset ``paper``)."""
    return VehicleModel(theta=PAPER_VALUES.copy(), name="paper")


def load_model(spec: str | Path) -> VehicleModel:
    """``paper`` or the path of a ``model.json``."""
    if str(spec) == "paper":
        return paper_model()
    path = Path(spec)
    if not path.is_file():
        raise LpmInputError(path, "no such model file (give 'paper' or a model.json)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LpmInputError(path, f"not JSON ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise LpmInputError(path, "not a model file (expected a JSON object)")
    return VehicleModel.from_dict(data, source=str(path))
