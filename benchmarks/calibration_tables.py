"""Tables and figure of a calibration run, re-made from its results file.

    python benchmarks/calibration_tables.py [RESULTS] [--out STEM]

Reads ``RESULTS`` (default ``benchmarks/results/calibration.json``, as written by
``benchmarks/bench_calibration.py``) and writes ``STEM.md`` and ``STEM.png`` (default: the
results file's name without ``.json``):

- the confusion matrix: the truth's class (clean, one effect, two effects, outside the library,
  data fault, fault removed by preprocessing) against the verdict discover gave (explained,
  ambiguous, none, unexplained; refused when the input was refused, failed when the task
  failed), with the share right per class, and the same by kind;
- the reliability table: the stated confidence in bins of width 0.1 against the share right in
  each bin (cases whose discovery.json gives no confidence are counted apart).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "calibration.json"
COLUMNS = ("explained", "ambiguous", "none", "unexplained", "refused", "failed")
CLASSES = (
    "clean",
    "one effect",
    "two effects",
    "outside the library",
    "data fault",
    "fault removed by preprocessing",
)
N_BINS = 10  # confidence bins of width 0.1


def outcome_column(row: dict) -> str:
    """The confusion matrix's column of a row."""
    if row.get("refused"):
        return "refused"
    verdict = row.get("verdict")
    return verdict if verdict in COLUMNS[:4] else "failed"


def confusion(rows: list[dict], key: str) -> dict[str, dict[str, int]]:
    """Counts by ``row[key]`` (the truth's class or kind) and outcome column, with ``right``."""
    table: dict[str, dict[str, int]] = {}
    for row in rows:
        counts = table.setdefault(row[key], dict.fromkeys((*COLUMNS, "right"), 0))
        counts[outcome_column(row)] += 1
        counts["right"] += bool(row["right"])
    return table


def reliability(rows: list[dict]) -> list[dict]:
    """Per confidence bin: its range, cases, mean stated confidence and share right."""
    stated = [r for r in rows if isinstance(r.get("confidence"), int | float)]
    bins = []
    # Bin k holds [k / 10, (k + 1) / 10); the last one holds 1.0 as well.
    confidences = np.array([r["confidence"] for r in stated], dtype=float)
    index = np.minimum(np.floor(confidences * N_BINS).astype(int), N_BINS - 1)
    for k in range(N_BINS):
        inside = [r for r, i in zip(stated, index, strict=True) if i == k]
        if inside:
            bins.append(
                {
                    "low": k / N_BINS,
                    "high": (k + 1) / N_BINS,
                    "cases": len(inside),
                    "mean_confidence": float(np.mean([r["confidence"] for r in inside])),
                    "share_right": float(np.mean([bool(r["right"]) for r in inside])),
                }
            )
    return bins


def _matrix_lines(table: dict, order: list[str], label: str) -> list[str]:
    lines = [
        f"| {label} | " + " | ".join(COLUMNS) + " | right |",
        "|---|" + "---|" * (len(COLUMNS) + 1),
    ]
    for name in order:
        counts = table[name]
        n = sum(counts[c] for c in COLUMNS)
        cells = " | ".join(str(counts[c]) for c in COLUMNS)
        share = f"{counts['right']} of {n} ({100 * counts['right'] / n:.0f} %)"
        lines.append(f"| {name} | {cells} | {share} |")
    return lines


def markdown(document: dict) -> str:
    """The tables as markdown."""
    rows = document["rows"]
    right = sum(bool(r["right"]) for r in rows)
    by_class = confusion(rows, "truth_class")
    by_kind = confusion(rows, "kind")
    classes = [c for c in CLASSES if c in by_class]
    kinds = sorted(by_kind)
    stated = [r for r in rows if isinstance(r.get("confidence"), int | float)]
    lines = [
        f"# Calibration of lpm discover: {', '.join(document['families'])}",
        "",
        f"{document['n_cases']} cases, lpm {document['lpm_version']} at commit "
        f"{document['commit']}, `lpm discover --cest {document.get('cest', 'measured')}`: "
        f"{right} right ({100 * right / max(len(rows), 1):.0f} %). "
        f"Scoring: {document['scoring']}",
        "",
        "## Confusion matrix (truth against verdict)",
        "",
        *_matrix_lines(by_class, classes, "truth"),
        "",
        "## By kind",
        "",
        *_matrix_lines(by_kind, kinds, "kind"),
        "",
        "## Reliability (stated confidence against the share right)",
        "",
    ]
    if stated:
        lines += [
            "| confidence | cases | mean stated | share right |",
            "|---|---|---|---|",
            *(
                f"| {b['low']:.1f}-{b['high']:.1f} | {b['cases']} | {b['mean_confidence']:.2f} "
                f"| {b['share_right']:.2f} |"
                for b in reliability(rows)
            ),
        ]
    lines += [
        "",
        f"{len(rows) - len(stated)} of {len(rows)} cases state no confidence "
        "(their discovery.json has none).",
    ]
    return "\n".join(lines) + "\n"


def figure(document: dict, path: Path) -> None:
    """The confusion matrix and the reliability diagram, side by side."""
    rows = document["rows"]
    by_class = confusion(rows, "truth_class")
    classes = [c for c in CLASSES if c in by_class]
    counts = np.array([[by_class[c][col] for col in COLUMNS] for c in classes], dtype=float)
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 5), gridspec_kw={"width_ratios": [1.4, 1]})
    shares = counts / counts.sum(axis=1, keepdims=True)
    left.imshow(shares, cmap="Blues", vmin=0, vmax=1, aspect="auto")
    for i, j in np.ndindex(counts.shape):
        if counts[i, j]:
            left.text(j, i, f"{int(counts[i, j])}", ha="center", va="center")
    left.set_xticks(range(len(COLUMNS)), COLUMNS, rotation=30, ha="right")
    left.set_yticks(range(len(classes)), classes)
    left.set_xlabel("verdict of lpm discover")
    left.set_ylabel("truth of the virtual crash series")
    left.set_title("Confusion matrix (cases; shade: share of the truth's row)")
    bins = reliability(rows)
    right.plot([0, 1], [0, 1], "k--", lw=1, label="perfectly calibrated")
    if bins:
        right.plot(
            [b["mean_confidence"] for b in bins],
            [b["share_right"] for b in bins],
            "o-",
            label="calibration cases",
        )
        for b in bins:
            right.annotate(
                f"{b['cases']}",
                (b["mean_confidence"], b["share_right"]),
                xytext=(4, 4),
                textcoords="offset points",
                fontsize=8,
            )
    else:
        right.text(0.5, 0.5, "no case states a confidence", ha="center", va="center")
    right.set(
        xlim=(0, 1),
        ylim=(0, 1),
        xlabel="stated confidence of the verdict (bin mean)",
        ylabel="share of verdicts right",
        title="Reliability (number of cases beside each bin)",
    )
    right.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Write STEM.md and STEM.png from the results file."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="?", type=Path, default=RESULTS)
    parser.add_argument("--out", type=Path, help="stem of the .md and .png (default: RESULTS')")
    args = parser.parse_args(argv)
    document = json.loads(args.results.read_text(encoding="utf-8"))
    stem = args.out or args.results.with_suffix("")
    stem.with_suffix(".md").write_text(markdown(document), encoding="utf-8")
    figure(document, stem.with_suffix(".png"))
    print(f"written {stem.with_suffix('.md')} and {stem.with_suffix('.png')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
