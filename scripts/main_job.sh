#!/usr/bin/env bash
# The README's main job: OT+ADS vs OT on door-unlock-v3 (state observations, CPU), the two runs side by
# side (one process each), then the report and the plots. Results in runs/main/ (a finished run is kept:
# call again to get the report without retraining, or delete runs/main to start over); demos in demos/
# (recorded when missing). Extra arguments go to every examples.train call.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
DEMOS=demos/door-unlock-v3-state.npz
[ -f "$DEMOS" ] || "$PY" -m examples.generate_demos --task door-unlock-v3 --num-demos 10 --obs state --out "$DEMOS"
"$PY" -m benchmarks.sweep --tasks door-unlock-v3 --methods ot-ads ot --seeds 1 --frames 100000 --jobs 2 \
  --logdir runs/main -- --eval-freq 10000 --eval-episodes 10 --demo-dir demos "$@"
"$PY" -m benchmarks.report runs/main --reps 1000 --compare benchmarks/results/study_utd1 > /dev/null
"$PY" -m examples.plot runs/main
echo "report: runs/main/report.md, curves: runs/main/curves_*.png, runs/main/plots/*.png" >&2
