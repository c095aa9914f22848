"""The budget rule of the ceiling pilot, against its literal statement on random curves; the CLI on a directory."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks import report
from benchmarks.budget import budget, cut_at_budgets, main, read_budgets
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


def _run(root, task, method, seed, frames, planned):
    directory = root / task / method / f"seed{seed}"
    directory.mkdir(parents=True)
    write_eval_csv(directory / "eval.csv", [{"frames": f, "success_rate": min(1.0, f / 10_000)} for f in frames])
    config = {"total_agent_steps": planned // 2, "frames_per_agent_step": 2, "args": {}}
    (directory / "config.json").write_text(json.dumps(config))
    (directory / "last_eval.gif").write_bytes(b"GIF89a")
    return directory


def test_read_budgets_refuses_what_is_not_a_budgets_file(tmp_path):
    path = tmp_path / "budgets.json"
    path.write_text(json.dumps({"budgets": {"a-v3": {"frames": 3000}, "b-v3": {"frames": None}}}))
    assert read_budgets(path) == {"a-v3": 3000, "b-v3": None}
    for bad in ({"a-v3": {"frames": 3000}}, {"budgets": {"a-v3": {"frames": -5}}}, {"budgets": [1]}):
        path.write_text(json.dumps(bad))
        with pytest.raises(ValueError, match="budgets.json"):
            read_budgets(path)
    with pytest.raises(ValueError, match="python -m benchmarks.budget"):
        read_budgets(tmp_path / "missing.json")


def test_a_study_report_reads_the_pilots_run_up_to_the_budget(tmp_path):
    """The pilot's env run (to 6000 frames) is cut at B = 4000 and joins the study's seeds; a task without a
    budget is left out; the cut run is not 'short', and its video (after B) is not shown."""
    study, pilot = tmp_path / "study", tmp_path / "pilot"
    cut = _run(pilot, "a-v3", "env", 1, range(1000, 6001, 1000), 6000)
    _run(pilot, "z-v3", "env", 1, [1000, 2000], 2000)  # no budget: left out
    kept = _run(study, "a-v3", "env", 2, range(1000, 4001, 1000), 4000)
    for method in ("ot", "ot-ads"):
        _run(study, "a-v3", method, 1, range(1000, 4001, 1000), 4000)
    budgets = tmp_path / "budgets.json"
    budgets.write_text(json.dumps({"budgets": {"a-v3": {"frames": 4000}, "z-v3": {"frames": None}}}))
    summary = report.main([str(study), str(pilot), "--budgets", str(budgets), "--reps", "20", "--out", str(study)])
    assert summary["budgets"] == {"file": str(budgets), "frames": {"a-v3": 4000}, "left_out": ["z-v3"]}
    assert {e["task"] for e in summary["table"]} == {"a-v3"} and summary["short"] == []
    (env,) = [e for e in summary["table"] if e["method"] == "env"]
    assert env["seeds"] == [1, 2] and env["final_success"]["per_seed"] == pytest.approx([0.3, 0.3])
    shown = {m["seed"] for m in summary["media"] if m["method"] == "env"}
    assert shown == {2} and kept.is_dir() and cut.is_dir()
    text = (study / "report.md").read_text()
    assert text.startswith("Every run is read up to its task's budget") and "Left out (no budget): z-v3." in text
    budgets.write_text("{}")
    with pytest.raises(SystemExit):
        report.main([str(study), "--budgets", str(budgets)])


def test_cut_at_budgets_keeps_uncut_runs_as_they_are():
    from pathlib import Path

    from examples.runs import Run

    rows = tuple({"frames": f, "success_rate": 0.0} for f in (1000, 2000, 3000))
    whole, long = (Run("a-v3", "ot", s, Path(f"s{s}"), rows) for s in (1, 2))
    late = Run("a-v3", "ot", 3, Path("s3"), tuple({**r, "frames": r["frames"] + 5000} for r in rows))
    kept, left_out = cut_at_budgets([whole, late], {"a-v3": 3000})
    assert kept == [whole] and kept[0] is whole and left_out == []  # late has no evaluation up to B
    (short,), _ = cut_at_budgets([long], {"a-v3": 2000})
    assert [r["frames"] for r in short.rows] == [1000, 2000]
    assert cut_at_budgets([whole], {}) == ([], ["a-v3"])


def test_a_run_that_diverged_after_the_budget_is_not_failed_up_to_it(tmp_path):
    """failed.json after B (with or without evaluations after B) is not a divergence within B; at or before B,
    or where failed.json does not say where, it is."""
    from examples.runs import Run

    rows = tuple({"frames": f, "success_rate": 0.5} for f in (1000, 2000, 3000))

    def run(seed, failed_at, last=3000):
        directory = tmp_path / f"s{seed}"
        directory.mkdir()
        if failed_at is not None:
            (directory / "failed.json").write_text(json.dumps({"reason": "nan", "frames": failed_at}))
        else:
            (directory / "failed.json").write_text("not json")
        return Run("a-v3", "ot", seed, directory, tuple(r for r in rows if r["frames"] <= last), failed=True)

    later_evals, later_file, at_budget, unsaid = (
        run(1, 3500),
        run(2, 2500, last=2000),
        run(3, 2000, last=2000),
        run(4, None, last=2000),
    )
    kept, _ = cut_at_budgets([later_evals, later_file, at_budget, unsaid], {"a-v3": 2000})
    assert [r.failed for r in kept] == [False, False, True, True]
    assert [len(r.rows) for r in kept] == [2, 2, 2, 2]
    assert kept[2] is at_budget and kept[3] is unsaid  # nothing about them changed
    assert report.failed_runs(kept) == [
        {"task": "a-v3", "method": "ot", "seed": s, "last_frames": 2000} for s in (3, 4)
    ]
