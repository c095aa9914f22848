"""Every command line, fed bad input, exits with status 2 and one line on stderr naming the problem and the fix.

Each case fails before anything is trained, recorded or rendered: missing, garbage or misplaced inputs.
The CLIs run in-process (``main(argv)``); one case runs as a subprocess to check ``python -m`` itself.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

from ads_wrappers.demos import AttemptsExhaustedError, DemoSet
from benchmarks import report, sweep
from examples import generate_demos, plot, video
from examples import train as train_cli
from examples.common import write_eval_csv
from examples.run_spec import resolve_args

pytest.importorskip("metaworld")

TASK = "door-unlock-v3"
ROOT = Path(__file__).resolve().parent.parent


def fails(main: Callable[[Sequence[str]], object], argv: Sequence[str], capsys, *needles: str) -> str:
    """Run ``main(argv)``; assert exit status 2, one stderr line holding every needle, no traceback."""
    with pytest.raises(SystemExit) as info:
        main(list(argv))
    err = capsys.readouterr().err
    assert info.value.code == 2, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


def train_args(tmp: Path, *extra: str) -> list[str]:
    return [
        "--task", TASK, "--frames", "128", "--num-demos", "2", "--no-progress", "--torch-threads", "1",
        "--demo-dir", str(tmp / "demos"), "--logdir", str(tmp / "runs"), *extra,
    ]  # fmt: skip


def save_demos(path: Path, task: str = TASK, obs_type: str = "state") -> Path:
    rng = np.random.default_rng(0)
    demos = [rng.normal(size=(64, 39)).astype(np.float32) for _ in range(2)]
    meta = {"task": task, "obs_type": obs_type, "action_repeat": 2, "episode_length": 125}
    return DemoSet.from_arrays(demos, metadata=meta).save(path)


@pytest.fixture
def garbage(tmp_path) -> Path:
    """A text file (named ``.npz``; copies of it get other names)."""
    path = tmp_path / "garbage.npz"
    path.write_text("this is not a file any of the tools reads\n")
    return path


@pytest.fixture
def a_file(tmp_path) -> Path:
    """A regular file where a folder would be needed."""
    path = tmp_path / "a_file"
    path.write_text("x")
    return path


# ---------------------------------------------------------------------- examples.train
@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (["--seed", "-1"], ["--seed", "0..4294967295"]),
        (["--seed", "4294967296"], ["--seed", "numpy's seed range"]),
        (["--demo-seed", "-3"], ["--demo-seed"]),
        (["--frames", "5x"], ["--frames", "cannot read a frame count from '5x'", "250k"]),
        (["--frames", "0"], ["--frames", ">= 1"]),
        (["--frames", "1.5"], ["--frames", "whole number"]),
        (["--eval-freq", "ten"], ["--eval-freq"]),
        (["--checkpoint-freq", "-1"], ["--checkpoint-freq"]),
        (["--learning-starts", "1q"], ["--learning-starts"]),
        (["--batch-size", "many"], ["--batch-size", "whole number >= 1"]),
        (["--bogus-flag"], ["unrecognized arguments: --bogus-flag", "--help"]),
        (["--method", "ot-adss"], ["Unknown method 'ot-adss'", "'ot-ads'"]),
    ],
)
def test_train_refuses_bad_values(tmp_path, capsys, extra, needles):
    fails(train_cli.main, train_args(tmp_path, *extra), capsys, *needles)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "demos").exists()


def test_train_frame_flags_take_k_and_m_suffixes():
    args = train_cli.build_parser().parse_args(
        ["--task", TASK, "--frames", "1.5m", "--eval-freq", "5k", "--checkpoint-freq", "0", "--learning-starts", "2K"]
    )
    assert (args.frames, args.eval_freq, args.checkpoint_freq, args.learning_starts) == (1_500_000, 5000, 0, 2000)
    assert train_cli.build_parser().parse_args(["--task", TASK, "--frames", "150000"]).frames == 150_000


def test_train_refuses_garbage_demos_without_pickle_advice(tmp_path, garbage, capsys):
    err = fails(train_cli.main, train_args(tmp_path, "--demos", str(garbage)), capsys, "is not a demo .npz file")
    assert "allow_pickle" not in err and "--out" in err  # how to record new ones into that file


@pytest.mark.parametrize("kind", ["folder", "suffix"])
def test_train_refuses_a_demos_path_numpy_would_change(tmp_path, capsys, kind):
    if kind == "folder":
        path, needle = tmp_path / "folder", "is a directory, not a demo file"
        path.mkdir()
        save_demos(tmp_path / "folder.npz")  # the sibling numpy would read instead
    else:
        path, needle = tmp_path / "demos.txt", "does not end in .npz"
        save_demos(tmp_path / "demos.txt.npz")
    fails(train_cli.main, train_args(tmp_path, "--demos", str(path)), capsys, "--demos", needle)
    assert not (tmp_path / "runs").exists()


def test_train_demo_mismatch_advice_is_true_for_the_path_in_use(tmp_path, capsys):
    explicit = save_demos(tmp_path / "lock.npz", task="door-lock-v3")
    err = fails(train_cli.main, train_args(tmp_path, "--demos", str(explicit)), capsys, "not 'door-unlock-v3'")
    assert f"python -m examples.generate_demos --task {TASK} --obs state" in err and f"--out {explicit}" in err
    assert "delete" not in err  # deleting an explicit --demos file makes the next run fail, not record
    default = save_demos(tmp_path / "demos" / f"{TASK}-state.npz", task="door-lock-v3")
    err = fails(train_cli.main, train_args(tmp_path), capsys, "not 'door-unlock-v3'")
    assert f"delete {default}: the scripted expert then records new ones there" in err


def test_train_demo_advice_without_a_flag_for_the_setting(tmp_path, capsys):
    explicit = save_demos(tmp_path / "ok.npz")
    err = fails(train_cli.main, train_args(tmp_path, "--demos", str(explicit), "--action-repeat", "4"), capsys)
    assert "action_repeat=2 (run: 4)" in err and "omit --demos" in err  # generate_demos has no --action-repeat


def test_train_refuses_garbage_resnet_weights_without_unsafe_advice(tmp_path, garbage, capsys):
    weights = garbage.rename(tmp_path / "weights.pth")
    argv = train_args(tmp_path, "--obs", "pixels", "--resnet-weights", str(weights), "--device", "cpu")
    err = fails(train_cli.main, argv, capsys, "is not a weights file torch can read safely", "state_dict")
    assert "weights_only" not in err and "Re-running" not in err
    assert not (tmp_path / "demos").exists()  # failed before recording


# ---------------------------------------------------------------------- examples.generate_demos
def demo_args(tmp_path: Path, *extra: str) -> list[str]:
    return ["--task", "reach-v3", "--num-demos", "1", "--no-progress", "--out", str(tmp_path / "d.npz"), *extra]


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (["--max-attempts", "0"], ["--max-attempts", ">= 1"]),
        (["--num-demos", "0"], ["--num-demos", ">= 1"]),
        (["--seed", "-1"], ["--seed"]),
        (["--episode-length", "x"], ["--episode-length"]),
        (["--task", "reach-v9"], ["Unknown Meta-World task 'reach-v9'"]),
    ],
)
def test_generate_demos_refuses_bad_values(tmp_path, capsys, extra, needles):
    err = fails(generate_demos.main, demo_args(tmp_path, *extra), capsys, *needles)
    assert "require_success" not in err and not (tmp_path / "d.npz").exists()


def test_generate_demos_out_of_attempts_names_the_flags(tmp_path, capsys, monkeypatch):
    def out_of_attempts(*args, **kwargs):
        raise AttemptsExhaustedError(kept=1, wanted=3, attempts=15, successes=1)

    monkeypatch.setattr(generate_demos, "generate_demos", out_of_attempts)
    err = fails(generate_demos.main, demo_args(tmp_path), capsys, "1 of 15 episodes", "--max-attempts", "--num-demos")
    assert "require_success" not in err and "max_attempts=" not in err


@pytest.mark.parametrize("kind", ["folder", "suffix", "parent_is_file"])
def test_generate_demos_refuses_an_out_numpy_would_change(tmp_path, capsys, kind):
    if kind == "folder":
        out, needle = tmp_path / "folder", "is a directory, not a demo file"
        out.mkdir()
    elif kind == "suffix":
        out, needle = tmp_path / "demos.txt", "does not end in .npz"
    else:
        (tmp_path / "a_file").write_text("x")
        out, needle = tmp_path / "a_file" / "d.npz", "a_file is a file, not a folder"
    fails(generate_demos.main, demo_args(tmp_path, "--out", str(out)), capsys, "--out", needle)
    assert not list(tmp_path.glob("*.npz"))  # no sibling FOLDER.npz / demos.txt.npz


# ---------------------------------------------------------------------- examples.video
@pytest.fixture
def saved_run(tmp_path) -> Path:
    """A run directory with a real config.json and demos, and a garbage checkpoint (weights.pt, model.zip)."""
    args = resolve_args(train_cli.build_parser().parse_args(train_args(tmp_path)))
    demos = save_demos(tmp_path / "demos.npz")
    directory = tmp_path / "run"
    (directory / "checkpoint").mkdir(parents=True)
    (directory / "checkpoint" / "model.zip").write_text("not a zip archive")
    (directory / "checkpoint" / "weights.pt").write_text("not a weights file")
    config = {"args": args.as_dict(), "demos": {"path": str(demos)}, "env": args.env_settings.as_dict()}
    from examples.common import write_json

    write_json(directory / "config.json", config)
    return directory


def test_video_refuses_a_garbage_model(saved_run, capsys):
    fails(video.main, [str(saved_run)], capsys, "weights.pt cannot be read", "damaged")
    zip_path = str(saved_run / "checkpoint" / "model.zip")
    fails(video.main, [str(saved_run), "--model", zip_path], capsys, "unpickled", "--trust-checkpoint")
    fails(video.main, [str(saved_run), "--model", zip_path, "--trust-checkpoint"], capsys,
          "model.zip is not a LeanTD3 model saved by examples.train")  # fmt: skip
    assert not (saved_run / video.FINAL_POLICY_FILE).exists()


def test_video_refuses_an_out_under_a_file_before_rendering(saved_run, a_file, capsys):
    fails(video.main, [str(saved_run), "--out", str(a_file / "v.gif")], capsys, "--out", "is a file, not a folder")


def test_video_refuses_a_garbage_config_and_a_missing_run(saved_run, tmp_path, capsys):
    (saved_run / "config.json").write_text("{not json")
    fails(video.main, [str(saved_run)], capsys, "is not a config.json written by examples.train")
    fails(video.main, [str(tmp_path / "nowhere")], capsys, "config.json not found")
    fails(video.main, [str(saved_run), "--size", "0"], capsys, "--size")


# ---------------------------------------------------------------------- examples.plot, benchmarks.report
MALFORMED = {
    "garbage": ("garbage text\nmore garbage\n", "no 'frames' or 'success_rate' column"),
    "no_success_column": ("frames,gamma\n100,0.9\n", "no 'success_rate' column"),
    "not_a_number": ("frames,success_rate\n100,0.5\n200,abc\n", "line 3: column 'success_rate' holds 'abc'"),
    "too_many_cells": ("frames,success_rate\n100,0.5,7\n", "line 2: more cells than the header"),
    "binary": (b"\xff\xfe\x00garbage", "not UTF-8 text"),
    "frames_nan": ("frames,success_rate\n100,0.5\nnan,0.6\n", "line 3: column 'frames' holds 'nan', not a finite"),
    "gamma_inf": ("frames,success_rate,gamma\n100,0.5,inf\n", "line 2: column 'gamma' holds 'inf', not a finite"),
}


def write_study(root: Path, malformed: str | None = None) -> Path:
    """One good run (seed 1) and, optionally, a malformed eval.csv (seed 2)."""
    rows = [{"frames": 1000 * i, "success_rate": 0.1 * i, "gamma": 0.99, "k": i} for i in (1, 2, 3)]
    write_eval_csv(root / TASK / "ot" / "seed1" / "eval.csv", rows)
    if malformed is not None:
        path = root / TASK / "ot" / "seed2" / "eval.csv"
        path.parent.mkdir(parents=True)
        content = MALFORMED[malformed][0]
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return root


@pytest.mark.parametrize("malformed", sorted(MALFORMED))
def test_report_names_a_malformed_eval_csv(tmp_path, capsys, malformed):
    study = write_study(tmp_path / "study", malformed)
    bad = study / TASK / "ot" / "seed2" / "eval.csv"
    fails(report.main, [str(study), "--reps", "10"], capsys, str(bad), MALFORMED[malformed][1], "move away")
    assert not (study / "report.md").exists()


def test_report_refuses_no_runs_and_an_out_under_a_file(tmp_path, a_file, capsys):
    fails(report.main, [str(tmp_path / "empty")], capsys, "no runs with evaluations")
    study = write_study(tmp_path / "study")
    fails(report.main, [str(study), "--out", str(a_file / "out")], capsys, "--out", "is a file, not a folder")
    fails(report.main, [str(study), "--threshold", "2"], capsys, "--threshold", "[0, 1]")
    fails(report.main, [str(study), "--reference", "ot-adz"], capsys, "--reference ot-adz", "methods: ot")
    assert not (study / "report.md").exists()


def test_plot_warns_naming_each_malformed_eval_csv(tmp_path, capsys):
    study = write_study(tmp_path / "study")
    for i, name in enumerate(sorted(MALFORMED), start=2):
        path = study / TASK / "ot-ads" / f"seed{i}" / "eval.csv"
        path.parent.mkdir(parents=True)
        content = MALFORMED[name][0]
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    plot.main([str(study), "--out", str(tmp_path / "plots")])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    for i, name in enumerate(sorted(MALFORMED), start=2):
        assert f"warning: skipped {study / TASK / 'ot-ads' / f'seed{i}' / 'eval.csv'}" in err
        assert MALFORMED[name][1] in err, name


def test_plot_refuses_an_out_under_a_file(tmp_path, a_file, capsys):
    study = write_study(tmp_path / "study")
    fails(plot.main, [str(study), "--out", str(a_file / "plots")], capsys, "--out", "is a file, not a folder")


# ---------------------------------------------------------------------- benchmarks.sweep
def sweep_args(tmp_path: Path, *, tasks=(TASK,), methods=("ot",), frames="400", extra=()) -> list[str]:
    return [
        "--tasks", *tasks, "--methods", *methods, "--seeds", "1", "--frames", frames,
        "--logdir", str(tmp_path / "study"), "--jobs", "1", *extra,
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("kwargs", "needles"),
    [
        ({"tasks": (TASK, "door-unlok-v3")}, ["--tasks", "Unknown Meta-World task 'door-unlok-v3'"]),
        ({"methods": ("ot", "ot-adss")}, ["--methods", "Unknown method 'ot-adss'", "'ot-ads'"]),
        ({"frames": "5x"}, ["--frames", "cannot read a frame count"]),
        ({"extra": ("--", "--bogus")}, ["flags after --", "--bogus"]),
        ({"extra": ("--", "--eval-freq", "often")}, ["flags after --", "--eval-freq"]),
    ],
)
def test_sweep_validates_everything_before_any_run(tmp_path, capsys, kwargs, needles):
    fails(sweep.main, sweep_args(tmp_path, **kwargs), capsys, *needles)
    assert not (tmp_path / "study").exists()  # no folder for a bogus task or method


def test_sweep_frames_take_suffixes_and_seeds_must_be_seeds(tmp_path, capsys):
    args = sweep.build_parser().parse_args(sweep_args(tmp_path, frames="150k"))
    assert args.frames == 150_000
    fails(sweep.main, [*sweep_args(tmp_path), "--seeds", "-1"], capsys, "--seeds")
    fails(sweep.main, [*sweep_args(tmp_path), "--jobs", "0"], capsys, "--jobs", ">= 1")


def test_python_dash_m_exits_2_with_one_line(tmp_path):
    """The real ``python -m`` path (``__main__``), on a malformed eval.csv."""
    study = write_study(tmp_path / "study", "not_a_number")
    done = subprocess.run(
        [sys.executable, "-m", "benchmarks.report", str(study)], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [done.stderr.strip()] and "holds 'abc'" in done.stderr


# ---------------------------------------------------------------------- examples.finetune_encoder
def test_finetune_encoder_refuses_bad_input(tmp_path, garbage, capsys):
    from examples import finetune_encoder

    out = str(tmp_path / "w.pth")
    demos = save_demos(tmp_path / "d.npz")
    fails(finetune_encoder.main, ["--demos", str(garbage), "--out", out], capsys, "--demos", "is not a demo .npz")
    fails(finetune_encoder.main, ["--demos", str(demos), "--out", out, "--seed", "-1"], capsys, "--seed")
    fails(finetune_encoder.main, ["--demos", str(demos), "--out", out, "--device", "gpu9"], capsys, "--device")
    assert not (tmp_path / "w.pth").exists()


def test_the_run_spec_holds_every_flag_of_the_parser(tmp_path):
    """Each flag of examples.train is a field of RunSpec (none dropped on the way), and config.json's form
    reads back into the same spec."""
    import dataclasses

    from examples.run_spec import RunSpec

    parser = train_cli.build_parser()
    dests = {a.dest for a in parser._actions if a.dest != "help"}
    assert dests == {f.name for f in dataclasses.fields(RunSpec)}
    spec = resolve_args(parser.parse_args([*train_args(tmp_path), "--hidden", "32,16"]))
    assert spec.hidden == (32, 16) and isinstance(spec.logdir, Path)
    assert RunSpec.from_config(json.loads(json.dumps(spec.as_dict()))) == spec
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.frames = 1  # type: ignore[misc]
    old = {k: v for k, v in spec.as_dict().items() if k not in ("env", "env_kwargs", "trust_checkpoint")}
    assert RunSpec.from_config(old) == spec  # a config.json written before those flags existed
    with pytest.raises(train_cli.TrainError, match="miss"):
        RunSpec.from_config({k: v for k, v in old.items() if k != "frames"})
    run = tmp_path / "runs" / "task" / "method" / "seed1"
    shared = spec.as_dict(relative_to=run)  # config.json: paths relative to the run directory
    assert not Path(shared["logdir"]).is_absolute() and not Path(shared["demo_dir"]).is_absolute()
    back = RunSpec.from_config(shared, base=run)
    assert back.logdir.resolve() == spec.logdir.resolve() and back.demo_dir.resolve() == spec.demo_dir.resolve()


def test_shareable_config_makes_an_older_config_relative(tmp_path):
    from examples.common import write_json
    from examples.run_dir import shareable_config
    from examples.run_spec import PATHS_KEY

    run = tmp_path / "logs" / "reach-v3" / "ot" / "seed3"
    run.mkdir(parents=True)
    args = {"logdir": str(tmp_path / "logs"), "task": "reach-v3", "method": "ot", "seed": 3,
            "demo_dir": str(tmp_path / "demos"), "demos": None}  # fmt: skip
    write_json(run / "config.json", {"args": args, "demos": {"path": str(tmp_path / "demos" / "r.npz")}})
    assert shareable_config(run)
    config = json.loads((run / "config.json").read_text())
    assert config["args"]["logdir"] == "../../.." and config["args"]["demo_dir"] == "../../../../demos"
    assert (run / config["demos"]["path"]).resolve() == (tmp_path / "demos" / "r.npz").resolve()
    assert config[PATHS_KEY] == "run" and not shareable_config(run)  # marked: left as it is
    # an older config with paths relative to the working directory it was started from
    write_json(run / "config.json", {"args": {**args, "logdir": "logs", "demo_dir": "demos"},
                                     "demos": {"path": "demos/r.npz"}})  # fmt: skip
    assert shareable_config(run, cwd=tmp_path)
    config = json.loads((run / "config.json").read_text())
    assert config["args"]["demo_dir"] == "../../../../demos" and config["demos"]["path"] == "../../../../demos/r.npz"
    # symlinked run directories: the OS resolves the link before it applies ".."
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "linked").symlink_to(tmp_path / "elsewhere")
    from examples.run_spec import relative_path

    inside = tmp_path / "linked" / "a" / "b"
    inside.mkdir(parents=True)
    (tmp_path / "d.npz").write_text("x")
    assert (inside / relative_path(tmp_path / "d.npz", inside)).is_file()


# ---------------------------------------------------------------------- issue 28: tracebacks that are one line now
def gym_demos(path: Path, env_id: str, obs_dim: int) -> Path:
    rng = np.random.default_rng(0)
    demos = [rng.normal(size=(20, obs_dim)).astype(np.float32) for _ in range(2)]
    meta = {"task": env_id, "obs_type": "state", "action_repeat": 1, "suite": "gymnasium", "env_kwargs": {}}
    return DemoSet.from_arrays(demos, metadata=meta).save(path)


def test_a_discrete_action_space_is_named(tmp_path, capsys):
    demos = gym_demos(tmp_path / "cartpole.npz", "CartPole-v1", 4)
    argv = ["--env", "CartPole-v1", "--demos", str(demos), "--frames", "64", "--no-progress",
            "--logdir", str(tmp_path / "runs")]  # fmt: skip
    fails(train_cli.main, argv, capsys, "hold 2 demos, fewer than --num-demos 10: pass --num-demos 2")
    argv += ["--num-demos", "2"]
    fails(train_cli.main, argv, capsys, "--env CartPole-v1", "Discrete(2), not a Box of continuous actions")
    argv = ["--env", "CartPole-v1", "--policy", "examples.gym_envs:reacher_expert", "--no-progress",
            "--out", str(tmp_path / "d.npz")]  # fmt: skip
    fails(generate_demos.main, argv, capsys, "not a Box of continuous actions")


def test_a_named_function_of_the_wrong_signature_is_named(tmp_path, capsys):
    demos = gym_demos(tmp_path / "reacher.npz", "Reacher-v5", 10)
    argv = ["--env", "Reacher-v5", "--demos", str(demos), "--frames", "64", "--no-progress", "--num-demos", "2",
            "--cost-features", "posix:system", "--logdir", str(tmp_path / "runs")]  # fmt: skip
    fails(train_cli.main, argv, capsys, "--cost-features posix:system: calling it failed (TypeError")
    argv = ["--env", "Reacher-v5", "--policy", "posix:system", "--num-demos", "1", "--no-progress",
            "--out", str(tmp_path / "d.npz")]  # fmt: skip
    fails(generate_demos.main, argv, capsys, "--policy posix:system: calling it failed (TypeError")
    assert not (tmp_path / "d.npz").exists()


def test_a_buffer_too_large_to_allocate_names_the_flag(tmp_path, capsys):
    fails(train_cli.main, train_args(tmp_path, "--buffer-size", "1000000000000"), capsys,
          "cannot allocate the replay buffer", "smaller --buffer-size")  # fmt: skip


def test_sac_diverging_writes_failed_json_like_td3(tmp_path, capsys):
    argv = train_args(tmp_path, "--algo", "sac", "--lr", "1e30", "--learning-starts", "32", "--frames", "400")
    with pytest.raises(SystemExit) as info:
        train_cli.main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 1 and "Traceback" not in err and "training diverged" in err and "--lr" in err, err
    (failed,) = (tmp_path / "runs").glob("*/*/seed*/failed.json")
    assert "diverged" in json.loads(failed.read_text())["reason"]
    assert not (failed.parent / "checkpoint").exists()  # diverged before its first checkpoint: said on resume
    fails(train_cli.main, [*argv, "--resume"], capsys, "stopped because training diverged", "--overwrite")


def test_ctrl_c_is_one_line_and_exit_status_130(tmp_path, capsys, monkeypatch):
    from sb3_integration.guards import DivergenceGuard

    def interrupt(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(DivergenceGuard, "_on_step", interrupt)
    with pytest.raises(SystemExit) as info:
        train_cli.main(train_args(tmp_path))
    err = capsys.readouterr().err
    assert info.value.code == 130 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "interrupted; " in err and "no checkpoint yet" in err and "--overwrite" in err


def test_a_row_repeated_in_eval_csv_counts_once(tmp_path):
    from examples.common import read_eval_csv

    rows = [{"frames": 100, "success_rate": 0.1}, {"frames": 200, "success_rate": 0.2}]
    path = write_eval_csv(tmp_path / "eval.csv", [rows[0], rows[1], rows[1], {"frames": 100, "success_rate": 0.3}])
    assert [(r["frames"], r["success_rate"]) for r in read_eval_csv(path)] == [(100, 0.3), (200, 0.2)]


def test_an_env_run_whose_episodes_never_end_is_refused(tmp_path, capsys):
    import gymnasium as gym

    demos = gym_demos(tmp_path / "reacher.npz", "Reacher-v5", 10)
    argv = ["--env", "Reacher-v5", "--demos", str(demos), "--frames", "5k", "--no-progress", "--num-demos", "2",
            "--logdir", str(tmp_path / "runs")]  # fmt: skip
    fails(train_cli.main, [*argv, "--episode-length", "100000000"], capsys,
          "--episode-length 100000000 is longer than the whole run (--frames 5000)")  # fmt: skip
    if "ADSTest/NoTimeLimit-v0" not in gym.registry:
        gym.register("ADSTest/NoTimeLimit-v0", "gymnasium.envs.classic_control:PendulumEnv", max_episode_steps=None)
    argv[1] = "ADSTest/NoTimeLimit-v0"
    fails(train_cli.main, argv, capsys, "has no time limit", "pass --episode-length")
    assert not (tmp_path / "runs").exists()


def test_an_unknown_camera_and_a_fifo_for_demos_are_named(tmp_path, capsys):
    import os

    base = ["--task", TASK, "--frames", "100", "--logdir", str(tmp_path / "runs"), "--demo-dir", str(tmp_path / "d")]
    fails(train_cli.main, [*base, "--obs", "pixels", "--camera", "bogus"], capsys, "--camera bogus", "corner3")
    fifo = tmp_path / "demos.npz"
    os.mkfifo(fifo)
    fails(train_cli.main, [*base, "--demos", str(fifo)], capsys, "is not a regular file")  # never opened: no hang


def test_the_camera_list_is_the_scenes_own():
    from ads_wrappers.envs import METAWORLD_CAMERAS, make_metaworld_env

    env = make_metaworld_env(TASK, render_cost_view=False)
    model = env.unwrapped.model
    names = tuple(model.camera(i).name for i in range(model.ncam))
    env.close()
    assert set(names) == set(METAWORLD_CAMERAS)


def test_a_full_disk_is_one_line_naming_resume(tmp_path, capsys, monkeypatch):
    import errno
    import os

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "runs" / "eval.csv"))

    monkeypatch.setattr(train_cli, "train", full)
    fails(train_cli.main, ["--task", TASK, "--logdir", str(tmp_path / "runs")], capsys, "no space left", "--resume")
    monkeypatch.setattr(train_cli, "train", lambda args: (_ for _ in ()).throw(PermissionError("other")))
    with pytest.raises(PermissionError):  # any other OSError is not dressed up as a full disk
        train_cli.main(["--task", TASK])


def test_video_names_cost_features_in_a_task_runs_config(saved_run, capsys):
    """A (hand-edited) --task run naming --cost-features: the message says what is refused, not '--env run'."""
    config = json.loads((saved_run / "config.json").read_text())
    config["args"]["cost_features"] = "posix:system"
    (saved_run / "config.json").write_text(json.dumps(config))
    fails(video.main, [str(saved_run)], capsys, "names --cost-features posix:system", "does not import")
