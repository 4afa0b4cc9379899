"""The decision rules of discovery: when a candidate effect is accepted, which accepted one is
added, when the search goes on, and when the final model mispredicts a crash it has not seen.
One object holds every setting (:class:`DecisionRules`); each setting's evidence is on the
decisions page of the documentation (docs/decisions/discovery-rules.md)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lpm.analysis.floor import Floor
from lpm.analysis.predict import predict
from lpm.fit.effect_fit import EffectFitResult
from lpm.fit.identify import IdentificationResult, verification_error
from lpm.model.vehicle import VehicleModel
from lpm.signal.metrics import pulse_metrics


@dataclass
class Candidate:
    """One refitted effect of one step and the rules it met or failed."""

    effect: str
    fit: EffectFitResult
    verification: list[float]
    score: float
    verdict: str = "rejected"
    reasons: list[str] = field(default_factory=list)

    @property
    def objective(self) -> float:
        """Etot of the refit."""
        return self.fit.objective

    @property
    def base_objective(self) -> float:
        """Etot of the model it extends."""
        return self.fit.base_objective

    @property
    def parameters(self) -> dict[str, float]:
        """The refitted effects' parameters."""
        return dict(self.fit.model.effect_parameters)


@dataclass(frozen=True)
class DecisionRules:
    """Every setting discovery decides by, each with its meaning.

    Attributes
    ----------
    min_shrink : float
        The share of the gap above the floor a candidate must close to be accepted.
    floor_margin : float
        Within this multiple of the floor a fit leaves nothing for an effect to explain.
    equal_candidates_ratio : float
        Accepted candidates within this ratio of the lowest Etot are equally good fits; of
        them the best prediction of the verification tests is added.
    verification_tolerance : float
        A candidate may predict the verification tests at most this many times worse (E) than
        the model it extends.
    verification_refusal_rms_m : float
        The final model must predict every verification record within this rms displacement
        [m] for the verdict ``explained`` (or ``none``).
    """

    min_shrink: float = 0.7
    floor_margin: float = 8.0
    equal_candidates_ratio: float = 1.25
    verification_tolerance: float = 2.0
    verification_refusal_rms_m: float = 0.02

    def judge(
        self,
        name: str,
        fit: EffectFitResult,
        gap: float,
        floor: Floor,
        verification: list[float],
        base_verification: list[float],
        inactive: list[str],
    ) -> Candidate:
        """A candidate with every rule it fails, in words with the numbers; ``inactive``: why its
        effects do not act as they describe in the refitted crashes
        (:meth:`lpm.model.effects.Effect.inactive`), each a failed rule."""
        reasons = list(inactive)
        above = gap - floor.total
        closed = (gap - fit.objective) / above if above > 0 else 0.0
        if closed < self.min_shrink:
            reasons.append(
                f"closes {round(100 * closed)} % of the gap above the floor (Etot {gap:.3g} -> "
                f"{fit.objective:.3g}, floor {floor.total:.3g}); at least "
                f"{100 * self.min_shrink:.0f} % needed"
            )
        if base_verification and sum(verification) > self.verification_tolerance * sum(
            base_verification
        ):
            reasons.append(
                f"predicts the verification tests with E {sum(verification):.3g}, more than "
                f"{self.verification_tolerance:g} times the current model's "
                f"{sum(base_verification):.3g}"
            )
        if gap < self.floor_margin * floor.total and self.floor_margin * fit.objective > gap:
            reasons.append(
                f"the current model is already within {self.floor_margin:g} times the floor "
                f"(Etot {gap:.3g}, floor {floor.total:.3g}) and this candidate's Etot "
                f"{fit.objective:.3g} is more than 1/{self.floor_margin:g} of it "
                f"({gap / self.floor_margin:.3g}): not beyond the margin of a fit with the effect"
            )
        if not fit.no_worse:
            reasons.append(
                f"ends worse than the model it extends (Etot {fit.objective:.4g} against "
                f"{fit.base_objective:.4g})"
            )
        score = fit.objective / floor.total if floor.total > 0 else float("inf")
        return Candidate(name, fit, verification, score, "rejected", reasons)

    def search_on(self, gap: float, floor: Floor, added: bool) -> bool:
        """Whether another round is run: before any effect is added, while the gap is at least
        ``floor_margin`` times the floor (within it nothing is left to explain); once the data
        have shown a missing effect, while the fit is above the floor itself (a first effect added
        in a wrong basin, or a second effect still missing, can leave less than the margin)."""
        return gap >= (1.0 if added else self.floor_margin) * floor.total

    def choose(self, accepted: list[Candidate]) -> Candidate | None:
        """The candidate added among the accepted ones: of those within
        ``equal_candidates_ratio`` of the lowest Etot, the best prediction of the verification
        tests (the lowest Etot without them); the others get their reason."""
        if not accepted:
            return None
        best = min(c.objective for c in accepted)
        equal = [c for c in accepted if c.objective <= self.equal_candidates_ratio * best]
        chosen = min(equal, key=lambda c: (sum(c.verification), c.objective))
        for c in accepted:
            if c is chosen:
                continue
            if c in equal:
                c.reasons.append(
                    f"as good a fit as {chosen.effect} (Etot {c.objective:.3g} against "
                    f"{chosen.objective:.3g}) but predicts the verification tests worse (E "
                    f"{sum(c.verification):.3g} against {sum(chosen.verification):.3g})"
                )
            else:
                c.reasons.append(
                    f"{chosen.effect} closes more (Etot {chosen.objective:.3g} against "
                    f"{c.objective:.3g})"
                )
        return chosen

    def mispredicted(self, result: IdentificationResult, model: VehicleModel) -> list[dict]:
        """The verification crashes the model mispredicts: their measured maximum crush outside
        the model's 95 % band at their speed (:func:`lpm.analysis.predict.predict`, estimated
        from the identification tests as ``lpm predict`` estimates it), or their record missed
        by more than ``verification_refusal_rms_m`` rms. Each with its ``test``,
        ``impact_speed_kmh``, ``measured_max_crush_m``, ``predicted_max_crush_m``, ``band_m``,
        ``outside_band`` and ``rms_miss_m`` (from E, Eq. 9: sqrt(E / 1000)). A crash whose band
        or measured crush is not finite (a record that ends before the car stops) is judged by
        its record alone."""
        if not result.verification:
            return []
        metrics = [pulse_metrics(d.done.native) for d in result.identification]
        speeds = [d.done.test.impact_speed_kmh for d in result.verification]
        predictions = predict(
            model, speeds, result.measured(), measured_metrics=metrics
        ).predictions
        errors = verification_errors(result, model)
        mispredicted = []
        for data, speed, prediction, error in zip(
            result.verification, speeds, predictions, errors, strict=True
        ):
            crush = pulse_metrics(data.done.native).max_crush_m
            low, high = prediction.low("max_crush_m"), prediction.high("max_crush_m")
            outside_band = bool(
                np.all(np.isfinite([crush, low, high])) and not low <= crush <= high
            )
            rms_miss_m = float(np.sqrt(error / 1000.0))
            if outside_band or rms_miss_m > self.verification_refusal_rms_m:
                mispredicted.append(
                    {
                        "test": data.name,
                        "impact_speed_kmh": float(speed),
                        "measured_max_crush_m": float(crush),
                        "predicted_max_crush_m": float(prediction.metrics.max_crush_m),
                        "band_m": [float(low), float(high)],
                        "outside_band": outside_band,
                        "rms_miss_m": rms_miss_m,
                    }
                )
        return mispredicted

    def mispredicted_text(self, entry: dict) -> str:
        """Why a verification crash of :func:`verification_mispredicted` is mispredicted, in words
        with its numbers."""
        low, high = entry["band_m"]
        crush = (
            f"its measured maximum crush, {1e3 * entry['measured_max_crush_m']:.1f} mm, lies "
            f"outside the final model's 95 % band, {1e3 * low:.1f}-{1e3 * high:.1f} mm (predicted "
            f"{1e3 * entry['predicted_max_crush_m']:.1f} mm)"
        )
        record = (
            f"the final model misses its record by {1e3 * entry['rms_miss_m']:.0f} mm rms, more "
            f"than {1e3 * self.verification_refusal_rms_m:.0f} mm"
        )
        reasons = [crush] if entry["outside_band"] else []
        if entry["rms_miss_m"] > self.verification_refusal_rms_m:
            reasons.append(record)
        return f"{entry['test']} ({entry['impact_speed_kmh']:g} km/h): " + "; ".join(reasons)


DEFAULT_RULES = DecisionRules()


def verification_errors(result: IdentificationResult, model) -> list[float]:
    """E of every verification test for a model (with or without an effect)."""
    return [verification_error(model, data) for data in result.verification]
