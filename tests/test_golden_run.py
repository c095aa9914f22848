"""A short OT+ADS training run whose evaluations are pinned: refactors must not change results.

``tests/data/golden_ot_ads.json`` holds the evaluation rows of this exact command. When a change is
*meant* to alter results (a fix in the rewards, the recognizer or the learner), regenerate it with
``python -m tests.test_golden_run`` and say so in the commit message.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("metaworld")

GOLDEN = Path(__file__).parent / "data" / "golden_ot_ads.json"
KEYS = ("frames", "success_rate", "env_reward_mean", "proxy_reward_mean", "gamma", "k")


def _args(root: Path) -> list[str]:
    return [
        "--task", "door-unlock-v3", "--method", "ot-ads", "--obs", "state", "--frames", "3000",
        "--eval-freq", "1000", "--eval-episodes", "2", "--learning-starts", "600", "--num-demos", "3", "--lr", "1e-4",
        "--train-freq", "2",
        "--seed", "3", "--demo-dir", str(root / "demos"), "--logdir", str(root / "runs"),
        "--checkpoint-freq", "0", "--no-save-buffer", "--no-progress",
    ]  # fmt: skip


def run_rows(root: Path) -> list[dict]:
    from examples.common import read_eval_csv
    from examples.train import main

    directory = main(_args(root))
    return [{key: row[key] for key in KEYS} for row in read_eval_csv(directory / "eval.csv")]


def test_ot_ads_evaluations_are_pinned(tmp_path):
    expected = json.loads(GOLDEN.read_text())
    got = run_rows(tmp_path)
    from examples.common import read_eval_csv

    full = read_eval_csv(tmp_path / "runs" / "door-unlock-v3" / "ot-ads" / "seed3" / "eval.csv")
    for row in full:  # Meta-World's sub-goal flags are logged at every evaluation
        assert 0.0 <= row["near_object_rate"] <= 1.0 and 0.0 <= row["grasp_rate"] <= 1.0
    assert len(got) == len(expected)
    for row, want in zip(got, expected):
        for key in KEYS:
            assert row[key] == pytest.approx(want[key], rel=1e-9, abs=1e-12), (key, row, want)


if __name__ == "__main__":  # regenerate the golden file
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        rows = run_rows(Path(tmp))
    GOLDEN.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {GOLDEN}: {rows}", file=sys.stderr)
