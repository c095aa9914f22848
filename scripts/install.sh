#!/usr/bin/env bash
# Create .venv and install the library with its Meta-World and test extras (CPU only).
# torch==2.13.0 first: on this project's machines it is a local CPU build; any other torch request
# would download a multi-GB CUDA build. Extra arguments are passed to the final pip install.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -d .venv ]; then
    # The environment takes about 3 GB (torch, MuJoCo, JAX); say so now rather than fail mid-install.
    free_mb=$(( $(df -Pk . | awk 'NR == 2 {print $4}') / 1024 ))
    if [ "$free_mb" -lt 4096 ]; then
        echo "install.sh: only $free_mb MB free on this disk; .venv needs about 3 GB and a test run about" \
            "0.5 GB of temporary files more. Free some space (or clone onto a larger disk) and run it again." >&2
        exit 1
    fi
    "$PY" -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip
python -m pip install -q "torch==2.13.0"
python -m pip install -q -e ".[metaworld,dev]" "$@"
python -c "import ads_wrappers, sb3_integration, metaworld, torch; print('installed: torch', torch.__version__)"
ads-train --help > /dev/null  # the console entry points (ads-train, ads-demos, ads-plot) are on PATH
