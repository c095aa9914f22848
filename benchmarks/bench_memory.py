"""Peak memory of a run's demo features: training wrapper, evaluation wrapper and progress recognizer.

For each feature size (state vector, the newest 84 px frame, a raw 224 px view, ResNet-50 layer4
features of a 224 px view) a fresh process builds what ``examples.train`` builds from 10 demos of
64 frames: the training env's ``ADSRewardWrapper``, the evaluation env's (sharing the first one's
features where the code supports it), and the recognizer's reference table; then relabels one
episode. It reports the process's peak resident memory (``ru_maxrss``) above the same process
before the demos existed, next to the size of one float32 copy of the features.

Usage::

    python -m benchmarks.bench_memory [--out benchmarks/results/bench_memory.json]
"""

from __future__ import annotations

import argparse
import inspect
import json
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any

DEFAULT_OUT = Path("benchmarks/results/bench_memory.json")
CASES = {  # name -> feature dimension
    "state (39)": 39,
    "newest 84 px frame (21168)": 3 * 84 * 84,
    "raw 224 px view (150528)": 3 * 224 * 224,
    "ResNet-50 layer4 of 224 px (100352)": 2048 * 7 * 7,
}
N_DEMOS, LENGTH = 10, 64


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(dim: int) -> dict[str, Any]:
    """Build both wrappers and the recognizer on random features of ``dim`` values (in this process)."""
    import gymnasium as gym
    import numpy as np

    from ads_wrappers import ADSRewardWrapper

    class Frames(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            self.t = 0
            return np.zeros(dim, np.float32), {}

        def step(self, action):
            self.t += 1
            return np.full(dim, self.t, np.float32), 0.0, False, self.t >= LENGTH - 1, {}

    before = _peak_mb()
    rng = np.random.default_rng(0)
    demos = [rng.random((LENGTH, dim), dtype=np.float32) for _ in range(N_DEMOS)]
    metric = "euclidean" if dim <= 512 else "cosine"
    train = ADSRewardWrapper(Frames(), demos, metric=metric, on_unclaimed="ignore")
    shared = "rewarder" in inspect.signature(ADSRewardWrapper.__init__).parameters
    kwargs = {"rewarder": train.rewarder} if shared else {}
    evaluation = ADSRewardWrapper(Frames(), demos, metric=metric, on_unclaimed="ignore", **kwargs)
    train.make_recognizer()
    train.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = train.step(np.zeros(1, np.float32))
        done = term or trunc
    del evaluation
    return {"peak_above_start_mb": _peak_mb() - before, "float32_copy_mb": N_DEMOS * LENGTH * dim * 4 / 2**20}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_memory", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    from ads_wrappers.atomic import atomic_write_json
    from benchmarks.common import machine_info, print_table

    results = {}
    for name, dim in CASES.items():  # one fresh process per case: ru_maxrss only grows
        code = f"import json; from benchmarks.bench_memory import measure; print(json.dumps(measure({dim})))"
        out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
        results[name] = json.loads(out.strip().splitlines()[-1])
    rows = [
        [n, r["float32_copy_mb"], r["peak_above_start_mb"], r["peak_above_start_mb"] / r["float32_copy_mb"]]
        for n, r in results.items()
    ]
    table = print_table(["features", "one float32 copy (MB)", "peak above start (MB)", "copies"], rows)
    payload = {"machine": machine_info(), "demos": [N_DEMOS, LENGTH], "results": results, "table": table}
    atomic_write_json(args.out, payload)
    print(f"wrote {args.out}")
    return payload


if __name__ == "__main__":
    main()
