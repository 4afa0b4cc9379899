"""The decision rules of discovery: the decision odds at which an effect is claimed and models
are separated, the margin within which the floor is known, and when the final model mispredicts
a crash it has not seen. One object holds every setting (:class:`DecisionRules`); each
setting's evidence is on the decisions page of the documentation
(docs/decisions/discovery-rules.md)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lpm.analysis.evidence import DECISION_ODDS
from lpm.analysis.predict import predict
from lpm.fit.effect_fit import EffectFitResult
from lpm.fit.identify import IdentificationResult, verification_error
from lpm.model.vehicle import VehicleModel
from lpm.signal.metrics import pulse_metrics


@dataclass
class Candidate:
    """One refitted effect of one step: its fit, its evidence among the step's compared models
    and why it was not compared, if it was not.

    ``verification`` (E of each verification test) is reported, never used to choose.
    ``log_evidence`` (with its ``evidence_fit`` and ``evidence_occam`` parts) and
    ``probability`` are those of :func:`lpm.analysis.selection.score_models`; ``uncertainty``
    is how far its log posterior odds against the best move when the effective samples are
    halved or doubled [nats]. ``verdict``: ``chosen``, ``not separable`` (within the decision
    odds of the chosen model), ``less probable`` or ``excluded`` (with ``reasons``).
    """

    effect: str
    fit: EffectFitResult
    verification: list[float]
    log_evidence: float = float("nan")
    evidence_fit: float = float("nan")
    evidence_occam: float = float("nan")
    probability: float = 0.0
    uncertainty: float = float("nan")
    verdict: str = "excluded"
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
    decision_odds : float
        Posterior odds at which the most probable model counts as separated from another (20:
        at least 20 times as probable given the data, at equal prior odds); models within them
        make the verdict ``ambiguous``.
    floor_margin : float
        How far the floor (what correct physics would leave, estimated at the baseline's
        values) is known: noise may leave up to this multiple of it. In the evidence the noise
        variance is held between the floor and this multiple (beyond it a fit's excess counts
        in full against it), and a final model beyond it is ``unexplained``.
    verification_refusal_rms_m : float
        After the choice, the final model must predict every verification record within this
        rms displacement [m] (and its maximum crush within the band) to confirm it; otherwise
        the verdict is ``unexplained``.
    """

    decision_odds: float = DECISION_ODDS
    floor_margin: float = 8.0
    verification_refusal_rms_m: float = 0.02

    @property
    def decision_probability(self) -> float:
        """The posterior probability of the decision odds against one other model: a confidence
        below it is low (the next test is proposed)."""
        return self.decision_odds / (1.0 + self.decision_odds)

    def excluded(self, fit: EffectFitResult, inactive: list[str]) -> list[str]:
        """Why a candidate's refit is not compared, in words with the numbers: an effect that
        does not act as it describes in its refitted crashes (``inactive``,
        :meth:`lpm.model.effects.Effect.inactive`), or a refit that ends worse than the model
        it extends (a search failure: every candidate is nested)."""
        reasons = list(inactive)
        if not fit.no_worse:
            reasons.append(
                f"ends worse than the model it extends (Etot {fit.objective:.4g} against "
                f"{fit.base_objective:.4g})"
            )
        return reasons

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
        """Why a verification crash of :meth:`mispredicted` is mispredicted, in words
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
