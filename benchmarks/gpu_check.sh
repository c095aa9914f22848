#!/usr/bin/env bash
# The GPU check in one call (about 6 minutes at most): headless MuJoCo, an overall timeout; arguments pass through.
cd "$(dirname "$0")/.." && MUJOCO_GL=egl exec timeout "${GPU_CHECK_TIMEOUT:-540}" "${PYTHON:-python}" -m benchmarks.gpu_check "$@"
