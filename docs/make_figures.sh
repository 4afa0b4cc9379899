#!/usr/bin/env bash
# Regenerates the README's pictures from real outputs of the lpm commands (about two minutes).
# Usage: bash docs/make_figures.sh   (from the project root; uses .venv/bin/lpm, or $LPM)
set -euo pipefail
nhtsa="${LPM_NHTSA_DIR:-../shared/nhtsa}"
lpm="${LPM:-.venv/bin/lpm}"
work="$(mktemp -d)"
lpm() { "$lpm" "$@"; }
lpm preprocess "$nhtsa/v10146" --out "$work/pre" > /dev/null
lpm simulate paper --v0 48.3 --out "$work/paper_48.3.csv" > /dev/null
lpm identify --out "$work/id" > /dev/null 2>&1
lpm identify "$nhtsa/v10146" --out "$work/real" > /dev/null 2>&1
lpm sensitivity "$work/id/model.json" --v0 29.9 --out "$work/sen" > /dev/null
lpm discover --out "$work/dis" > /dev/null 2>&1
cp "$work/pre/v10146.png" docs/img/preprocess_v10146.png
cp "$work/paper_48.3.png" docs/img/simulate_paper_48.3.png
cp "$work/id/fig3_taurus_29.9.png" docs/img/identify_fig3_verification.png
cp "$work/real/barrier_v10146.png" docs/img/identify_barrier_v10146.png
cp "$work/sen/correlation.png" docs/img/sensitivity_correlation.png
cp "$work/dis/force_crush_loops.png" docs/img/discover_loops.png
rm -rf "$work"
