"""The paper's 18 model parameters, their units, bounds and the published values.

Names and order follow Table 1 of Klausen et al. (ESV 2015, paper 15-0168):
spring heights ``k1_s..k4_s`` [N/m], damper heights ``c1_s..c4_s`` [N s/m], breakpoint
fractions of Cest ``p1_s..p4_s`` [-], damper scaling heights ``h1_d..h3_d`` [-] and spring
scaling heights ``h1_k..h3_k`` [-].
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

PARAMETER_NAMES: tuple[str, ...] = (
    "k1_s",
    "k2_s",
    "k3_s",
    "k4_s",
    "c1_s",
    "c2_s",
    "c3_s",
    "c4_s",
    "p1_s",
    "p2_s",
    "p3_s",
    "p4_s",
    "h1_d",
    "h2_d",
    "h3_d",
    "h1_k",
    "h2_k",
    "h3_k",
)
N_PARAMETERS = len(PARAMETER_NAMES)

PARAMETER_UNITS: dict[str, str] = {
    **{f"k{i}_s": "N/m" for i in range(1, 5)},
    **{f"c{i}_s": "N s/m" for i in range(1, 5)},
    **{f"p{i}_s": "-" for i in range(1, 5)},
    **{f"h{i}_{kind}": "-" for kind in ("d", "k") for i in range(1, 4)},
}

# Table 1 bounds: heights in [0, 1e5], fractions in [0, 1], scaling heights up to 4.3, 9, 13.41.
LOWER_BOUNDS = np.zeros(N_PARAMETERS)
UPPER_BOUNDS = np.array([1e5] * 4 + [1e5] * 4 + [1.0] * 4 + [4.3, 9.0, 13.41] + [4.3, 9.0, 13.41])

# Table 2: the parameters identified in the paper.
PAPER_VALUES = np.array(
    [
        28668,
        55478,
        86759,
        99668,
        60,
        13016,
        13043,
        22731,
        0.247,
        0.459,
        0.482,
        0.931,
        1.871,
        4.017,
        3.587,
        4.285,
        6.084,
        5.932,
    ],
    dtype=float,
)

# Index groups used by the model equations.
SPRING = slice(0, 4)
DAMPER = slice(4, 8)
BREAKPOINTS = slice(8, 12)
DAMPER_SCALING = slice(12, 15)
SPRING_SCALING = slice(15, 18)

PAPER_MASS_KG = 1591.0
PAPER_SCALING_SPEEDS_KMH = (15.5, 32.4, 48.3)


@dataclass(frozen=True)
class Cest:
    """Estimated maximum crush Cest(v0) = a exp(b v0) + c, with v0 in m/s (Eq. 7).

    Attributes
    ----------
    a : float
        Amplitude [m].
    b : float
        Rate [s/m].
    c : float
        Offset [m].
    r2 : float or None
        Coefficient of determination of the fit it came from, if any.
    breakpoints : {"scaled", "absolute"}
        What the curves' breakpoints follow: ``"scaled"``, this curve through the measured
        crushes (the paper's), or ``"absolute"``, one crush at every speed (the curve is then
        the constant deepest measured crush, :meth:`deepest`).
    """

    a: float
    b: float
    c: float
    r2: float | None = None
    breakpoints: Literal["scaled", "absolute"] = "scaled"

    def __call__(self, impact_speed_kmh: float | np.ndarray) -> float | np.ndarray:
        """Estimated maximum crush [m] at the impact speed [km/h]."""
        return self.a * np.exp(self.b * np.asarray(impact_speed_kmh) / 3.6) + self.c

    def as_array(self) -> np.ndarray:
        """The coefficients (a, b, c) as an array."""
        return np.array([self.a, self.b, self.c])

    @classmethod
    def constant(cls, crush_m: float) -> Cest:
        """A Cest that is the same at every speed (single-speed identification)."""
        return cls(0.0, 0.0, float(crush_m))

    @classmethod
    def deepest(cls, crush_m: float) -> Cest:
        """The curves' end at the deepest measured crush at every speed: breakpoints at the
        same crush whatever the impact speed (``breakpoints="absolute"``)."""
        return cls(0.0, 0.0, float(crush_m), None, "absolute")


PAPER_CEST = Cest(0.04992, 0.1288, 0.09263, r2=1.0)


@dataclass(frozen=True)
class ParameterInfo:
    """What a model says about one of its parameters: the description ``model.json`` records.

    Attributes
    ----------
    name : str
        The parameter's name (Table 1, or an effect's).
    unit : str
        Its unit.
    lower, upper : float
        Bounds of the identification.
    free : bool
        Identified (True) or held at its value (False).
    why : str
        Why it is fixed, or where its bounds come from ("" when Table 1 says it all).
    """

    name: str
    unit: str
    lower: float
    upper: float
    free: bool = True
    why: str = ""

    def to_dict(self) -> dict[str, object]:
        """The JSON form (without the name, which keys it)."""
        return {
            "unit": self.unit,
            "lower": self.lower,
            "upper": self.upper,
            "free": self.free,
            "why": self.why,
        }


def table1_info() -> tuple[ParameterInfo, ...]:
    """The 18 parameters with their Table 1 bounds, all free."""
    return tuple(
        ParameterInfo(name, PARAMETER_UNITS[name], float(low), float(high))
        for name, low, high in zip(PARAMETER_NAMES, LOWER_BOUNDS, UPPER_BOUNDS, strict=True)
    )


def theta_from_mapping(values: Mapping[str, float]) -> np.ndarray:
    """The parameter vector in Table 1 order from a name-to-value mapping.

    Raises
    ------
    KeyError
        If a name is missing or unknown.
    """
    unknown = set(values) - set(PARAMETER_NAMES)
    if unknown:
        raise KeyError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
    missing = [name for name in PARAMETER_NAMES if name not in values]
    if missing:
        raise KeyError(f"missing parameter(s): {', '.join(missing)}")
    return np.array([float(values[name]) for name in PARAMETER_NAMES])


def theta_to_mapping(theta: Sequence[float] | np.ndarray) -> dict[str, float]:
    """A name-to-value mapping from a parameter vector in Table 1 order."""
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (N_PARAMETERS,):
        raise ValueError(f"expected {N_PARAMETERS} parameters, got shape {theta.shape}")
    return {name: float(value) for name, value in zip(PARAMETER_NAMES, theta, strict=True)}
