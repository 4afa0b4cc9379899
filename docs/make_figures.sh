#!/usr/bin/env bash
# Regenerates the README's pictures from real outputs of the lpm commands (about ten minutes,
# most of it the coverage study).
# Usage: bash docs/make_figures.sh   (from the project root; uses .venv/bin/lpm and
# .venv/bin/python, or $LPM and $PYTHON)
set -euo pipefail
nhtsa="${LPM_NHTSA_DIR:-../shared/nhtsa}"
lpm="${LPM:-.venv/bin/lpm}"
python="${PYTHON:-.venv/bin/python}"
work="$(mktemp -d)"
lpm() { "$lpm" "$@"; }
lpm preprocess "$nhtsa/v10146" --out "$work/pre" > /dev/null
lpm simulate paper --v0 48.3 --out "$work/paper_48.3.csv" > /dev/null
lpm identify --out "$work/id" > /dev/null 2>&1
lpm identify "$nhtsa/v10146" --out "$work/real" > /dev/null 2>&1
lpm sensitivity "$work/id/model.json" --v0 29.9 --out "$work/sen" > /dev/null
lpm discover --out "$work/dis" > /dev/null 2>&1
lpm simulate "$work/id/model.json" --v0 40 --scale k1_s=0.5 --set c1_s=15000 \
    --out "$work/var/v40.csv" > /dev/null
lpm predict "$work/id/model.json" --v0 10 15.5 20 25 29.9 35 40 48.3 56 64 \
    --out "$work/pred" > /dev/null 2>&1
lpm identify data/virtual_taurus/taurus_15.5 data/virtual_taurus/taurus_32.4 --dt 0.0005 \
    --out "$work/id2" > /dev/null 2>&1
lpm predict "$work/id2/model.json" --v0 10 20 29.9 48.3 56 --out "$work/pred2" > /dev/null 2>&1
lpm design "$work/id/model.json" --v0 40 56 --minimize peak --max-crush 0.46 \
    --vary k1_s k2_s k3_s k4_s c1_s c2_s --out "$work/des" > /dev/null 2>&1
lpm design "$work/id/model.json" --v0 40 56 --minimize olc --max-crush 0.46 --max-peak 40 \
    --vary k1_s k2_s k3_s k4_s c1_s c2_s --out "$work/des_olc" > /dev/null 2>&1
"$python" benchmarks/bench_coverage.py --family development --series 24 \
    --figure docs/img/predict_coverage.png \
    > /dev/null 2>&1
cp "$work/pre/v10146.png" docs/img/preprocess_v10146.png
cp "$work/paper_48.3.png" docs/img/simulate_paper_48.3.png
cp "$work/id/fig3_taurus_29.9.png" docs/img/identify_fig3_verification.png
cp "$work/real/barrier_v10146.png" docs/img/identify_barrier_v10146.png
cp "$work/sen/correlation.png" docs/img/sensitivity_correlation.png
cp "$work/dis/force_crush_loops.png" docs/img/discover_loops.png
cp "$work/var/v40.png" docs/img/simulate_variant.png
cp "$work/pred/predictions.png" docs/img/predict_bands.png
cp "$work/pred2/predictions.png" docs/img/predict_two_speeds.png
cp "$work/des/design.png" docs/img/design_peak.png
cp "$work/des_olc/design.png" docs/img/design_olc_cap.png
rm -rf "$work"
