"""``examples.runs``: finding and loading runs, grouping them, and the spread of a metric over seeds."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from examples.common import FAILED_FILE, EvalCsvError, fraction_arg, run_path, write_eval_csv
from examples.runs import (
    Run,
    aggregate,
    any_logged,
    group_runs,
    load_runs,
    method_order,
    seed_band,
    seed_rows,
    seed_values,
)


def _write(root, task, method, seed, successes, **extra):
    rows = [{"frames": 100 * (i + 1), "success_rate": s, **extra} for i, s in enumerate(successes)]
    directory = run_path(root, task, method, seed)
    write_eval_csv(directory / "eval.csv", rows)
    return directory


def test_runs_load_sorted_by_task_method_seed_with_config_and_failed_flag(tmp_path):
    for seed in (10, 2, 1):  # seed10 sorts after seed2 (numbers, not names)
        _write(tmp_path, "b-v3", "ot", seed, [0.0, 0.5])
    failed = _write(tmp_path, "a-v3", "ot-ads", 3, [0.1])
    (failed / FAILED_FILE).write_text(json.dumps({"reason": "nan loss", "frames": 100}))
    (failed / "config.json").write_text(json.dumps({"method": "ot-ads", "seed": 3}))
    (run_path(tmp_path, "b-v3", "ot", 2) / "config.json").write_text("{not json")
    runs = load_runs([tmp_path])
    assert [(r.task, r.method, r.seed) for r in runs] == [
        ("a-v3", "ot-ads", 3), ("b-v3", "ot", 1), ("b-v3", "ot", 2), ("b-v3", "ot", 10),
    ]  # fmt: skip
    first = runs[0]
    assert isinstance(first, Run) and first.failed and first.config == {"method": "ot-ads", "seed": 3}
    assert [(r["frames"], r["success_rate"]) for r in first.rows] == [(100, 0.1)] and first.directory == failed
    assert not runs[2].failed and runs[2].config is None  # a damaged config.json is no reason to drop a run
    assert first.file(FAILED_FILE) == failed / FAILED_FILE and first.file("last_eval.gif") is None
    with pytest.raises(AttributeError):
        first.seed = 4  # frozen


def test_runs_without_evaluations_are_left_out_and_filters_and_labels(tmp_path):
    _write(tmp_path, "t-v3", "ot", 1, [0.5])
    _write(tmp_path, "t-v3", "ot", 2, [])  # header only: no evaluation yet
    _write(tmp_path, "t-v3", "bco", 1, [0.2])
    _write(tmp_path, "u-v3", "ot", 1, [0.3])
    (tmp_path / "t-v3" / "ot" / "seed3").mkdir()  # no eval.csv at all
    (tmp_path / "t-v3" / "ot" / "notaseed").mkdir()
    assert [(r.task, r.method, r.seed) for r in load_runs([tmp_path])] == [
        ("t-v3", "bco", 1), ("t-v3", "ot", 1), ("u-v3", "ot", 1),
    ]  # fmt: skip
    only = load_runs([tmp_path], tasks=["t-v3"], methods=["ot"], label="again")
    assert [(r.task, r.method, r.seed) for r in only] == [("t-v3", "again/ot", 1)]
    assert load_runs([tmp_path / "missing"]) == []


def test_a_damaged_eval_csv_raises_or_goes_to_on_error(tmp_path):
    _write(tmp_path, "t-v3", "ot", 1, [0.5])
    bad = run_path(tmp_path, "t-v3", "ot", 2) / "eval.csv"
    bad.parent.mkdir(parents=True)
    bad.write_text("frames,success_rate\n100,abc\n")
    with pytest.raises(EvalCsvError, match="holds 'abc'"):
        load_runs([tmp_path])
    seen = []
    runs = load_runs([tmp_path], on_error=lambda info, err: seen.append((info.seed, type(err))))
    assert [r.seed for r in runs] == [1] and seen == [(2, EvalCsvError)]


def test_grouping_keeps_seed_order_and_duplicates(tmp_path):
    for root in ("a", "b"):  # the same task, method and seed under two roots
        _write(tmp_path / root, "t-v3", "ot", 1, [0.1 if root == "a" else 0.9])
    _write(tmp_path / "a", "t-v3", "ot", 2, [0.5])
    runs = load_runs([tmp_path / "a", tmp_path / "b"])
    groups = group_runs(runs)
    assert [(r.seed, r.rows[0]["success_rate"]) for r in groups["t-v3"]["ot"]] == [(1, 0.1), (1, 0.9), (2, 0.5)]
    by_seed = seed_rows(groups["t-v3"]["ot"])  # a later run of a seed replaces an earlier one
    assert list(by_seed) == [1, 2] and by_seed[1][0]["success_rate"] == 0.9
    assert method_order({"t": {"ot": [], "bco": []}, "u": {"ot-ads": []}}) == ["bco", "ot", "ot-ads"]
    assert method_order({"t": {"ot": [], "bco": []}}, ["ot-ads", "ot", "bco"]) == ["ot", "bco"]


def test_a_task_without_success_key_is_seen_as_such(tmp_path):
    directory = run_path(tmp_path, "Reacher-v5", "ot", 1)
    write_eval_csv(directory / "eval.csv", [{"frames": 100, "env_reward_mean": -5.0}, {"frames": 200}])
    (run,) = load_runs([tmp_path])
    assert run.rows[0]["success_rate"] is None and not any_logged([run.rows], "success_rate")
    assert any_logged([run.rows], "env_reward_mean")
    frames, mean, _, _ = seed_band([run.rows], "success_rate")
    assert frames.size == 0 and mean.size == 0
    frames, mean, low, high = seed_band([run.rows], "env_reward_mean")
    assert frames.tolist() == [100] and mean.tolist() == low.tolist() == high.tolist() == [-5.0]


def test_seed_values_skip_empty_and_nan_cells():
    seeds = [[{"frames": 20, "k": 2}, {"frames": 10, "k": None}], [{"frames": 10, "k": float("nan")}, {"frames": 20}]]
    values = seed_values(seeds, "k")
    assert list(values) == [20] and values[20].tolist() == [2.0]


def test_bands_over_seeds():
    seeds = [
        [{"frames": 10, "success_rate": 0.8}, {"frames": 20, "success_rate": 1.0}],
        [{"frames": 10, "success_rate": 0.0}, {"frames": 20, "success_rate": 1.0}, {"frames": 30, "success_rate": 0.5}],
        [{"frames": 10, "success_rate": 1.0}],
    ]
    agg = aggregate(seeds, "success_rate")
    frames, mean, low, high = seed_band(seeds, "success_rate", "std", clip=(0.0, 1.0))
    assert frames.tolist() == agg["frames"].tolist() == [10, 20, 30] and np.allclose(mean, agg["mean"])
    assert np.allclose(high, np.minimum(agg["mean"] + agg["std"], 1.0)) and high[1] == 1.0
    _, _, low, high = seed_band(seeds, "success_rate", "minmax")
    assert low.tolist() == [0.0, 1.0, 0.5] and high.tolist() == [1.0, 1.0, 0.5]
    _, mean, low, high = seed_band(seeds, "success_rate", "bootstrap", reps=400)
    assert np.all(low <= mean) and np.all(mean <= high) and 0.0 <= low[0] < mean[0] < high[0] <= 1.0
    assert np.array_equal(seed_band(seeds, "success_rate", reps=400)[2], low)  # seeded: the same band every time
    with pytest.raises(ValueError, match="band must be"):
        seed_band(seeds, "success_rate", "iqr")


def test_fraction_arg():
    level = fraction_arg("a success level")
    assert level("0") == 0.0 and level("0.5") == 0.5 and level("1") == 1.0
    for bad, message in (("x", "expected a success level in [0, 1]"), ("1.5", "lies in [0, 1]"), ("nan", "[0, 1]")):
        with pytest.raises(argparse.ArgumentTypeError, match=message.replace("[", r"\[").replace("]", r"\]")):
            level(bad)


def test_an_eval_csv_longer_than_any_run_writes_is_refused_at_once(tmp_path, monkeypatch):
    import examples.common as common

    monkeypatch.setattr(common, "MAX_EVAL_ROWS", 50)
    path = tmp_path / "eval.csv"
    write_eval_csv(path, [{"frames": i, "success_rate": 0.0} for i in range(51)])
    with pytest.raises(EvalCsvError, match="more than 50 rows"):
        common.read_eval_csv(path)
    write_eval_csv(path, [{"frames": i, "success_rate": 0.0} for i in range(50)])
    assert len(common.read_eval_csv(path)) == 50
