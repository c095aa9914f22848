"""Bring the outputs of an independent trial script (``trial_ads.py``, not in this repository) into the study layout.

The trial writes one JSON line per evaluation (``step``, ``frames``, ``success``, ``grasp``, ``near``,
``gamma``, ``k``). This writes them as ``OUT/TASK/trial-METHOD/seedK/eval.csv`` (plus a ``config.json``
naming the source), up to ``--max-frames``, so that ``benchmarks.report`` compares them with the
library's runs on equal budgets::

    python -m benchmarks.import_trial TRIAL_DIR/results/du_ads_s1.jsonl ... --task door-unlock-v3 \\
        --out benchmarks/results/study --max-frames 150066

File names must look like ``<anything>_<ads|ot>_s<seed>.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Sequence
from pathlib import Path

from examples.common import run_path, write_eval_csv, write_json

SOURCE = "trial_ads.py, an independent re-implementation (not in this repository)"
_NAME = re.compile(r"_(ads|ot)_s(\d+)\.jsonl$")


def convert(path: Path, task: str, out: Path, max_frames: int) -> Path:
    """Write one trial output file as a run directory; return it."""
    match = _NAME.search(path.name)
    if match is None:
        raise SystemExit(f"{path}: expected a name like du_ads_s1.jsonl")
    method = "trial-ot-ads" if match.group(1) == "ads" else "trial-ot"
    seed = int(match.group(2))
    rows = []
    for line in path.read_text().splitlines():
        rec = json.loads(line)
        if rec["frames"] > max_frames:
            break
        rows.append(
            {
                "frames": rec["frames"],
                "agent_steps": rec["step"],
                "success_rate": rec["success"],
                "gamma": rec["gamma"],
                "k": rec["k"],
                "grasp_rate": rec.get("grasp"),
                "near_object_rate": rec.get("near"),
            }
        )
    directory = run_path(out, task, method, seed)
    write_eval_csv(directory / "eval.csv", rows)
    write_json(
        directory / "config.json",
        {
            "source": SOURCE,
            "file": path.name,
            "max_frames": max_frames,
            "task": task,
            "seed": seed,
        },
    )
    return directory


def main(argv: Sequence[str] | None = None) -> list[Path]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.import_trial", description=__doc__.split("\n")[0])
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument("--task", required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--max-frames", type=int, default=150_066)
    args = parser.parse_args(argv)
    return [convert(p, args.task, args.out, args.max_frames) for p in args.files]


if __name__ == "__main__":
    for d in main():
        print(d)
