#!/usr/bin/env bash
# The README's main job: OT+ADS vs OT on door-unlock-v3 (state observations, CPU), then plots.
# A few minutes on a laptop CPU; results in runs/ (these two runs are restarted on every call),
# demos in demos/ (generated when missing).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
for method in ot-ads ot; do
  "$PY" -m examples.train --task door-unlock-v3 --method "$method" --obs state --frames 20000 \
    --eval-freq 2000 --eval-episodes 5 --seed 1 --logdir runs --overwrite "$@"
done
"$PY" -m examples.plot runs
