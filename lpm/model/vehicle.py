"""A complete vehicle model: the paper's parameters, its effects, and everything the simulation
needs.

This is what ``model.json`` holds, what ``lpm simulate`` runs, and what every consumer (the
fitting stages, the sensitivity analysis, discovery, the reports) goes through.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lpm.errors import LpmInputError
from lpm.io.atomic import atomic_write_json
from lpm.model.dynamics import check_integrator, step_limit_s
from lpm.model.effects import EFFECTS, Effect, parameter_vector
from lpm.model.parameters import (
    BREAKPOINTS,
    DAMPER,
    DAMPER_SCALING,
    N_PARAMETERS,
    PAPER_CEST,
    PAPER_MASS_KG,
    PAPER_SCALING_SPEEDS_KMH,
    PAPER_VALUES,
    PARAMETER_NAMES,
    SPRING,
    SPRING_SCALING,
    Cest,
    ParameterInfo,
    table1_info,
    theta_to_mapping,
)
from lpm.model.registry import effect_source, known_effects, missing_effect_problem

Integrator = Literal["euler", "rk4", "averaged"]
MODEL_FORMAT = "lpm-single-mass-1"


ORDER_TOLERANCE = 1e-9  # breakpoint fractions out of order by more than this are refused


def _check_theta(theta: np.ndarray, ordered: bool) -> None:
    """Physical validity of the 18 parameters (ValueError naming the parameter); with
    ``ordered``, also p1 <= p2 and p3 <= p4 (a fit's intermediate candidates may break it)."""
    names = PARAMETER_NAMES
    for group, what in ((SPRING, "a spring height"), (DAMPER, "a damper height")):
        for i in range(N_PARAMETERS)[group]:
            if theta[i] < 0:
                raise ValueError(f"{names[i]} = {theta[i]:g}: {what} must be non-negative")
    for i in range(N_PARAMETERS)[BREAKPOINTS]:
        if not 0.0 <= theta[i] <= 1.0:
            raise ValueError(f"{names[i]} = {theta[i]:g}: a breakpoint fraction must be in [0, 1]")
    for low, high in ((8, 9), (10, 11)) if ordered else ():
        if theta[low] > theta[high] + ORDER_TOLERANCE:
            raise ValueError(
                f"{names[low]} = {theta[low]:g} > {names[high]} = {theta[high]:g}: the "
                "breakpoints must be in order"
            )
    for group in (DAMPER_SCALING, SPRING_SCALING):
        for i in range(N_PARAMETERS)[group]:
            if theta[i] < 0:
                raise ValueError(f"{names[i]} = {theta[i]:g}: a scaling must be non-negative")


@dataclass(frozen=True)
class VehicleModel:
    """The paper's single-mass model, its effects and its settings.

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
    integrator : {"euler", "rk4", "averaged"}
        Forward Euler as in the paper, classical Runge-Kutta, or forward Euler with the
        curves averaged over each step's travel (:mod:`lpm.model.dynamics`).
    source_tests : list of str
        Paths of the tests the model was identified from (empty for presets).
    test_records : tuple of dict
        Each identification and verification test as it was read: ``path`` (absolute),
        ``role`` (``identification`` or ``verification``), ``impact_speed_kmh``, ``mass_kg``,
        ``configuration`` (the test type), ``assumed_barrier`` and ``reading`` (the reading
        options, :meth:`lpm.io.reader.ReadOptions.recorded`), so later commands read them
        again without repeated options.
    name : str
        A label for reports.
    effects : tuple of Effect
        Extensions of the paper's model (:mod:`lpm.model.effects`), in the order they act.
    effect_parameters : dict
        The effects' parameters by name.
    parameter_info : tuple of ParameterInfo
        Unit, bounds and whether each parameter (the 18, then the effects') is identified or
        fixed, and why; by default Table 1 and the effects' own bounds, all free.
    """

    theta: np.ndarray
    mass_kg: float = PAPER_MASS_KG
    cest: Cest = PAPER_CEST
    scaling_speeds_kmh: tuple[float, float, float] = PAPER_SCALING_SPEEDS_KMH
    dt_s: float = 1.25e-3
    integrator: Integrator = "euler"
    source_tests: list[str] = field(default_factory=list)
    test_records: tuple[dict[str, Any], ...] = ()
    name: str = "model"
    effects: tuple[Effect, ...] = ()
    effect_parameters: dict[str, float] = field(default_factory=dict)
    parameter_info: tuple[ParameterInfo, ...] = ()

    def __post_init__(self) -> None:
        theta = np.asarray(self.theta, dtype=float)
        if theta.shape != (N_PARAMETERS,) or not np.all(np.isfinite(theta)):
            raise ValueError("theta must be 18 finite numbers in Table 1 order")
        _check_theta(theta, ordered=False)
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ValueError("mass_kg must be positive")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError("dt_s must be positive")
        effects = tuple(self.effects)
        check_integrator(effects, self.integrator)
        speeds = tuple(float(s) for s in self.scaling_speeds_kmh)
        if len(speeds) != 3 or not speeds[0] < speeds[1] < speeds[2]:
            raise ValueError("scaling_speeds_kmh must be three increasing speeds")
        names = [n for e in effects for n in e.parameter_names]
        if len(set(names)) != len(names) or set(names) & set(PARAMETER_NAMES):
            raise ValueError("the effects' parameter names must be unique")
        missing = set(names) - set(self.effect_parameters)
        if missing:
            raise ValueError(f"effect parameters missing: {', '.join(sorted(missing))}")
        unknown = set(self.effect_parameters) - set(names)
        if unknown:
            raise ValueError(f"parameters of no effect of the model: {', '.join(sorted(unknown))}")
        values = {n: float(self.effect_parameters[n]) for n in names}
        bad = [n for n, v in values.items() if not math.isfinite(v)]
        if bad:
            raise ValueError(f"effect parameters not finite: {', '.join(bad)}")
        info = tuple(self.parameter_info) or default_info(effects)
        if [i.name for i in info] != [*PARAMETER_NAMES, *names]:
            raise ValueError("parameter_info must describe the 18 parameters, then the effects'")
        object.__setattr__(self, "theta", theta)
        object.__setattr__(self, "scaling_speeds_kmh", speeds)
        object.__setattr__(self, "effects", effects)
        object.__setattr__(self, "effect_parameters", values)
        object.__setattr__(self, "parameter_info", info)

    @property
    def parameters(self) -> dict[str, float]:
        """The 18 paper parameters as a name-to-value mapping."""
        return theta_to_mapping(self.theta)

    @property
    def parameter_names(self) -> list[str]:
        """Every parameter's name: the 18 of Table 1, then the effects'."""
        return [info.name for info in self.parameter_info]

    @property
    def effect_vector(self) -> np.ndarray:
        """The effects' parameters in the model's order."""
        return parameter_vector(self.effects, self.effect_parameters)

    @property
    def values(self) -> np.ndarray:
        """Every parameter's value, in :attr:`parameter_names` order."""
        return np.concatenate([self.theta, self.effect_vector])

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds of every parameter."""
        return np.array([info.lower for info in self.parameter_info])

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds of every parameter."""
        return np.array([info.upper for info in self.parameter_info])

    @property
    def free(self) -> np.ndarray:
        """Which parameters are identified (bool array)."""
        return np.array([info.free for info in self.parameter_info], dtype=bool)

    @property
    def effect_names(self) -> list[str]:
        """Names of the model's effects, in order."""
        return [effect.name for effect in self.effects]

    def recorded_paths(self, role: str) -> list[str]:
        """The paths of the recorded tests of one role (``identification`` or
        ``verification``), in their order."""
        return [record["path"] for record in self.test_records if record["role"] == role]

    def with_theta(self, theta: np.ndarray) -> VehicleModel:
        """A copy with other values of the 18 paper parameters."""
        return replace(self, theta=np.asarray(theta, dtype=float))

    def with_values(self, values: np.ndarray) -> VehicleModel:
        """A copy with other values of every parameter (:attr:`parameter_names` order)."""
        values = np.asarray(values, dtype=float)
        names = self.parameter_names[N_PARAMETERS:]
        return replace(
            self,
            theta=values[:N_PARAMETERS],
            effect_parameters=dict(zip(names, map(float, values[N_PARAMETERS:]), strict=True)),
        )

    def with_effects(self, effects: tuple[Effect, ...], values: dict[str, float] | None = None):
        """A copy with these effects (their parameters from ``values``, else their defaults);
        the 18 parameters keep their description."""
        effects = tuple(effects)
        chosen = {n: v for e in effects for n, v in e.defaults().items()}
        chosen.update(values or {})
        return replace(
            self,
            effects=effects,
            effect_parameters={n: chosen[n] for e in effects for n in e.parameter_names},
            parameter_info=self.parameter_info[:N_PARAMETERS] + effect_info(effects),
        )

    def step_limit_s(self, impact_speed_kmh: float) -> float:
        """The stability limit of the model's step at its stiffest point for its integrator [s]
        (:func:`lpm.model.dynamics.step_limit_s`)."""
        return step_limit_s(
            self.theta,
            impact_speed_kmh,
            self.cest.as_array(),
            np.array(self.scaling_speeds_kmh),
            self.mass_kg,
            self.integrator,
        )

    def extrapolation_warning(self, impact_speed_kmh: float) -> str | None:
        """A warning (containing "extrapolating") when a speed lies outside the speeds the
        model's speed scaling was identified between; any other speed than the identified one
        when the scaling is fixed (a single-speed identification). None inside."""
        low, middle, high = self.scaling_speeds_kmh
        scaling = self.free[DAMPER_SCALING.start : SPRING_SCALING.stop]
        if not scaling.any():
            if abs(impact_speed_kmh - middle) > 1e-9:
                return (
                    f"extrapolating: the model was identified at {middle:g} km/h only (its speed "
                    f"scaling is fixed at 1), not at {impact_speed_kmh:g} km/h"
                )
            return None
        if not low <= impact_speed_kmh <= high:
            return (
                f"extrapolating: {impact_speed_kmh:g} km/h is outside the speeds the model's "
                f"scaling passes through ({low:g}-{high:g} km/h)"
            )
        return None

    def crash_inputs(self, impact_speed_kmh: float) -> list:
        """The inputs of a simulator after (theta, p): v0, mass, Cest, scaling speeds, step."""
        return [
            impact_speed_kmh,
            self.mass_kg,
            self.cest.as_array(),
            np.array(self.scaling_speeds_kmh),
            self.dt_s,
        ]

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of ``model.json``."""
        return {
            "format": MODEL_FORMAT,
            "name": self.name,
            "parameters": self.parameters,
            "mass_kg": self.mass_kg,
            "cest": {
                "a": self.cest.a,
                "b": self.cest.b,
                "c": self.cest.c,
                "r2": self.cest.r2,
                "breakpoints": self.cest.breakpoints,
            },
            "scaling_speeds_kmh": list(self.scaling_speeds_kmh),
            "dt_s": self.dt_s,
            "integrator": self.integrator,
            "source_tests": list(self.source_tests),
            "tests": [dict(record) for record in self.test_records],
            "effects": self.effect_names,
            # The first effect (null for none): the field of the one-effect format.
            "effect": self.effect_names[0] if self.effects else None,
            "effect_parameters": dict(self.effect_parameters),
            # Where every effect that is not the library's came from (what to pass to load it).
            "effect_sources": {
                effect.name: source
                for effect in self.effects
                if (source := effect_source(effect)) is not None
            },
            "parameter_info": {info.name: info.to_dict() for info in self.parameter_info},
        }

    def save(self, path: Path) -> None:
        """Write ``model.json`` atomically."""
        atomic_write_json(Path(path), self.to_dict())

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], source: str = "model", effects: tuple[Effect, ...] = ()
    ) -> VehicleModel:
        """Build a model from the JSON form; bad content raises LpmInputError naming the key.

        Its effects are looked up among the library's, ``effects`` (e.g. from
        :func:`lpm.model.registry.load_effects`) and the installed ``lpm.effects`` entry
        points; an effect none of them has is refused with what ``model.json`` recorded of
        where it came from (:func:`lpm.model.registry.missing_effect_problem`).
        """
        try:
            return _from_dict(cls, data, tuple(effects))
        except _KeyProblem as exc:
            raise LpmInputError(source, str(exc)) from None
        except (KeyError, TypeError, ValueError) as exc:
            raise LpmInputError(source, f"not a valid model file ({exc})") from None


class _KeyProblem(ValueError):
    """A value of model.json that is missing, of the wrong type, or unphysical."""


def _number(data: dict, key: str, where: str = "") -> float:
    label = f"{where}{key}"
    if key not in data:
        raise _KeyProblem(f"missing key {label}")
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _KeyProblem(f"{label} must be a number, got {json.dumps(value)}")
    if not math.isfinite(value):
        raise _KeyProblem(f"{label} must be finite")
    return float(value)


def _breakpoints(cest: dict) -> str:
    """cest.breakpoints of model.json ("scaled" when absent)."""
    value = cest.get("breakpoints", "scaled")
    if value not in ("scaled", "absolute"):
        raise _KeyProblem(
            f'cest.breakpoints must be "scaled" or "absolute", got {json.dumps(value)}'
        )
    return value


def _effects_named(names: list[str], data: dict[str, Any], extra: tuple[Effect, ...]):
    """The effects of these names: the library's and ``extra`` ones first, the entry points'
    only when some name is neither."""
    known = {**EFFECTS, **{effect.name: effect for effect in extra}}
    if not set(names) <= set(known):
        known = known_effects(extra)
    sources = data.get("effect_sources")
    sources = sources if isinstance(sources, dict) else {}
    for name in names:
        if name not in known:
            raise _KeyProblem(missing_effect_problem(name, sources.get(name)))
    return tuple(known[name] for name in names)


def _from_dict(cls, data: dict[str, Any], extra: tuple[Effect, ...]) -> VehicleModel:
    if data.get("format", MODEL_FORMAT) != MODEL_FORMAT:
        raise _KeyProblem(
            f"format {json.dumps(data['format'])} is not this version's {MODEL_FORMAT!r}"
        )
    if not isinstance(data.get("parameters"), dict):
        raise _KeyProblem("missing key parameters (an object of the 18 Table 1 values)")
    given = data["parameters"]
    unknown = set(given) - set(PARAMETER_NAMES)
    if unknown:
        raise _KeyProblem(f"unknown parameter(s) {', '.join(sorted(unknown))} in parameters")
    theta = np.array([_number(given, name, "parameters.") for name in PARAMETER_NAMES])
    try:
        _check_theta(theta, ordered=True)
    except ValueError as exc:
        raise _KeyProblem(f"parameters.{exc}") from None
    mass_kg = _number(data, "mass_kg")
    if mass_kg <= 0:
        raise _KeyProblem(f"mass_kg = {mass_kg:g} must be positive")
    cest = data.get("cest")
    if not isinstance(cest, dict):
        raise _KeyProblem("missing key cest (an object with a, b, c)")
    dt_s = _number(data, "dt_s")
    if dt_s <= 0:
        raise _KeyProblem(f"dt_s = {dt_s:g} must be positive")
    names = data.get("effects")
    if names is None:
        names = [data["effect"]] if data.get("effect") else []
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise _KeyProblem("effects must be a list of effect names")
    effects = _effects_named(names, data, extra)
    raw_effect = data.get("effect_parameters") or {}
    if not isinstance(raw_effect, dict):
        raise _KeyProblem("effect_parameters must be an object")
    effect_values = {
        name: _number(effect.upgrade(raw_effect), name, "effect_parameters.")
        for effect in effects
        for name in effect.parameter_names
    }
    info = ()
    if data.get("parameter_info"):
        raw_info = data["parameter_info"]
        info = tuple(
            ParameterInfo(
                name,
                str(raw_info[name]["unit"]),
                _number(raw_info[name], "lower", f"parameter_info.{name}."),
                _number(raw_info[name], "upper", f"parameter_info.{name}."),
                bool(raw_info[name]["free"]),
                str(raw_info[name].get("why", "")),
            )
            for name in [*PARAMETER_NAMES, *effect_values]
        )
    cest = Cest(
        _number(cest, "a", "cest."),
        _number(cest, "b", "cest."),
        _number(cest, "c", "cest."),
        cest.get("r2"),
        _breakpoints(cest),
    )
    scaling_speeds_kmh = tuple(data["scaling_speeds_kmh"])
    for speed in scaling_speeds_kmh:
        if not float(cest(speed)) > 0:
            raise _KeyProblem(
                f"cest gives a maximum crush of {float(cest(speed)):.4g} m at {speed:g} km/h "
                "(a scaling speed): it must be positive"
            )
    return cls(
        theta=theta,
        mass_kg=mass_kg,
        cest=cest,
        scaling_speeds_kmh=scaling_speeds_kmh,
        dt_s=dt_s,
        integrator=data.get("integrator", "euler"),
        source_tests=list(data.get("source_tests", [])),
        test_records=_test_records(data.get("tests") or []),
        name=str(data.get("name", "model")),
        effects=effects,
        effect_parameters=effect_values,
        parameter_info=info,
    )


TEST_ROLES = ("identification", "verification")


def _test_records(raw: Any) -> tuple[dict[str, Any], ...]:
    """The ``tests`` of model.json, checked: a list of objects, each with a path, a role, a
    positive impact speed and mass, and a ``reading`` object."""
    if not isinstance(raw, list):
        raise _KeyProblem("tests must be a list of test records")
    records = []
    for index, record in enumerate(raw):
        where = f"tests[{index}]."
        if not isinstance(record, dict):
            raise _KeyProblem(f"tests[{index}] must be an object")
        if not isinstance(record.get("path"), str):
            raise _KeyProblem(f"missing key {where}path (a string)")
        if record.get("role") not in TEST_ROLES:
            raise _KeyProblem(f"{where}role must be one of {', '.join(TEST_ROLES)}")
        for key in ("impact_speed_kmh", "mass_kg"):
            if not _number(record, key, where) > 0:
                raise _KeyProblem(f"{where}{key} must be positive")
        if not isinstance(record.get("reading", {}), dict):
            raise _KeyProblem(f"{where}reading must be an object")
        records.append(dict(record))
    return tuple(records)


def effect_info(effects: tuple[Effect, ...]) -> tuple[ParameterInfo, ...]:
    """The effects' parameters with their declared bounds, all free."""
    return tuple(
        ParameterInfo(p.name, p.unit, p.lower, p.upper, True, f"bounds of the effect {e.name}")
        for e in effects
        for p in e.parameters
    )


def default_info(effects: tuple[Effect, ...] = ()) -> tuple[ParameterInfo, ...]:
    """Table 1 for the 18 parameters, then the effects' own bounds; all free."""
    return table1_info() + effect_info(effects)


def paper_model() -> VehicleModel:
    """The published model: Table 2, Eq. 7 and 1591 kg (preset ``paper``)."""
    return VehicleModel(theta=PAPER_VALUES.copy(), name="paper")


def load_model(spec: str | Path, effects: tuple[Effect, ...] = ()) -> VehicleModel:
    """``paper`` or the path of a ``model.json``; ``effects``: effects besides the library's
    and the installed entry points' it may hold (:meth:`VehicleModel.from_dict`)."""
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
    return VehicleModel.from_dict(data, source=str(path), effects=effects)
