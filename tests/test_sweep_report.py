"""The study tools: statistics against slow references, the report on known runs, the sweep (local and Ray)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as scipy_stats

from benchmarks import report, stats, sweep
from examples.common import FAILED_FILE, lock_run_dir, read_eval_csv, run_path, write_eval_csv


def _rows(successes, eval_freq=1000, **extra):
    return [{"frames": (i + 1) * eval_freq, "success_rate": s, **extra} for i, s in enumerate(successes)]


def test_scores_of_a_run():
    rows = _rows([0.0, 0.2, 0.6, 0.4, 1.0])
    assert stats.mean_success(rows) == pytest.approx(0.44)
    assert stats.final_success(rows) == pytest.approx((0.6 + 0.4 + 1.0) / 3)
    assert stats.frames_to_threshold(rows, 0.5) == 3000
    assert stats.frames_to_threshold(_rows([0.1, 0.2]), 0.5) == math.inf


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7, 10, 13])
def test_iqm_equals_scipy_trimmed_mean(n):
    values = np.random.default_rng(n).random(n)
    assert stats.interquartile_mean(values) == pytest.approx(scipy_stats.trim_mean(values, 0.25))


def test_probability_of_improvement_against_a_double_loop():
    rng = np.random.default_rng(0)
    x = {"a": rng.integers(0, 4, 5) / 4, "b": rng.random(3)}
    y = {"a": rng.integers(0, 4, 6) / 4, "b": rng.random(4), "c": rng.random(2)}
    slow = []
    for task in ("a", "b"):  # only the shared tasks count
        wins = [(1.0 if xi > yj else 0.5 if xi == yj else 0.0) for xi in x[task] for yj in y[task]]
        slow.append(np.mean(wins))
    est, low, high = stats.probability_of_improvement(x, y, reps=300)
    assert est == pytest.approx(np.mean(slow))
    assert 0.0 <= low <= est <= high <= 1.0
    assert stats.probability_of_improvement({"a": np.ones(3)}, {"a": np.zeros(3)}, reps=50)[:3] == (1.0, 1.0, 1.0)


def test_performance_profile_against_a_loop():
    rng = np.random.default_rng(1)
    scores = {"a": rng.random(5), "b": rng.random(3)}
    taus = np.array([0.0, 0.25, 0.5, 0.9, 1.0])
    slow = [np.mean([np.mean([v > tau for v in vals]) for vals in scores.values()]) for tau in taus]
    profile, low, high = stats.performance_profile(scores, taus, reps=300)
    assert profile == pytest.approx(slow) and profile[-1] == 0.0
    assert np.all(low <= profile + 1e-12) and np.all(profile <= high + 1e-12) and np.all(np.diff(profile) <= 0)
    const, lo, hi = stats.performance_profile({"a": np.full(4, 0.5)}, taus, reps=50)  # nothing to resample
    assert np.array_equal(const, lo) and np.array_equal(const, hi) and const.tolist() == [1, 1, 0, 0, 0]


def test_stratified_bootstrap_resamples_within_tasks():
    # two tasks with constant scores: any within-task resample keeps the pooled mean at 0.5
    est, low, high = stats.stratified_bootstrap_ci({"a": np.zeros(4), "b": np.ones(4)}, reps=200)
    assert est == low == high == 0.5
    est, low, high = stats.stratified_bootstrap_ci({"a": np.array([0.0, 1.0, 0.0, 1.0])}, reps=500)
    assert est == 0.5 and low < 0.5 < high


def _fake_study(root: Path) -> None:
    curves = {
        "ot-ads": [[0.0, 0.4, 0.8], [0.2, 0.6, 1.0], [0.0, 0.2, 0.6]],
        "ot": [[0.0, 0.0, 0.2], [0.0, 0.2, 0.2], [0.0, 0.0, 0.0]],
    }
    for method, seeds in curves.items():
        for seed, successes in enumerate(seeds, start=1):
            rows = _rows(successes, gamma=0.99, k=10 * seed, wall_time_s=None, grasp_rate=0.5)
            for i, row in enumerate(rows):
                row["wall_time_s"] = 10.0 * (i + 1)
            write_eval_csv(run_path(root, "task-v3", method, seed) / "eval.csv", rows)


def test_report_on_known_runs(tmp_path):
    _fake_study(tmp_path)
    summary = report.main([str(tmp_path), "--reps", "300"])
    by_method = {e["method"]: e for e in summary["table"]}
    assert by_method["ot-ads"]["mean_success"]["estimate"] == pytest.approx(np.mean([0.4, 0.6, 0.8 / 3]))
    assert by_method["ot"]["final_success"]["per_seed"] == pytest.approx([0.2 / 3, 0.4 / 3, 0.0])
    assert by_method["ot-ads"]["frames_to_threshold"]["per_seed"] == [3000, 2000, 3000]
    assert by_method["ot"]["frames_to_threshold"]["estimate"] == math.inf
    assert by_method["ot-ads"]["wall_per_100k_frames_s"]["estimate"] == pytest.approx(10.0 * 3 / 3000 * 1e5)
    assert by_method["ot-ads"]["grasp_rate"]["estimate"] == pytest.approx(0.5)
    assert summary["improvement"]["ot"]["estimate"] == pytest.approx(1.0)
    text = (tmp_path / "report.md").read_text()
    assert "| task-v3 | ot-ads | 3 |" in text and "P(improvement)" in text
    assert "cpu_per_100k_frames_s" not in by_method["ot"] and "CPU s / 100k" not in text  # runs without CPU time


def test_report_gives_cpu_seconds_of_runs_that_record_them(tmp_path):
    _fake_study(tmp_path)
    for seed in (1, 2, 3):
        path = run_path(tmp_path, "task-v3", "ot", seed) / "eval.csv"
        rows = read_eval_csv(path)
        for i, row in enumerate(rows):
            row["cpu_time_s"] = 4.0 * (i + 1)
        write_eval_csv(path, rows)
    summary = report.main([str(tmp_path), "--reps", "300"])
    by_method = {e["method"]: e for e in summary["table"]}
    assert by_method["ot"]["cpu_per_100k_frames_s"]["estimate"] == pytest.approx(4.0 * 3 / 3000 * 1e5)
    assert "cpu_per_100k_frames_s" not in by_method["ot-ads"]
    text = (tmp_path / "report.md").read_text()
    assert "CPU s / 100k frames" in text and "| 400 [400, 400] |" in text
    cell = summary["per_task_improvement"][0]
    assert (cell["task"], cell["other"], cell["estimate"]) == ("task-v3", "ot", pytest.approx(1.0))
    for name in (
        "curves_success.png",
        "curves_gamma.png",
        "curves_k.png",
        "curves_grasp.png",
        "performance_profile.png",
    ):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    labelled = report.collect([tmp_path, f"{tmp_path}:again"])["task-v3"]
    assert sorted(labelled) == ["again/ot", "again/ot-ads", "ot", "ot-ads"]
    assert labelled["again/ot-ads"] == labelled["ot-ads"]


def test_report_compares_sub_goals_flags_diverged_runs_and_refuses_duplicate_seeds(tmp_path):
    grasp = {"ot-ads": [0.3, 0.2, 0.1], "ot": [0.2, 0.0, 0.0]}
    for method, rates in grasp.items():
        for seed, rate in enumerate(rates, start=1):
            rows = _rows([0.0, 0.0], grasp_rate=rate, near_object_rate=0.5)
            write_eval_csv(run_path(tmp_path / "a", "lever-v3", method, seed) / "eval.csv", rows)
    (run_path(tmp_path / "a", "lever-v3", "ot", 3) / FAILED_FILE).write_text("{}")
    write_eval_csv(run_path(tmp_path / "a", "other-v3", "gaifo", 1) / "eval.csv", _rows([0.5]))  # no ot-ads there
    summary = report.main([str(tmp_path / "a"), "--reps", "200"])
    assert list(summary["improvement"]) == ["ot"]  # gaifo shares no task with ot-ads: no P over nothing
    cells = {c["score"]: c for c in summary["subgoal_improvement"]}
    # the slow count over the 3 x 3 pairs: 0.3 beats all, 0.2 beats 2 and ties 1, 0.1 beats 2
    assert cells["grasp_rate"]["estimate"] == pytest.approx((3 + 2.5 + 2) / 9)
    assert cells["near_object_rate"]["estimate"] == pytest.approx(0.5)  # all ties
    assert summary["failed"] == [{"task": "lever-v3", "method": "ot", "seed": 3, "last_frames": 2000}]
    text = (tmp_path / "a" / "report.md").read_text()
    assert "| lever-v3 | ot | 3 (1 diverged) |" in text and "| lever-v3 | grasp_success flag | ot-ads | ot |" in text
    assert "lever-v3 ot seed 3: last evaluation at 2000 frames" in text
    write_eval_csv(run_path(tmp_path / "b", "lever-v3", "ot", 2) / "eval.csv", _rows([1.0, 1.0]))
    with pytest.raises(report.ReportError, match="two runs of lever-v3 ot seed 2.*DIR:LABEL"):
        report.collect([tmp_path / "a", tmp_path / "b"])
    assert "b/ot" in report.collect([tmp_path / "a", f"{tmp_path / 'b'}:b"])["lever-v3"]


def test_further_references_compare_the_methods_not_compared_yet():
    methods = ["gaifo", "gaifo-ads", "ot", "ot-ads"]
    assert report._pairs(methods, ["ot-ads", "gaifo-ads"]) == [
        ("ot-ads", "gaifo"), ("ot-ads", "gaifo-ads"), ("ot-ads", "ot"),
        ("gaifo-ads", "gaifo"), ("gaifo-ads", "ot"),  # not ("gaifo-ads", "ot-ads"): the reverse of a pair above
    ]  # fmt: skip
    data = {"door-v3": {m: {s: _rows([v, v]) for s, v in enumerate(values, start=1)} for m, values in {
        "gaifo": [0.0, 0.1], "gaifo-ads": [0.2, 0.3], "ot": [0.1, 0.2], "ot-ads": [0.4, 0.5]}.items()}}  # fmt: skip
    summary = report.summarise(data, ["ot-ads", "gaifo-ads"], reps=200)
    assert summary["reference"] == "ot-ads" and summary["references"] == ["ot-ads", "gaifo-ads"]
    assert list(summary["improvement"]) == ["gaifo", "gaifo-ads", "ot", "gaifo (vs gaifo-ads)", "ot (vs gaifo-ads)"]
    # by hand over the 2 x 2 seed pairs: 0.2 and 0.3 beat 0.0 and 0.1; against 0.1 and 0.2, 0.2 ties 0.2
    assert summary["improvement"]["gaifo (vs gaifo-ads)"]["estimate"] == pytest.approx(1.0)
    assert summary["improvement"]["ot (vs gaifo-ads)"]["estimate"] == pytest.approx((2 + 1.5) / 4)
    assert "a row 'METHOD (vs REF)'" in report.to_markdown(summary)


def test_a_users_run_is_placed_among_the_study_seeds(tmp_path):
    from benchmarks.placement import placement

    _fake_study(tmp_path / "study")
    mine = tmp_path / "mine"
    write_eval_csv(run_path(mine, "task-v3", "ot-ads", 1) / "eval.csv", _rows([0.2, 0.4]))  # 2 evaluations
    result = placement(report.collect([mine]), report.collect([tmp_path / "study"]), reps=200)
    (run,) = result["runs"]
    # the study's ot-ads seeds cut at 2000 frames (their first two evaluations): means 0.2, 0.4 and 0.1
    assert run["frames"] == 2000 and run["score"] == pytest.approx(0.3)
    assert run["study_scores"] == pytest.approx([0.1, 0.2, 0.4]) and run["rank"] == 2 and run["of"] == 3
    (cell,) = result["improvement"]
    assert cell["other"] == "ot" and cell["frames"] == 2000 and cell["seeds"] == [3, 3]
    early = tmp_path / "early"  # before the study's first evaluation: nothing to compare, said so
    write_eval_csv(run_path(early, "task-v3", "ot-ads", 1) / "eval.csv", _rows([0.0], eval_freq=500))
    result = placement(report.collect([early]), report.collect([tmp_path / "study"]), reps=50)
    assert result["runs"][0]["of"] == 0 and result["improvement"] == []
    report.main([str(mine), "--reps", "200", "--compare", str(tmp_path / "study")])
    text = (mine / "report.md").read_text()
    assert "Your runs beside the committed study" in text and "| 2 of 3 |" in text and "One seed proves nothing" in text


def test_sweep_plans_and_resumes(tmp_path):
    args = sweep.build_parser().parse_args(
        ["--tasks", "t-v3", "--methods", "ot", "ot-ads", "--seeds", "1", "2", "--frames", "100",
         "--logdir", str(tmp_path), "--", "--eval-freq", "50"]
    )  # fmt: skip
    args.extra = args.extra[1:] if args.extra[:1] == ["--"] else args.extra
    specs = sweep.plan(args)
    assert [(s.method, s.seed) for s in specs] == [("ot", 1), ("ot-ads", 1), ("ot", 2), ("ot-ads", 2)]
    spec = specs[0]
    assert sweep.run_state(spec) == ("new", 0)
    cmd = sweep.command(spec, "new")
    assert cmd[-2:] == ["--eval-freq", "50"] and "--torch-threads" in cmd and "--resume" not in cmd
    spec.directory.mkdir(parents=True)
    (spec.directory / "config.json").write_text("{}")
    assert sweep.run_state(spec) == ("restart", 0) and "--overwrite" in sweep.command(spec, "restart")
    (spec.directory / "checkpoint").mkdir()
    (spec.directory / "checkpoint" / "train_state.json").write_text('{"frames": 60}')
    assert sweep.run_state(spec) == ("resume", 60) and "--resume" in sweep.command(spec, "resume")
    (spec.directory / "checkpoint" / "train_state.json").write_text('{"frames": 100}')
    assert sweep.run_state(spec)[0] == "done"


def test_sweep_progress_estimates_the_time_left_from_its_own_runs(tmp_path):
    specs = [sweep.SweepRun("t-v3", m, 1, 1000, "state", str(tmp_path)) for m in ("ot", "ot-ads", "gaifo")]
    (specs[1].directory / "checkpoint").mkdir(parents=True)
    (specs[1].directory / "checkpoint" / "train_state.json").write_text('{"frames": 400}')  # resumes at 400
    progress = sweep.Progress(specs, jobs=2)
    assert progress.left == {specs[0].name: 1000, specs[1].name: 600, specs[2].name: 1000}
    assert progress.eta() == ""  # nothing measured yet
    progress.record({"run": specs[1].name, "status": "finished", "seconds": 1800.0, "frames_trained": 600})
    # 3 s per frame, 2000 frames left over 2 runs at a time: 3000 s
    assert progress.eta() == "; 2 runs left (2k frames), about 0.8 h at this sweep's pace"
    progress.record({"run": specs[0].name, "status": "failed (exit 1)", "seconds": 5.0, "frames_trained": 1000})
    assert (
        progress.done == 2 and progress.eta().startswith("; 1 run left (1k frames)") and "about 0.8 h" in progress.eta()
    )


pytest.importorskip("metaworld")

_TINY = ["--eval-freq", "200", "--eval-episodes", "1", "--learning-starts", "100", "--num-demos", "2",
         "--checkpoint-freq", "0", "--no-save-buffer"]  # fmt: skip


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    from examples.generate_demos import generate_demos

    path = tmp_path_factory.mktemp("demos")
    generate_demos("door-unlock-v3", 2, "state", 0, progress=False).save(path / "door-unlock-v3-state.npz")
    return path


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["local", "ray"])
def test_sweep_runs_end_to_end(tmp_path, demo_dir, backend, capsys):
    if backend == "ray":
        pytest.importorskip("ray")
    argv = ["--tasks", "door-unlock-v3", "--methods", "ot", "ot-ads", "--seeds", "1", "--frames", "400",
            "--logdir", str(tmp_path), "--jobs", "2", "--backend", backend,
            "--", *_TINY, "--demo-dir", str(demo_dir)]  # fmt: skip
    results = sweep.main(argv)
    assert sorted(r["status"] for r in results) == ["finished", "finished"]
    for method in ("ot", "ot-ads"):
        rows = read_eval_csv(run_path(tmp_path, "door-unlock-v3", method, 1) / "eval.csv")
        assert [r["frames"] for r in rows] == [200, 400]
    out = capsys.readouterr().out
    assert "[2/2]" in out and "success" in out
    again = sweep.main(argv)  # resumable: everything is done already
    assert [r["status"] for r in again] == ["skipped", "skipped"]


def test_collect_runs_copies_finished_and_diverged_runs_with_shareable_configs(tmp_path):
    import json

    from benchmarks import collect_runs

    logdir, dest = tmp_path / "logs", tmp_path / "results"

    def run(method: str, frames_done: int, failed: bool = False) -> Path:
        directory = run_path(logdir, "t-v3", method, 1)
        write_eval_csv(directory / "eval.csv", _rows([0.0, 0.5]))
        args = {"task": "t-v3", "method": method, "seed": 1, "frames": 2000, "logdir": str(logdir),
                "demo_dir": str(tmp_path / "demos"), "demos": None}  # fmt: skip
        config = {"args": args, "demos": {"path": str(tmp_path / "demos" / "t-v3-state.npz")}}
        (directory / "config.json").write_text(json.dumps(config))
        (directory / "checkpoint").mkdir()
        (directory / "checkpoint" / "train_state.json").write_text(json.dumps({"frames": frames_done}))
        (directory / "progress.csv").write_text("not collected")
        if failed:
            (directory / "failed.json").write_text("{}")
        return directory

    run("ot", 2000), run("ot-ads", 1000), run("gaifo", 1000, failed=True)
    assert [s for s, _ in collect_runs.main([str(logdir), str(dest), "--dry-run"])] == ["new", "new"]
    assert not dest.exists()  # a dry run writes nothing
    changed = collect_runs.main([str(logdir), str(dest)])
    assert [(s, p.relative_to(dest).as_posix()) for s, p in changed] == [
        ("new", "t-v3/gaifo/seed1"), ("new", "t-v3/ot/seed1")
    ]  # fmt: skip
    copied = dest / "t-v3" / "ot" / "seed1"
    assert sorted(p.name for p in copied.iterdir()) == ["config.json", "eval.csv"]
    assert (dest / "t-v3" / "gaifo" / "seed1" / "failed.json").is_file()
    config = json.loads((copied / "config.json").read_text())
    assert config["paths_relative_to"] == "run" and config["args"]["logdir"] == "../../.."
    assert config["demos"]["path"] == "../../../../demos/t-v3-state.npz"
    assert collect_runs.main([str(logdir), str(dest)]) == []  # nothing changed since
    write_eval_csv(run_path(logdir, "t-v3", "ot", 1) / "eval.csv", _rows([0.0, 1.0]))
    with lock_run_dir(run_path(logdir, "t-v3", "ot", 1)):  # being written (e.g. resumed with more --frames)
        assert collect_runs.main([str(logdir), str(dest)]) == []
    assert [s for s, _ in collect_runs.main([str(logdir), str(dest)])] == ["updated"]
    # the diverged run started again and finished: its failed.json goes from the copy too
    (run_path(logdir, "t-v3", "gaifo", 1) / "failed.json").unlink()
    (run_path(logdir, "t-v3", "gaifo", 1) / "checkpoint" / "train_state.json").write_text('{"frames": 2000}')
    assert [s for s, _ in collect_runs.main([str(logdir), str(dest)])] == ["updated"]
    assert not (dest / "t-v3" / "gaifo" / "seed1" / "failed.json").exists()
    # a run --stop-at-success ended before its frames is finished too
    (run_path(logdir, "t-v3", "ot-ads", 1) / "checkpoint" / "train_state.json").write_text(
        json.dumps({"frames": 1000, "stopped_at_success": 0.8})
    )
    assert [(s, p.name) for s, p in collect_runs.main([str(logdir), str(dest)])] == [("new", "seed1")]
    assert (dest / "t-v3" / "ot-ads" / "seed1" / "eval.csv").is_file()


def test_report_names_short_runs_one_seed_comparisons_and_return_scores(tmp_path):
    """A run short of its planned frames is listed (``--stop-at-success`` said so); a P from one seed a side
    is flagged as no estimate; per-seed lines of return-scored tasks say so; the ceiling table is there."""
    import json

    def run(task, method, seed, rows, planned, stop=None):
        directory = run_path(tmp_path, task, method, seed)
        directory.mkdir(parents=True)
        write_eval_csv(directory / "eval.csv", rows)
        config = {"total_agent_steps": planned // 2, "frames_per_agent_step": 2, "args": {"stop_at_success": stop}}
        (directory / "config.json").write_text(json.dumps(config))

    run("t-v3", "env", 1, _rows([0.2, 0.9]), 4000, stop=0.8)  # stopped on purpose at 2000 of 4000
    run("t-v3", "ot-ads", 1, _rows([0.1, 0.3, 0.5, 0.6]), 4000)
    run("t-v3", "ot", 1, _rows([0.0, 0.1]), 4000)  # cut short
    run("r-v5", "ot-ads", 1, [{"frames": 1000, "env_reward_mean": -3.0}], 1000)
    run("r-v5", "ot", 1, [{"frames": 1000, "env_reward_mean": -5.0}], 1000)
    summary = report.main([str(tmp_path), "--reps", "50"])
    text = (tmp_path / "report.md").read_text()
    assert [(r["method"], r["stopped_at_success"]) for r in summary["short"]] == [("env", 0.8), ("ot", None)]
    assert "* t-v3 env seed 1: 2000 of 4000 frames, stopped at --stop-at-success 0.8" in text
    assert "* t-v3 ot seed 1: 2000 of 4000 frames, cut short or still running" in text
    assert "(1 seed: a coin toss, not an estimate)" in text
    assert "* r-v5 ot-ads (return): s1: -3.00" in text and "* t-v3 ot-ads: s1:" in text
    (cell,) = [c for c in summary["ceiling"] if c["method"] == "ot-ads"]
    assert cell["mean_fraction"]["estimate"] == pytest.approx(0.375 / 0.55)
    assert "Against the env-reward ceiling" in text


def test_a_running_run_prints_a_live_line_at_each_new_evaluation(tmp_path, monkeypatch, capsys):
    """The sweep says where a long run is (its newest evaluation) while it runs, not only when it ends."""
    import sys

    spec = sweep.SweepRun("door-unlock-v3", "ot", 1, 4000, "state", str(tmp_path))
    script = (
        "import sys, time; from examples.common import write_eval_csv; p = sys.argv[1]\n"
        "for i in (1, 2):\n"
        "    rows = [{'frames': 1000 * j, 'success_rate': 0.5, 'gamma': 0.99, 'k': 3} for j in range(1, i + 1)]\n"
        "    write_eval_csv(p, rows)\n"
        "    time.sleep(1.0)\n"
    )
    monkeypatch.setattr(
        sweep, "command", lambda s, state: [sys.executable, "-c", script, str(s.directory / "eval.csv")]
    )
    result = sweep.run_one(spec, progress_every=0.3)
    out = capsys.readouterr().out
    assert result["status"] == "finished"
    assert "door-unlock-v3 ot seed1: 1000 frames, success 0.5, gamma 0.99, k 3 (running)" in out
    assert "door-unlock-v3 ot seed1: 2000 frames" in out and out.count("1000 frames") == 1  # once per evaluation


def _niceness(spec) -> dict:
    import os

    return {"run": spec.name, "status": "finished", "niceness": os.nice(0), "summary": "", "seconds": 0.0}


@pytest.mark.slow
def test_a_local_ray_sweep_runs_its_workers_at_the_sweeps_niceness(tmp_path, monkeypatch):
    """Ray's default worker niceness is 15: its runs would starve beside any ordinary process on the machine."""
    pytest.importorskip("ray")
    import os

    monkeypatch.delenv("RAY_worker_niceness", raising=False)
    monkeypatch.setattr(sweep, "run_one", _niceness)
    spec = sweep.SweepRun("t-v3", "ot", 1, 1000, "state", str(tmp_path))
    (result,) = sweep._run_ray([spec], 1, None, lambda r: r)
    assert result["niceness"] == os.nice(0)
    os.environ.pop("RAY_worker_niceness", None)  # set by the sweep for its own Ray instance
