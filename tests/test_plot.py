"""``examples.plot`` on a synthetic runs directory (2 tasks x 2 methods x 2 seeds)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from examples.common import read_eval_csv, run_path, write_eval_csv
from examples.plot import aggregate
from examples.plot import main as plot_main

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _synthetic_runs(root, tasks=("door-unlock-v3", "basketball-v3"), methods=("ot", "ot-ads"), seeds=(1, 2)):
    rng = np.random.default_rng(0)
    for task in tasks:
        for m, method in enumerate(methods):
            for seed in seeds:
                rows, k = [], 12
                for i in range(1, 11):
                    k += int(rng.integers(0, 3))
                    rows.append({
                        "frames": 10_000 * i, "agent_steps": 5_000 * i,
                        "success_rate": float(np.clip(i / 10 * (0.5 + 0.5 * m) + rng.normal(0, 0.05), 0, 1)),
                        "env_reward_mean": np.float64(100.0 * i), "proxy_reward_mean": -5.0 + i / 10,
                        "gamma": 0.99 if method == "ot" else 0.2 ** (1 / k), "k": k, "wall_time_s": float(i),
                    })  # fmt: skip
                write_eval_csv(run_path(root, task, method, seed) / "eval.csv", rows)


def test_plot_writes_pngs_and_summary(tmp_path, capsys):
    runs = tmp_path / "runs"
    _synthetic_runs(runs)
    (runs / "door-unlock-v3" / "ot" / "seed3").mkdir()  # a run without evaluations yet is ignored
    out = tmp_path / "plots"
    paths = plot_main([str(runs), "--out", str(out)])
    names = sorted(p.name for p in paths)
    assert names == ["gamma.png", "progress_k.png", "return.png", "success.png", "summary.csv"]
    for name in ("success.png", "return.png", "gamma.png", "progress_k.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 10_000
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporary file
    with open(out / "summary.csv", newline="") as f:
        summary = list(csv.DictReader(f))
    assert {(r["task"], r["method"]) for r in summary} == {
        (t, m) for t in ("door-unlock-v3", "basketball-v3") for m in ("ot", "ot-ads")
    }
    assert all(r["seeds"] == "2" and r["last_frames"] == "100000" for r in summary)
    assert str(out / "success.png") in capsys.readouterr().out
    # other options: min-max band, a subset of methods, default output directory
    paths = plot_main([str(runs), "--band", "minmax", "--methods", "ot-ads"])
    assert paths[0] == runs / "plots" / "success.png" and paths[0].is_file()


def test_aggregate_over_seeds_with_different_lengths():
    seeds = [
        [{"frames": 10, "success_rate": 0.0}, {"frames": 20, "success_rate": 1.0}],
        [
            {"frames": 10, "success_rate": 1.0},
            {"frames": 20, "success_rate": None},
            {"frames": 30, "success_rate": 0.5},
        ],
    ]
    agg = aggregate(seeds, "success_rate")
    assert agg["frames"].tolist() == [10, 20, 30]
    assert agg["mean"].tolist() == [0.5, 1.0, 0.5] and agg["n"].tolist() == [2, 1, 1]
    assert agg["min"].tolist() == [0.0, 1.0, 0.5] and agg["std"][0] == pytest.approx(0.5)


def test_eval_csv_round_trip(tmp_path):
    path = write_eval_csv(tmp_path / "eval.csv", [{"frames": 20, "gamma": np.float64(0.9)}, {"frames": 10, "k": 3}])
    rows = read_eval_csv(path)
    assert [r["frames"] for r in rows] == [10, 20] and rows[1]["gamma"] == 0.9 and rows[0]["k"] == 3


def test_plot_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        plot_main([str(tmp_path)])
    assert info.value.code == 2 and "no evaluations found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        plot_main([str(tmp_path / "missing")])
    assert info.value.code == 2 and "not a directory" in capsys.readouterr().err


def test_an_env_without_success_gets_its_return_plotted_not_an_empty_success_plot(tmp_path):
    run = tmp_path / "runs" / "Reacher-v5" / "ot-ads" / "seed1"
    run.mkdir(parents=True)
    rows = [{"frames": 1000 * i, "env_reward_mean": -10.0 + i, "gamma": 0.9, "k": 3} for i in range(1, 4)]
    write_eval_csv(run / "eval.csv", rows)
    names = sorted(p.name for p in plot_main([str(tmp_path / "runs"), "--out", str(tmp_path / "plots")]))
    assert names == ["gamma.png", "progress_k.png", "return.png", "summary.csv"]
