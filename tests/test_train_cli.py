"""Smoke tests of ``examples.train``: tiny state and pixel runs, resume, and every bad-input error."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from ads_wrappers.demos import DemoSet
from examples.common import read_eval_csv
from examples.train import main as train_main
from examples.train import parse_method

TASK = "door-unlock-v3"  # 125 env steps -> 63 agent steps per episode with action repeat 2
TINY = [
    "--task", TASK, "--eval-episodes", "1", "--num-demos", "2", "--batch-size", "32",
    "--buffer-size", "2000", "--hidden", "32,32", "--learning-starts", "64", "--no-progress",
    "--torch-threads", "1",
]  # fmt: skip


def _state_args(tmp: Path, *extra: str, frames: int = 256) -> list[str]:
    return [
        *TINY, "--obs", "state", "--method", "ot-ads", "--frames", str(frames), "--eval-freq", "126",
        "--checkpoint-freq", "128", "--demo-dir", str(tmp / "demos"), "--logdir", str(tmp / "runs"), *extra,
    ]  # fmt: skip


@pytest.fixture(scope="module")
def state_run(tmp_path_factory):
    """One tiny state run (records its demos on the fly): 256 frames = 128 agent steps."""
    tmp = tmp_path_factory.mktemp("train_state")
    directory = train_main(_state_args(tmp))
    return tmp, directory


def _error(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as info:
        train_main(argv)
    assert info.value.code == 2
    return capsys.readouterr().err


@pytest.mark.slow
def test_state_smoke_writes_logs_checkpoint_and_eval_csv(state_run):
    tmp, directory = state_run
    assert directory == tmp / "runs" / TASK / "ot-ads" / "seed1"
    assert (tmp / "demos" / f"{TASK}-state.npz").is_file()  # recorded and saved on the fly
    config = json.loads((directory / "config.json").read_text())
    assert config["args"]["task"] == TASK and config["frames_per_agent_step"] == 2
    assert config["cost"] == {"encoder": "identity", "input": "observation", "metric": "euclidean"}
    assert config["algo"] == "LeanTD3" and config["hyperparameters"]["batch_size"] == 32
    # no machine's absolute paths: they are relative to the run directory
    assert config["demos"]["path"] == f"../../../../demos/{TASK}-state.npz" and config["args"]["logdir"] == "../../.."
    assert config["paths_relative_to"] == "run"
    assert (directory / config["demos"]["path"]).resolve() == (tmp / "demos" / f"{TASK}-state.npz").resolve()
    rows = read_eval_csv(directory / "eval.csv")
    # eval every 126 frames = 63 agent steps: frames 126 and 252, and the final policy at 256 (always
    # evaluated when training ends); frames = agent steps * action repeat
    assert [r["frames"] for r in rows] == [126, 252, 256]
    assert all(r["frames"] == 2 * r["agent_steps"] for r in rows)
    for row in rows:
        assert 0.0 <= row["success_rate"] <= 1.0
        assert 0.0 < row["gamma"] < 1.0 and row["k"] >= 1
        assert np.isfinite(row["env_reward_mean"])
    assert (directory / "progress.csv").stat().st_size > 0
    assert list(directory.glob("events.out.tfevents.*"))
    checkpoint = directory / "checkpoint"
    for name in ("weights.pt", "replay_buffer.npz", "ads_state.json", "model.zip", "manifest.json", "train_state.json"):
        assert (checkpoint / name).is_file(), name
    assert json.loads((checkpoint / "train_state.json").read_text())["frames"] == 256
    assert json.loads((checkpoint / "manifest.json").read_text())["num_timesteps"] == 128
    assert not (directory / ".checkpoint.tmp").exists() and not (directory / ".checkpoint.old").exists()


@pytest.mark.slow
def test_resume_continues_from_the_saved_frame_count(state_run, capsys):
    tmp, directory = state_run
    before = json.loads((directory / "checkpoint" / "manifest.json").read_text())
    # the settings must match: another eval count is refused before anything runs
    err = _error(capsys, _state_args(tmp, "--resume", "--eval-episodes", "2", frames=384))
    assert "settings differ" in err and "--eval-episodes: saved 1, now 2" in err
    # starting again over an existing run without --resume is refused too
    assert "already holds a run" in _error(capsys, _state_args(tmp, frames=384))

    # a save killed mid-way left a (complete-looking) temporary checkpoint: removed, never resumed from
    stale = directory / ".checkpoint.tmp"
    stale.mkdir()
    (stale / "train_state.json").write_text(json.dumps({"frames": 10_000, "agent_steps": 5_000}))
    train_main(_state_args(tmp, "--resume", frames=384))
    assert not stale.exists()
    rows = read_eval_csv(directory / "eval.csv")
    # the first run's three kept; 378 and the final 384 from the resumed run
    assert [r["frames"] for r in rows] == [126, 252, 256, 378, 384]
    after = json.loads((directory / "checkpoint" / "manifest.json").read_text())
    assert after["num_timesteps"] == 192
    assert after["reward_scale"] == before["reward_scale"]  # the first episode's scale is kept
    assert after["k"] >= before["k"]
    assert rows[3]["wall_time_s"] >= rows[2]["wall_time_s"]
    assert rows[2]["cpu_time_s"] > 0 and rows[3]["cpu_time_s"] >= rows[2]["cpu_time_s"]  # carried over the resume
    with open(directory / "progress.csv", newline="") as f:
        steps = [float(r["time/total_timesteps"]) for r in csv.DictReader(f) if r.get("time/total_timesteps")]
    assert max(steps) > 128 and steps == sorted(steps)  # one continued progress.csv
    # at the budget already: nothing to do
    train_main(_state_args(tmp, "--resume", frames=384))
    assert len(read_eval_csv(directory / "eval.csv")) == 5


@pytest.mark.slow
def test_pixel_smoke_identity_cost_encoder(tmp_path):
    directory = train_main([
        *TINY, "--obs", "pixels", "--method", "ot", "--cost-encoder", "identity", "--img-size", "32",
        "--cost-view-size", "32", "--fast-render", "--frames", "128", "--eval-freq", "126",
        "--buffer-size", "500", "--batch-size", "16", "--demo-dir", str(tmp_path / "demos"),
        "--logdir", str(tmp_path / "runs"),
    ])  # fmt: skip
    config = json.loads((directory / "config.json").read_text())
    assert config["algo"] == "DrQTD3" and config["cost"]["input"] == "newest_frame"  # no 224 px render
    assert config["cost"]["metric"] == "cosine"
    demos = DemoSet.load(tmp_path / "demos" / f"{TASK}-pixels.npz")
    assert demos.cost_views is None  # the identity cost reads the agent's frames: none recorded
    rows = read_eval_csv(directory / "eval.csv")
    assert [r["frames"] for r in rows] == [126, 128]  # the final policy is always evaluated
    assert rows[0]["gamma"] == pytest.approx(0.99)  # the OT baseline keeps its discount
    assert (directory / "checkpoint" / "model.zip").is_file()
    assert (tmp_path / "demos" / f"{TASK}-pixels.npz").is_file()


@pytest.mark.slow
def test_pixel_policy_with_the_state_cost(tmp_path, capsys):
    """``--cost-encoder state``: the policy sees pixels, the OT cost and the recognizer the simulator's states
    (recorded in the demos as their cost views); demos without the states are refused."""
    args = [
        *TINY, "--obs", "pixels", "--method", "ot-ads", "--cost-encoder", "state", "--img-size", "32",
        "--fast-render", "--frames", "128", "--eval-freq", "126", "--buffer-size", "500", "--batch-size", "16",
        "--demo-dir", str(tmp_path / "demos"), "--logdir", str(tmp_path / "runs"),
    ]  # fmt: skip
    directory = train_main(args)
    config = json.loads((directory / "config.json").read_text())
    assert config["cost"] == {"encoder": "state", "input": "simulator_state", "metric": "euclidean"}
    demos = DemoSet.load(tmp_path / "demos" / f"{TASK}-pixels-state-cost.npz")
    assert demos.observations[0].shape[1:] == (9, 32, 32) and demos.cost_views[0].shape[1:] == (39,)
    assert demos.metadata["cost_view_kind"] == "state"
    rows = read_eval_csv(directory / "eval.csv")
    assert rows[-1]["demo_progress"] is not None and rows[-1]["proxy_reward_mean"] < 0
    identity = [*args[: args.index("state")], "identity", *args[args.index("state") + 1 :]]
    train_main(identity + ["--logdir", str(tmp_path / "runs2")])  # records TASK-pixels.npz: no states in it
    err = _error(capsys, [*args, "--demos", str(tmp_path / "demos" / f"{TASK}-pixels.npz"), "--overwrite"])
    assert "hold no simulator states" in err and "omit --demos" in err  # the expert then records the states
    err = _error(capsys, _state_args(tmp_path, "--cost-encoder", "state"))
    assert "--cost-encoder state" in err and "--obs pixels" in err


def test_unknown_task_names_close_matches(tmp_path, capsys):
    err = _error(capsys, _state_args(tmp_path, "--task", "door-unlok-v3"))
    assert "Unknown Meta-World task 'door-unlok-v3'" in err and "door-unlock-v3" in err
    assert not (tmp_path / "runs").exists()


def test_unknown_method(tmp_path, capsys):
    err = _error(capsys, _state_args(tmp_path, "--method", "ot-adss"))
    assert "Unknown method 'ot-adss'" in err and "'ot-ads'" in err
    assert not (tmp_path / "runs").exists()
    assert parse_method("ot-gamma0.9").fixed_gamma == pytest.approx(0.9)
    assert parse_method("ot").fixed_gamma == pytest.approx(0.99) and parse_method("ot-ads").fixed_gamma is None


def _save_demos(path: Path, task: str, obs_type: str) -> Path:

    rng = np.random.default_rng(0)
    demos = [rng.normal(size=(64, 39)).astype(np.float32) for _ in range(2)]
    meta = {"task": task, "obs_type": obs_type, "action_repeat": 2, "episode_length": 125}
    return DemoSet.from_arrays(demos, metadata=meta).save(path)


def test_demos_of_another_task_are_refused(tmp_path, capsys):
    path = _save_demos(tmp_path / "lock.npz", "door-lock-v3", "state")
    err = _error(capsys, _state_args(tmp_path, "--demos", str(path)))
    assert "recorded for task 'door-lock-v3', not 'door-unlock-v3'" in err
    assert not (tmp_path / "runs" / TASK / "ot-ads" / "seed1" / "config.json").exists()


def test_demos_of_another_obs_type_are_refused(tmp_path, capsys):
    path = _save_demos(tmp_path / "px.npz", TASK, "pixels")
    err = _error(capsys, _state_args(tmp_path, "--demos", str(path)))
    assert "recorded for obs_type 'pixels', not 'state'" in err


def test_demos_with_other_env_settings_or_missing_file_are_refused(tmp_path, capsys):
    path = _save_demos(tmp_path / "ok.npz", TASK, "state")
    err = _error(capsys, _state_args(tmp_path, "--demos", str(path), "--action-repeat", "4"))
    assert "other environment settings" in err and "action_repeat=2 (run: 4)" in err
    err = _error(capsys, _state_args(tmp_path, "--demos", str(tmp_path / "missing.npz")))
    assert "does not exist" in err


def test_unwritable_logdir(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    err = _error(capsys, _state_args(tmp_path, "--logdir", str(blocker / "runs")))
    assert "not writable" in err and "--logdir" in err


def test_resume_without_a_run_and_missing_resnet_weights(tmp_path, capsys):
    assert "holds no run" in _error(capsys, _state_args(tmp_path, "--resume"))
    err = _error(capsys, [
        *TINY, "--obs", "pixels", "--frames", "128", "--resnet-weights", str(tmp_path / "missing.pth"),
        "--demo-dir", str(tmp_path / "demos"), "--logdir", str(tmp_path / "runs"),
    ])  # fmt: skip
    assert "missing.pth" in err and "--cost-encoder identity" in err
    assert not (tmp_path / "demos").exists()  # failed before recording demos


# ---------------------------------------------------------------------- devices, versions, stale checkpoints
def test_cuda_device_without_cuda_is_a_usage_error(tmp_path, capsys, monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    err = _error(capsys, _state_args(tmp_path, "--device", "cuda:0"))
    assert "--device 'cuda:0': no CUDA device is available" in err and "--device cpu" in err
    assert "Traceback" not in err
    assert not (tmp_path / "runs").exists() and not (tmp_path / "demos").exists()  # before anything started


def test_cuda_index_out_of_range_and_unknown_device_types(monkeypatch):
    import torch

    from examples.run_setup import resolve_device
    from examples.run_spec import TrainError

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("cuda:1") == "cuda:1" and resolve_device("cuda") == "cuda"
    with pytest.raises(TrainError, match=r"has 2 cuda device\(s\), cuda:0 to cuda:1"):
        resolve_device("cuda:2")
    with pytest.raises(TrainError, match="Invalid --device 'gpu0'"):
        resolve_device("gpu0")
    with pytest.raises(TrainError, match="device type 'meta' is not supported"):
        resolve_device("meta")
    assert resolve_device("cpu") == "cpu"


def test_config_records_installed_versions(state_run):
    import importlib.metadata

    _, directory = state_run
    versions = json.loads((directory / "config.json").read_text())["versions"]
    for key, dist in (("metaworld", "metaworld"), ("stable_baselines3", "stable-baselines3"), ("torch", "torch")):
        assert versions[key] == importlib.metadata.version(dist)
    assert "?" not in versions.values()


def test_clean_stale_checkpoints(tmp_path):
    from examples.monitor import clean_stale_checkpoints, find_checkpoint

    tmp, old, final = tmp_path / ".checkpoint.tmp", tmp_path / ".checkpoint.old", tmp_path / "checkpoint"
    for path in (tmp, old):
        path.mkdir()
        (path / "train_state.json").write_text('{"frames": 1}')
    # no checkpoint/ (a swap cut short): .checkpoint.old/ is the one to resume from; .checkpoint.tmp/ never
    assert clean_stale_checkpoints(tmp_path) == [tmp]
    assert find_checkpoint(tmp_path) == old
    final.mkdir()
    (final / "train_state.json").write_text('{"frames": 2}')
    tmp.mkdir()
    assert sorted(clean_stale_checkpoints(tmp_path)) == sorted([tmp, old])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]


def test_help_lists_every_method_with_its_section(capsys):
    with pytest.raises(SystemExit) as info:
        train_main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for piece in ("-ads-paper", "-gamma<G>", "-exp<N>", "-trunc-linear<N>", "-trunc-k", "-tiers<N>", "-tiers-k",
                  "goal-only rewards", "LIS rewards", "[Sec. 4.2]", "[App. C.4]", "[App. C.5]"):  # fmt: skip
        assert piece in out, piece


@pytest.mark.slow
@pytest.mark.parametrize("method", ["lis-ads-paper", "goal-trunc-k"])
def test_registry_methods_run_and_resume(state_run, method):
    tmp, _ = state_run  # reuses its recorded demos
    directory = train_main(_state_args(tmp, "--method", method))
    assert directory == tmp / "runs" / TASK / method / "seed1"
    config = json.loads((directory / "config.json").read_text())
    expected = parse_method(method)
    assert config["method"]["name"] == method and config["method"]["reward"] == expected.reward
    assert config["method"]["schedule"] == expected.schedule.spec() and config["method"]["fixed_gamma"] is None
    rows = read_eval_csv(directory / "eval.csv")
    assert [r["frames"] for r in rows] == [126, 252, 256]  # evaluations also when the recognizer learns from episodes
    if method == "goal-trunc-k":
        assert [r["gamma"] for r in rows] == pytest.approx([0.99, 0.99, 0.99])
        train_main(_state_args(tmp, "--method", method, "--resume", frames=384))
        assert [r["frames"] for r in read_eval_csv(directory / "eval.csv")] == [126, 252, 256, 378, 384]
    else:
        assert all(0.0 < r["gamma"] < 1.0 for r in rows)


@pytest.mark.slow
def test_pixel_runs_render_in_parallel_workers(tmp_path):
    """Pixel runs with several envs step them in SubprocVecEnv workers (one process each)."""
    import argparse

    from examples.run_setup import vec_env_class

    ns = argparse.Namespace(obs="pixels", n_envs=2, vec_env="auto")
    assert vec_env_class(ns).__name__ == "SubprocVecEnv"
    assert vec_env_class(argparse.Namespace(obs="state", n_envs=2, vec_env="auto")).__name__ == "DummyVecEnv"
    assert vec_env_class(argparse.Namespace(obs="pixels", n_envs=1, vec_env="auto")).__name__ == "DummyVecEnv"
    directory = train_main([
        *TINY, "--obs", "pixels", "--method", "ot-ads", "--cost-encoder", "identity", "--img-size", "32",
        "--fast-render", "--frames", "256", "--eval-freq", "252", "--n-envs", "2",
        "--buffer-size", "500", "--batch-size", "16", "--demo-dir", str(tmp_path / "demos"),
        "--logdir", str(tmp_path / "runs"), "--checkpoint-freq", "0",
    ])  # fmt: skip
    rows = read_eval_csv(directory / "eval.csv")
    assert [r["frames"] for r in rows] == [252, 256]
    params = json.loads((directory / "config.json").read_text())["hyperparameters"]
    assert params["train_freq"] == 2 and params["gradient_steps"] == 2  # one update per 2 transitions, as 1 env
    assert rows[0]["k"] >= 12 and 0 < rows[0]["gamma"] < 1  # ADS columns filled from the workers' episodes


def test_fast_render_defaults_to_on_without_a_gpu(monkeypatch):
    import torch

    from examples.generate_demos import default_fast_render

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert default_fast_render() is True
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert default_fast_render() is False


@pytest.mark.parametrize(("extra", "n_envs", "expected"), [
    ((), 1, (1, 1)),  # the CPU state preset: one update per agent step
    (("--preset", "paper"), 1, (2, 1)),  # Table 1 / DrQ-v2: one update every 2 agent steps
    (("--train-freq", "2"), 1, (2, 1)),
    (("--train-freq", "1", "--gradient-steps", "2"), 2, (1, 4)),  # 2 per agent step, scaled by the 2 envs
])  # fmt: skip
def test_update_ratio_overrides_reach_the_learner(extra, n_envs, expected):
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    from examples.run_setup import hyperparams
    from examples.run_spec import resolve_args
    from examples.train import build_parser

    args = resolve_args(build_parser().parse_args(["--task", TASK, "--n-envs", str(n_envs), *extra]))
    venv = DummyVecEnv([lambda: gym.make("Pendulum-v1")] * n_envs)
    params = hyperparams(args, venv)
    assert (params["train_freq"], params["gradient_steps"]) == expected


def test_update_ratio_flags_refuse_zero(capsys):
    assert "--train-freq" in _error(capsys, ["--task", TASK, "--train-freq", "0"])


@pytest.mark.slow
@pytest.mark.parametrize("method", ["gaifo-ads"])
def test_pixel_gaifo_runs_through_the_frame_buffer(tmp_path, method):
    """GAIfO on pixels reads the frames it scores through the buffer's accessor (ADSFrameReplayBuffer keeps
    no next_observations array), both when relabelling an episode and when training the discriminator."""
    directory = train_main([
        *TINY, "--obs", "pixels", "--method", method, "--cost-encoder", "identity", "--img-size", "32",
        "--fast-render", "--frames", "256", "--eval-freq", "252", "--buffer-size", "500", "--batch-size", "16",
        "--demo-dir", str(tmp_path / "demos"), "--logdir", str(tmp_path / "runs"), "--checkpoint-freq", "0",
    ])  # fmt: skip
    config = json.loads((directory / "config.json").read_text())
    assert config["algo"] == "DrQTD3" and config["method"]["reward"] == "gaifo"
    rows = read_eval_csv(directory / "eval.csv")
    assert [r["frames"] for r in rows] == [252, 256] and all(0 < r["gamma"] < 1 for r in rows)


def test_env_method_trains_on_the_envs_reward_and_logs_demo_progress(state_run):
    """``--method env``: the ceiling's learner sees the env's own return; every row has the demo progress and the
    task's real sub-goals; ``--stop-at-success 0`` ends it at its first evaluation, which the sweep counts done."""
    from benchmarks.sweep import SweepRun, run_state

    tmp, _ = state_run
    argv = _state_args(tmp, "--stop-at-success", "0")
    argv[argv.index("--method") + 1] = "env"
    directory = train_main(argv)
    rows = read_eval_csv(directory / "eval.csv")
    assert [r["frames"] for r in rows] == [126]  # stopped at its first evaluation
    (row,) = rows
    assert row["proxy_reward_mean"] == pytest.approx(row["env_reward_mean"], rel=1e-6)  # reward scale 1
    assert row["gamma"] == pytest.approx(0.99)
    config = json.loads((directory / "config.json").read_text())
    lengths = config["demos"]["lengths"]
    assert row["demo_progress"] == pytest.approx(row["k"] / min(lengths))
    assert 0.0 <= row["prefix_fraction"] <= 1.0
    assert row["subgoal_reach_rate"] is not None and row["subgoal_move_rate"] is not None  # door-unlock's stages
    assert config["method"]["reward"] == "env" and config["method"]["reward_scale"] == 1.0
    state = json.loads((directory / "checkpoint" / "train_state.json").read_text())
    assert state["frames"] == 126 and state["stopped_at_success"] == 0.0
    sweep_run = SweepRun(TASK, "env", 1, 256, "state", tmp / "runs", ())
    assert run_state(sweep_run) == ("done", 126)
