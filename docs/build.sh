#!/usr/bin/env bash
# Builds the documentation site into docs/_build/html, warnings as errors, every internal
# reference checked (nitpicky), the commands' real outputs made first (docs/generate.py) and
# the notebooks executed with small budgets.
# Usage: bash docs/build.sh   (from the project root, in the venv with the docs extra, or with
# PYTHON set to its python)
set -euo pipefail
cd "$(dirname "$0")"
python="${PYTHON:-python}"
export MPLBACKEND=Agg
export LPM_EPOCHS="${LPM_EPOCHS:-20}"
# The notebooks look for the exports beside the checkout and fall back to the embedded data.
export LPM_NHTSA_DIR="${LPM_NHTSA_DIR:-$(cd .. && pwd)/../shared/nhtsa}"
"$python" generate.py
"$python" figures.py
rm -rf notebooks && mkdir notebooks && cp ../notebooks/*.ipynb notebooks/
"$python" -m sphinx -W --keep-going -n -b html . _build/html
"$python" check_links.py _build/html
