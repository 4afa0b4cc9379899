"""A weak prior on the end of each curve, appended to the residuals of the Ipopt stage.

Every node of the paper's curves is a fraction of Cest(v0), and Cest goes through the peak crush
of each identification test, so those tests reach the end of a curve (the last few tenths of a
per cent of Cest) only in the last samples before their peak. A crash at another speed peaks
where Cest's exponential puts it only approximately, so it runs into whatever the curve does
there; a fit free to raise the last height there predicts such a crash's rebound badly (the
measurements are on the decisions page, "The end prior").

For each curve (spring: p2_s, k3_s, k4_s; damper: p4_s, c3_s, c4_s) the residual is

    r = sqrt(w) (h4 - h3) / (h4 + h3) * share / (1 - p + share)

the relative change of the last segment's height (in [-1, 1]) times the part of the last
segment that lies within the last ``share`` of Cest (1 when the node is at Cest, about
share / (1 - p) for a long segment). It is zero for a flat end, unchanged along the model's
flat directions (a ratio of heights of one curve) and finite everywhere in the box (no
barrier). The weight ``w`` is stated physically: a curve whose last height doubles at Cest
(r^2 = w / 9) costs as much Etot as an rms displacement miss of ``rms_mm`` over every
identification test (``E_n = 1000 rms^2`` per test, Eq. 9).

Where Cest is identified, the curves' end may lie beyond every crash, and then Cest times a
factor (the breakpoints' fractions divided by it, the last heights moved to keep the last
slopes) gives the same crashes: a direction the data cannot fix. Each identified Cest adds

    r = sqrt(w_c) (C - low) / (high - low)

(``low``, ``high`` its bounds: the curve through the measured crushes and the top of its
range), which picks the answer whose curves end nearest the measured crushes along that
direction; ``w_c`` states that Cest at the top of its range costs the Etot of an rms
displacement miss of ``cest_prior_mm`` over every identification test
(:class:`lpm.fit.local_stage.LocalOptions`).
"""

from __future__ import annotations

import numpy as np

# (node, height before, last height) of each curve's last segment.
END_SEGMENTS = (("p2_s", "k3_s", "k4_s"), ("p4_s", "c3_s", "c4_s"))
# The share of Cest the identification crashes cover only in the last two model steps before
# their peak: a (2 dt)^2 / 2 = 0.9 mm at 30 g and 1.25 ms, 0.2-0.6 % of a Cest of 0.16-0.39 m
# (how it was chosen: the decisions page, "The end prior").
END_SHARE = 0.003
# r^2 / w of a last height doubling at Cest: ((2 - 1) / (2 + 1))^2.
DOUBLING = 1.0 / 9.0


def rms_miss_etot(rms_mm: float, n_tests: int) -> float:
    """Etot (Eq. 8) of a constant displacement miss of ``rms_mm`` [mm] over ``n_tests`` tests."""
    return n_tests * 1000.0 * (rms_mm / 1000.0) ** 2


def prior_weight(rms_mm: float, n_tests: int) -> float:
    """w such that a curve whose last height doubles at Cest costs the Etot of an rms
    displacement miss of ``rms_mm`` [mm] over ``n_tests`` tests."""
    return rms_miss_etot(rms_mm, n_tests) / DOUBLING


class EndPrior:
    """The prior's residuals and their exact Jacobian in every parameter of a model.

    Parameters
    ----------
    names : list of str
        Every parameter's name (the 18 of the paper first, then any identified Cest).
    weight : float
        w (Etot units, see :func:`prior_weight`); 0 for no residual on the last heights.
    cest_ends : sequence of (int, float, float)
        Each identified Cest: its index in ``names`` and its bounds [m].
    cest_weight : float
        w_c (Etot units, see :func:`rms_miss_etot`).
    """

    def __init__(
        self,
        names: list[str],
        weight: float,
        cest_ends: tuple[tuple[int, float, float], ...] = (),
        cest_weight: float = 0.0,
    ) -> None:
        if not weight >= 0 or not cest_weight >= 0 or not (weight > 0 or cest_weight > 0):
            raise ValueError("the prior's weights must be non-negative, one of them positive")
        self.weight = float(weight)
        self.cest_weight = float(cest_weight)
        self.n_parameters = len(names)
        self.indices = (
            [tuple(names.index(n) for n in segment) for segment in END_SEGMENTS]
            if weight > 0
            else []
        )
        self.cest_ends = tuple(cest_ends) if cest_weight > 0 else ()

    def __call__(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (one per curve end, then one per identified Cest) and their Jacobian (rows,
        parameters) at every parameter's value."""
        values = np.asarray(values, dtype=float)
        root = np.sqrt(self.weight)
        n_ends = len(self.indices)
        r = np.zeros(n_ends + len(self.cest_ends))
        jac = np.zeros((r.size, self.n_parameters))
        for row, (index, low, high) in enumerate(self.cest_ends, start=n_ends):
            scale = np.sqrt(self.cest_weight) / (high - low)
            r[row] = scale * (values[index] - low)
            jac[row, index] = scale
        for row, (node, before, last) in enumerate(self.indices):
            p, a, b = values[node], values[before], values[last]
            total = a + b
            if total <= 0:  # both heights zero: a flat end
                continue
            change = (b - a) / total
            share = END_SHARE / (1.0 - p + END_SHARE)
            r[row] = root * change * share
            jac[row, before] = root * share * (-2.0 * b / total**2)
            jac[row, last] = root * share * (2.0 * a / total**2)
            jac[row, node] = root * change * END_SHARE / (1.0 - p + END_SHARE) ** 2
        return r, jac

    def value(self, values: np.ndarray) -> float:
        """The prior's contribution to the objective, sum r^2 (Etot units)."""
        r, _ = self(values)
        return float(r @ r)
