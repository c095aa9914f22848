"""The budget rule of the ceiling pilot, against its literal statement on random curves; the CLI on a directory."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.budget import budget, main
from examples.common import write_eval_csv


def literal_budget(success, frames, level=0.8, tolerance=0.1, cap=500_000):
    """PLAN.md's words: the first evaluation reaching ``level``; else the first from which the mean over the rest
    of the run stays within ``tolerance`` of the mean of the last three (none: the last evaluation); capped; no
    budget when the final is 0."""
    for f, s in zip(frames, success):
        if s >= level:
            return min(f, cap)
    final = sum(success[-3:]) / len(success[-3:])
    if final == 0:
        return None
    for i in range(len(success)):
        if all(abs(sum(success[j:]) / len(success[j:]) - final) <= tolerance + 1e-12 for j in range(i, len(success))):
            return min(frames[i], cap)
    return min(frames[-1], cap)  # no plateau within the pilot: its whole length


@settings(max_examples=200)
@given(st.lists(st.sampled_from([0.0, 0.1, 0.2, 0.3, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]), min_size=1, max_size=30))
def test_budget_matches_the_literal_rule(success):
    frames = [10_000 * (i + 1) for i in range(len(success))]
    rows = [{"frames": f, "success_rate": s} for f, s in zip(frames, success)]
    assert budget(rows, cap=200_000)["frames"] == literal_budget(success, frames, cap=200_000)


def test_cli_reads_the_env_runs_and_writes_json(tmp_path, capsys):
    for seed, curve in ((1, [0.0, 0.5, 0.9]), (2, [0.0, 0.3, 0.7])):
        run = tmp_path / "door-open-v3" / "env" / f"seed{seed}"
        run.mkdir(parents=True)
        write_eval_csv(run / "eval.csv", [{"frames": 10_000 * (i + 1), "success_rate": s} for i, s in enumerate(curve)])
    other = tmp_path / "door-open-v3" / "ot" / "seed1"
    other.mkdir(parents=True)
    write_eval_csv(other / "eval.csv", [{"frames": 10_000, "success_rate": 1.0}])  # not the ceiling: ignored
    result = main([str(tmp_path)])
    assert result["door-open-v3"]["frames"] == 30_000 and result["door-open-v3"]["seeds"] == 2  # mean 0.8 at 30k
    saved = json.loads((tmp_path / "budgets.json").read_text())
    assert saved["budgets"] == json.loads(json.dumps(result)) and saved["rule"]["level"] == 0.8
    assert "| door-open-v3 | 2 | 30,000 |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([str(tmp_path / "door-open-v3" / "ot")])


def test_no_evaluations_and_zero_ceiling():
    assert budget([])["frames"] is None
    zero = [{"frames": 10_000 * i, "success_rate": 0.0} for i in range(1, 6)]
    assert budget(zero) == {"frames": None, "rule": "final success 0: nothing learnable", "final_success": 0.0}
    late = [{"frames": 100_000 * i, "success_rate": s} for i, s in enumerate([0.0, 0.0, 0.0, 0.9], start=1)]
    assert budget(late, cap=300_000)["frames"] == 300_000 and "capped" in budget(late, cap=300_000)["rule"]
    assert np.isclose(budget(late)["final_success"], 0.3)
