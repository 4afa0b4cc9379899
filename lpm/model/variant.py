"""Design variants: a model with some parameters set or scaled, checked as a model.json is."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lpm.errors import LpmInputError
from lpm.model.parameters import N_PARAMETERS
from lpm.model.vehicle import VehicleModel


@dataclass(frozen=True)
class Change:
    """One parameter changed in a variant.

    Attributes
    ----------
    name : str
        Parameter name (one of the 18, or an effect's).
    before, after : float
        Its value in the base model and in the variant.
    how : str
        What was asked: ``"set to 12"`` or ``"scaled by 0.8"``.
    """

    name: str
    before: float
    after: float
    how: str

    def describe(self, unit: str = "") -> str:
        """One line: ``k2_s 2.1e6 -> 1.68e6 N/m (scaled by 0.8)``."""
        unit = f" {unit}" if unit and unit != "-" else ""
        return f"{self.name} {self.before:.6g} -> {self.after:.6g}{unit} ({self.how})"

    def to_dict(self) -> dict[str, float | str]:
        """JSON form."""
        return {"name": self.name, "before": self.before, "after": self.after, "how": self.how}


def model_with_values(
    model: VehicleModel, values: np.ndarray, source: str, name: str | None = None
) -> VehicleModel:
    """The model with other values of every parameter, checked exactly as a ``model.json``
    with those values would be (so an unphysical variant is refused with the same message,
    LpmInputError naming ``source``)."""
    data = model.to_dict()
    names = model.parameter_names
    named = dict(zip(names, map(float, values), strict=True))
    data["parameters"] = {n: named[n] for n in names[:N_PARAMETERS]}
    data["effect_parameters"] = {n: named[n] for n in names[N_PARAMETERS:]}
    data["name"] = name or model.name
    return VehicleModel.from_dict(data, source=source, effects=model.effects)


def apply_changes(
    model: VehicleModel,
    sets: Sequence[tuple[str, float]] = (),
    scales: Sequence[tuple[str, float]] = (),
) -> tuple[VehicleModel, list[Change]]:
    """A variant of ``model``: parameters set to values (``--set``) or scaled by factors
    (``--scale``); any parameter, an effect's included.

    Returns
    -------
    variant : VehicleModel
        The model with the changes (named ``<name> variant``); the model itself without any.
    changes : list of Change
        What was changed, in the order asked.

    Raises
    ------
    LpmInputError
        For an unknown parameter, one named twice, or a variant that is not a valid model.
    """
    names = model.parameter_names
    values = model.values.copy()
    changes, seen = [], set()
    asked = [("--set", n, v) for n, v in sets] + [("--scale", n, f) for n, f in scales]
    for option, name, number in asked:
        if name not in names:
            raise LpmInputError(
                f"{option} {name}", f"no such parameter; the model's are {', '.join(names)}"
            )
        if name in seen:
            raise LpmInputError(f"{option} {name}", "the parameter is changed twice")
        seen.add(name)
        i = names.index(name)
        before = float(values[i])
        values[i] = number if option == "--set" else before * number
        how = f"set to {number:g}" if option == "--set" else f"scaled by {number:g}"
        changes.append(Change(name, before, float(values[i]), how))
    if not changes:
        return model, []
    source = " ".join(f"{option} {name}" for option, name, _ in asked)
    return model_with_values(model, values, source, f"{model.name} variant"), changes
