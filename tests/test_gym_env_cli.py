"""``ads-train --env`` / ``ads-demos --env``: any registered Gymnasium env (here MuJoCo's Reacher-v5) from the
command line: demos from the user's expert, OT and OT+ADS runs, resume, and the errors that name the fix."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from ads_wrappers import ADSRewardWrapper  # noqa: E402
from ads_wrappers.demos import DemoSet  # noqa: E402
from examples.common import read_eval_csv  # noqa: E402
from examples.generate_demos import main as demos_main  # noqa: E402
from examples.gym_envs import SuccessFlag, load_features, load_policy, make_gym_env, parse_env_kwargs  # noqa: E402
from examples.train import main as train_main  # noqa: E402
from tests.test_cli_errors import fails  # noqa: E402

ENV = "Reacher-v5"
POLICY = "examples.gym_envs:reacher_expert"
FEATURES = "examples.gym_envs:reacher_goal_features"


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("gym_demos") / "reacher.npz"
    demos_main(["--env", ENV, "--policy", POLICY, "--num-demos", "3", "--out", str(path), "--no-progress"])
    return path


def _train_args(tmp, demos, method="ot-ads", frames=300):
    return ["--env", ENV, "--demos", str(demos), "--method", method, "--frames", str(frames), "--eval-freq", "150",
            "--eval-episodes", "1", "--learning-starts", "100", "--num-demos", "3", "--batch-size", "32",
            "--hidden", "32,32", "--checkpoint-freq", "150", "--logdir", str(tmp / "runs"),
            "--no-progress"]  # fmt: skip


def test_demos_from_a_module_function_expert(demo_file):
    demos = DemoSet.load(demo_file)
    assert len(demos) == 3 and list(demos.lengths) == [51, 51, 51]  # reset + 50 steps
    meta = demos.metadata
    assert meta["task"] == ENV and meta["obs_type"] == "state" and meta["suite"] == "gymnasium"
    assert meta["success_rate"] == "unknown"  # Reacher reports no success: nothing was checked
    final_distance = [np.linalg.norm(obs[-1][8:10]) for obs in demos.observations]
    assert max(final_distance) < 0.1  # the scripted expert reaches its goals


@pytest.mark.parametrize("method", ["ot-ads", "ot"])
def test_ot_and_ot_ads_run_and_resume_on_a_gymnasium_env(tmp_path, demo_file, method):
    directory = train_main(_train_args(tmp_path, demo_file, method))
    assert directory == tmp_path / "runs" / ENV / method / "seed1"
    config = json.loads((directory / "config.json").read_text())
    assert config["args"]["env"] == ENV and config["args"]["action_repeat"] == 1 and config["algo"] == "LeanTD3"
    rows = read_eval_csv(directory / "eval.csv")
    assert [r["frames"] for r in rows] == [150, 300] and all(r["frames"] == r["agent_steps"] for r in rows)
    assert all(r["success_rate"] is None and np.isfinite(r["env_reward_mean"]) for r in rows)  # no success key
    gammas = [r["gamma"] for r in rows]
    assert gammas == pytest.approx([0.99, 0.99]) if method == "ot" else all(0 < g < 0.99 for g in gammas)
    train_main([*_train_args(tmp_path, demo_file, method, frames=450), "--resume"])
    assert [r["frames"] for r in read_eval_csv(directory / "eval.csv")] == [150, 300, 450]


def test_cost_features_are_what_the_cost_compares(tmp_path, demo_file, capsys):
    from examples.run_setup import make_encoder
    from examples.run_spec import RunSpec

    directory = train_main([*_train_args(tmp_path, demo_file, frames=150), "--cost-features", FEATURES])
    config = json.loads((directory / "config.json").read_text())
    assert config["args"]["cost_features"] == FEATURES and config["cost"]["features"] == FEATURES
    spec = RunSpec.from_config(config["args"], base=directory)
    demos = DemoSet.load(demo_file)
    wrapper = ADSRewardWrapper(make_gym_env(ENV, seed=0), demos, encoder=make_encoder(spec, "cpu"))
    assert wrapper.demo_features[0].shape == (51, 2)  # the fingertip-to-target vector, not the state
    np.testing.assert_array_equal(wrapper.demo_features[0], demos.observations[0][:, 8:10].astype(np.float32))
    fails(train_main, [*_train_args(tmp_path, demo_file, frames=300), "--resume"], capsys, "cost_features")
    from examples.video import VideoError, render_final_policy

    with pytest.raises(VideoError, match="--env run"):  # a run directory names code: it is never imported
        render_final_policy(directory)


def test_gym_env_errors_name_the_fix(tmp_path, demo_file, capsys):
    fails(train_main, ["--env", "NoSuchEnv-v0", "--demos", str(demo_file)], capsys, "--env NoSuchEnv-v0")
    fails(train_main, ["--env", ENV, "--task", "door-unlock-v3"], capsys, "exactly one of --task")
    fails(train_main, ["--env", ENV, "--obs", "pixels", "--cost-encoder", "resnet50"], capsys, "identity cost")
    fails(train_main, ["--env", ENV, "--obs", "pixels", "--demos", str(demo_file), "--logdir", str(tmp_path)],
          capsys, "obs_type 'state', not 'pixels'", "--obs pixels")  # fmt: skip
    fails(train_main, ["--env", ENV, "--env-kwargs", "[1]"], capsys, "JSON object")
    fails(train_main, ["--env", ENV, "--cost-features", "nomodule_xyz:f"], capsys, "--cost-features", "cannot import")
    fails(train_main, ["--env", ENV, "--cost-features", "examples.gym_envs"], capsys, "give module:function")
    fails(train_main, ["--env", ENV, "--cost-features", FEATURES, "--obs", "pixels"], capsys, "--obs state")
    fails(train_main, ["--task", "door-unlock-v3", "--cost-features", FEATURES], capsys, "goes with --env")
    missing = tmp_path / "none.npz"
    fails(train_main, ["--env", ENV, "--demos", str(missing), "--logdir", str(tmp_path)], capsys,
          "ads-demos --env Reacher-v5", str(missing))  # fmt: skip
    fails(demos_main, ["--env", ENV, "--out", str(missing)], capsys, "--policy")
    fails(demos_main, ["--env", ENV, "--policy", "nomodule_xyz:f", "--out", str(missing)], capsys, "cannot import")
    fails(demos_main, ["--env", ENV, "--policy", str(tmp_path / "absent.zip"), "--out", str(missing)], capsys,
          "does not exist")  # fmt: skip
    assert not missing.exists()


def test_success_flag_and_kwargs():
    import gymnasium as gym

    class Env(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(2, np.float32), {}

        def step(self, action):
            return np.zeros(2, np.float32), 0.0, False, False, {"is_success": True}

    info = SuccessFlag(Env()).step(np.zeros(1))[-1]
    assert info["success"] is True and info["is_success"] is True
    assert parse_env_kwargs(None) == {} and parse_env_kwargs('{"a": 1}') == {"a": 1}
    with pytest.raises(ValueError, match="not a Box"):
        make_gym_env("Blackjack-v1")  # Tuple observations
    with pytest.raises(ValueError, match="module:function"):
        load_policy("just_a_name", Env())


def test_function_specs_under_the_installed_name_and_the_checkout_name(monkeypatch):
    """The installed commands see the scripts as ``ads_examples``; ``examples.X:f`` (as the docs write it from a
    checkout) falls back to it when ``examples`` itself cannot be imported; other failures stay as they are."""
    import importlib

    from examples import gym_envs

    assert load_features("ads_examples.gym_envs:reacher_goal_features").fn.__name__ == "reacher_goal_features"
    real = importlib.import_module

    def no_checkout(name, *args):
        if name == "examples" or name.startswith("examples."):
            raise ModuleNotFoundError(f"No module named {name.split('.')[0]!r}", name="examples")
        return real(name, *args)

    monkeypatch.setattr(gym_envs.importlib, "import_module", no_checkout)
    assert load_features("examples.gym_envs:reacher_goal_features").fn.__name__ == "reacher_goal_features"
    with pytest.raises(ValueError, match=r"cannot import examples.nothing_here \(No module named 'examples' \(nor "):
        load_features("examples.nothing_here:f")

    def failing_import(name, *args):  # ads_examples.broken exists and imports a package that is missing
        if name == "ads_examples.broken":
            raise ModuleNotFoundError("No module named 'no_such_dependency'", name="no_such_dependency")
        return no_checkout(name, *args)

    monkeypatch.setattr(gym_envs.importlib, "import_module", failing_import)
    with pytest.raises(ValueError, match="No module named 'no_such_dependency'"):
        load_features("examples.broken:f")
    with pytest.raises(ValueError, match="cannot import posixpath_not_there"):
        load_features("posixpath_not_there:f")


@pytest.mark.slow
def test_sweep_runs_gymnasium_envs(tmp_path, demo_file, capsys):
    from benchmarks import sweep

    argv = ["--envs", ENV, "--methods", "ot-ads", "--seeds", "1", "--frames", "200", "--logdir", str(tmp_path),
            "--jobs", "1", "--", "--demos", str(demo_file), "--eval-freq", "100", "--eval-episodes", "1",
            "--learning-starts", "50", "--num-demos", "3", "--hidden", "16", "--checkpoint-freq", "0"]  # fmt: skip
    (spec,) = sweep.plan(sweep.build_parser().parse_args(argv))
    assert spec.gym_env and sweep.command(spec, "new")[3:5] == ["--env", ENV]
    (result,) = sweep.main(argv)
    assert result["status"] == "finished", result
    rows = read_eval_csv(tmp_path / ENV / "ot-ads" / "seed1" / "eval.csv")
    assert [r["frames"] for r in rows] == [100, 200]
    fails(sweep.main, ["--envs", "NoSuchEnv-v0", "--methods", "ot", "--seeds", "1", "--frames", "10"], capsys,
          "--envs")  # fmt: skip


def test_the_report_scores_an_env_without_success_by_its_return(tmp_path, demo_file):
    from benchmarks import report

    for method in ("ot-ads", "ot"):
        train_main(_train_args(tmp_path, demo_file, method))
    summary = report.main([str(tmp_path / "runs"), "--reps", "100"])
    entries = {e["method"]: e for e in summary["table"]}
    assert all(e["score"] == "env_reward_mean" and "mean_success" not in e for e in entries.values())
    rows = read_eval_csv(tmp_path / "runs" / ENV / "ot" / "seed1" / "eval.csv")
    assert entries["ot"]["mean_return"]["estimate"] == pytest.approx(np.mean([r["env_reward_mean"] for r in rows]))
    (cell,) = summary["per_task_improvement"]
    assert cell["task"] == ENV and cell["other"] == "ot" and cell["estimate"] in (0.0, 0.5, 1.0)
    assert summary["improvement"] == {} and summary["iqm"] == {}  # returns do not pool across tasks
    text = (tmp_path / "runs" / "report.md").read_text()
    assert "scored by the env's return" in text and f"| {ENV} | ot-ads | 1 |" in text


def test_pixel_observation_is_a_shifting_stack_of_renders():
    from examples.gym_envs import PixelObservation

    env = make_gym_env(ENV, seed=0, pixels=(32, 3))
    assert isinstance(env, PixelObservation) and env.observation_space.shape == (9, 32, 32)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.uint8 and info["state"].shape == (10,)
    assert np.array_equal(obs[:3], obs[3:6]) and np.array_equal(obs[3:6], obs[6:])  # reset: its first frame x3
    nxt, *_, info = env.step(env.action_space.sample())
    assert np.array_equal(nxt[:6], obs[3:]) and "state" in info  # shifted by one frame: the frame buffer's rule
    env.close()
    with pytest.raises(ValueError, match="rgb_array"):
        PixelObservation(make_gym_env(ENV), 32, 3)


@pytest.mark.slow
def test_pixels_through_the_env_render_end_to_end(tmp_path):
    demos = tmp_path / "reacher-pixels.npz"
    demos_main(["--env", ENV, "--obs", "pixels", "--policy", POLICY, "--num-demos", "2", "--out", str(demos),
                "--no-progress", "--episode-length", "20"])  # fmt: skip
    recorded = DemoSet.load(demos)
    assert recorded.observations[0].shape == (21, 9, 84, 84) and recorded.metadata["obs_type"] == "pixels"
    argv = ["--env", ENV, "--obs", "pixels", "--demos", str(demos), "--method", "ot-ads", "--frames", "60",
            "--eval-freq", "40", "--eval-episodes", "1", "--learning-starts", "20", "--num-demos", "2",
            "--batch-size", "8", "--buffer-size", "200", "--episode-length", "20", "--checkpoint-freq", "0",
            "--logdir", str(tmp_path / "runs"), "--no-progress"]  # fmt: skip
    directory = train_main(argv)
    config = json.loads((directory / "config.json").read_text())
    assert config["algo"] == "DrQTD3" and config["cost"] == {"encoder": "identity", "input": "newest_frame",
                                                             "metric": "cosine"}  # fmt: skip
    rows = read_eval_csv(directory / "eval.csv")
    assert [r["frames"] for r in rows] == [40, 60] and all(0 < r["gamma"] < 1 for r in rows)


def test_a_budget_mostly_spent_on_seed_frames_is_noted(tmp_path, capsys):
    """The CPU preset's 12k random frames on a 20k-frame run: the run says so, and names --learning-starts."""
    from examples.run_spec import resolve_args
    from examples.train import _note_seed_frames
    from examples.train import build_parser as train_parser

    spec = resolve_args(train_parser().parse_args(["--env", "Pendulum-v1", "--frames", "20000"]))
    _note_seed_frames(spec, {"learning_starts": 12_000})
    err = capsys.readouterr().err
    assert "collects 12000 frames with random actions" in err and "60% of --frames 20000" in err
    assert "--learning-starts" in err
    _note_seed_frames(spec, {"learning_starts": 2_000})  # 10 %: nothing to say
    assert capsys.readouterr().err == ""
