"""benchmarks.import_trial: an outside trial's JSON lines become run directories the report reads."""

from __future__ import annotations

import json

import pytest

from benchmarks import import_trial
from examples.common import read_eval_csv


def _write_trial(path, frames):
    lines = [
        {"step": f // 2, "frames": f, "success": 0.1 * i, "grasp": 0.5, "near": 1.0, "gamma": 0.95, "k": 10 + i}
        for i, f in enumerate(frames)
    ]
    path.write_text("\n".join(json.dumps(line) for line in lines) + "\n")


def test_converts_up_to_the_frame_budget(tmp_path):
    source = tmp_path / "du_ads_s3.jsonl"
    _write_trial(source, [10_000, 20_000, 30_000])
    (directory,) = import_trial.main([str(source), "--task", "door-unlock-v3", "--out", str(tmp_path / "out"),
                                      "--max-frames", "20000"])  # fmt: skip
    assert directory == tmp_path / "out" / "door-unlock-v3" / "trial-ot-ads" / "seed3"
    rows = read_eval_csv(directory / "eval.csv")
    assert [int(r["frames"]) for r in rows] == [10_000, 20_000]
    assert [int(r["k"]) for r in rows] == [10, 11]
    assert float(rows[1]["success_rate"]) == pytest.approx(0.1)
    config = json.loads((directory / "config.json").read_text())
    assert config["seed"] == 3 and config["file"] == "du_ads_s3.jsonl"
    assert "shared/" not in config["source"]


def test_refuses_a_name_without_method_and_seed(tmp_path):
    source = tmp_path / "results.jsonl"
    _write_trial(source, [10_000])
    with pytest.raises(SystemExit, match="du_ads_s1.jsonl"):
        import_trial.main([str(source), "--task", "t", "--out", str(tmp_path / "out")])
