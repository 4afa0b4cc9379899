"""Settings of the algorithms, as self-validating dataclasses.

Defaults are those of the crash paper (Klausen et al., ESV 2015): n = 25, beta0 = 1,
alpha0 = 0.01, delta = 0.99931, HMCR = 0.85, PAR = 0.3, bw = 0.02. Every length (alpha, bw,
distances) is measured in the search box normalised to [0, 1] per dimension.
"""

from __future__ import annotations

from dataclasses import dataclass


def _check_probability(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value}")


def _check_population(size: int) -> None:
    if int(size) != size or size < 2:
        raise ValueError(f"population_size must be an integer >= 2, got {size}")


def _check_positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    if not (value >= 0.0 if allow_zero else value > 0.0):
        bound = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be {bound}, got {value}")


@dataclass(frozen=True)
class FireflyOptions:
    """Firefly algorithm (Yang 2008) settings.

    Attributes
    ----------
    population_size : int
        Number of fireflies n (default 25).
    beta0 : float
        Attractiveness at distance 0 (default 1).
    gamma : float
        Light absorption coefficient (default 1). Yang leaves it open; with distances normalised as
        below, r lies in [0, 1] whatever the dimension, so gamma = 1 gives attractiveness
        between exp(-1) = 0.37 and 1: strong but distance-aware attraction.
    alpha0 : float
        Initial random step, a fraction of each range (default 0.01).
    delta : float
        Per-epoch decay of the random step, alpha <- delta alpha (default 0.99931).
    normalise_distance : bool
        Divide the distance in the unit box by sqrt(D), so that gamma means the same in
        every dimension (default True); False uses the plain distance in the unit box.
    greedy : bool
        Keep a moved firefly only if it improved (default False: Yang's original always moves; the
        best point ever seen is kept by the run in any case).
    """

    population_size: int = 25
    beta0: float = 1.0
    gamma: float = 1.0
    alpha0: float = 0.01
    delta: float = 0.99931
    normalise_distance: bool = True
    greedy: bool = False

    def __post_init__(self) -> None:
        _check_population(self.population_size)
        _check_positive("beta0", self.beta0, allow_zero=True)
        _check_positive("gamma", self.gamma, allow_zero=True)
        _check_positive("alpha0", self.alpha0, allow_zero=True)
        if not 0.0 < self.delta <= 1.0:
            raise ValueError(f"delta must be in (0, 1], got {self.delta}")


@dataclass(frozen=True)
class HarmonyOptions:
    """Harmony Search (Geem, Kim and Loganathan 2001) settings.

    Attributes
    ----------
    population_size : int
        Harmony memory size, the crash paper's n (default 25).
    hmcr : float
        Harmony memory considering rate (default 0.85).
    par : float
        Pitch adjusting rate (default 0.3).
    bw : float
        Bandwidth of the pitch adjustment, a fraction of each range (default 0.02).
    improvisations_per_epoch : int or None
        New harmonies per epoch (default None: the memory size, so an epoch costs what a Firefly
        epoch costs). Geem improvises one at a time; here a batch is improvised from the memory at
        the start of the epoch and then offered, one by one, to replace the worst member.
    """

    population_size: int = 25
    hmcr: float = 0.85
    par: float = 0.3
    bw: float = 0.02
    improvisations_per_epoch: int | None = None

    def __post_init__(self) -> None:
        _check_population(self.population_size)
        _check_probability("hmcr", self.hmcr)
        _check_probability("par", self.par)
        _check_positive("bw", self.bw, allow_zero=True)
        if self.improvisations_per_epoch is not None and self.improvisations_per_epoch < 1:
            raise ValueError("improvisations_per_epoch must be at least 1")


@dataclass(frozen=True)
class HybridOptions:
    """Hybrid Firefly / Harmony Search (Guo, Wang, Wang and Wang 2013) settings.

    Firefly settings as in :class:`FireflyOptions`, Harmony Search mutation settings as in
    :class:`HarmonyOptions`.
    """

    population_size: int = 25
    beta0: float = 1.0
    gamma: float = 1.0
    alpha0: float = 0.01
    delta: float = 0.99931
    normalise_distance: bool = True
    greedy: bool = False
    hmcr: float = 0.85
    par: float = 0.3
    bw: float = 0.02

    def __post_init__(self) -> None:
        self.firefly()
        self.harmony()

    def firefly(self) -> FireflyOptions:
        """The Firefly part."""
        return FireflyOptions(
            self.population_size,
            self.beta0,
            self.gamma,
            self.alpha0,
            self.delta,
            self.normalise_distance,
            self.greedy,
        )

    def harmony(self) -> HarmonyOptions:
        """The Harmony Search mutation part."""
        return HarmonyOptions(self.population_size, self.hmcr, self.par, self.bw)
