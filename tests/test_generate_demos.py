"""Tests of examples/generate_demos.py (scripted Meta-World demos through DemoSet)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ads_wrappers.envs.metaworld")  # sets MUJOCO_GL before mujoco is imported

from ads_wrappers.demos import DemoSet  # noqa: E402
from ads_wrappers.envs import PAPER_TASKS, make_metaworld_env, task_spec  # noqa: E402
from examples.generate_demos import generate_demos, main  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("task", PAPER_TASKS)
def test_state_demos_for_paper_tasks(task):
    demos = generate_demos(task, 1, "state", seed=0, progress=False)
    spec = task_spec(task)
    horizon = math.ceil(spec.episode_length / 2)
    assert len(demos) == 1
    assert demos.observations[0].shape == (horizon + 1, 39)
    assert demos.dtype == np.float32
    assert demos.cost_views is None
    meta = demos.metadata
    assert meta["task"] == task and meta["obs_type"] == "state"
    assert meta["camera"] == spec.camera and meta["episode_length"] == spec.episode_length
    assert meta["action_repeat"] == 2 and meta["horizon"] == horizon
    assert meta["frame_stack"] == 3 and meta["img_size"] == 84 and meta["seed"] == 0
    demos.validate(make_metaworld_env(task).observation_space)


def test_state_demos_are_seeded_and_differ_between_episodes():
    a = generate_demos("button-press-v3", 2, "state", seed=3, progress=False)
    b = generate_demos("button-press-v3", 2, "state", seed=3, progress=False)
    for x, y in zip(a.observations, b.observations):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a.observations[0][0], a.observations[1][0])  # new variation per episode


def test_pixel_demo_with_cost_views(tmp_path):
    demos = generate_demos("door-unlock-v3", 1, "pixels", seed=0, fast_render=True, episode_length=60, progress=False)
    obs, views = demos.observations[0], demos.cost_views[0]
    assert obs.shape == (31, 9, 84, 84) and obs.dtype == np.uint8
    assert views.shape == (31, 224, 224, 3) and views.dtype == np.uint8
    np.testing.assert_array_equal(obs[0, 0:3], obs[0, 6:9])  # reset stack holds the first frame
    assert not np.array_equal(views[0], views[-1])
    meta = demos.metadata
    assert meta["obs_type"] == "pixels" and meta["fast_render"] is True and meta["cost_views"] is True
    assert meta["episode_length"] == 60 and meta["camera"] == "corner"
    loaded = DemoSet.load(demos.save(tmp_path / "pix.npz"))
    np.testing.assert_array_equal(loaded.cost_views[0], views)


def test_generate_demos_rejects_bad_input():
    with pytest.raises(ValueError, match="Unknown Meta-World task"):
        generate_demos("basketbal-v3", 1)
    with pytest.raises(ValueError, match="obs_type"):
        generate_demos("basketball-v3", 1, "rgb")


def test_cli_main_writes_demos(tmp_path, capsys):
    out = tmp_path / "sub" / "demos.npz"
    path = main(["--task", "button-press-v3", "--num-demos", "2", "--obs", "state", "--out", str(out)])
    assert path == out and out.is_file()
    demos = DemoSet.load(out)
    assert len(demos) == 2 and demos.metadata["task"] == "button-press-v3"
    assert "saved 2 demos" in capsys.readouterr().err
    assert not list(out.parent.glob("*.tmp"))


def test_cli_default_output_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = main(["--task", "reach-v3", "--num-demos", "1", "--no-progress", "--seed", "1"])
    assert path == Path("demos") / "reach-v3-state.npz"
    assert DemoSet.load(tmp_path / path).metadata["seed"] == 1


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--task", "basketbal-v3"], "Did you mean"),
        (["--task", "basketball-v3", "--obs", "rgb"], "invalid choice"),
        (["--task", "basketball-v3", "--num-demos", "0"], "num-demos"),
        (["--task", "basketball-v3", "--camera", "nope"], "camera"),
    ],
)
def test_cli_bad_input_exits_with_usage_error(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_cli_end_to_end_subprocess(tmp_path):
    out = tmp_path / "basketball-v3.npz"
    cmd = [sys.executable, "-m", "examples.generate_demos", "--task", "basketball-v3", "--num-demos", "2"]
    cmd += ["--obs", "state", "--out", str(out), "--seed", "0"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])}
    result = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    demos = DemoSet.load(out)
    assert len(demos) == 2 and demos.lengths == [89, 89]
    assert demos.metadata["success_rate"] > 0


def _no_recording(*args, **kwargs):
    raise AssertionError("recorded demos although the output path is unusable")


@pytest.mark.parametrize("kind", ["parent_is_file", "out_is_directory"])
def test_cli_unusable_out_is_a_usage_error_before_recording(tmp_path, capsys, monkeypatch, kind):
    import examples.generate_demos as gd

    monkeypatch.setattr(gd, "generate_demos", _no_recording)
    if kind == "parent_is_file":
        (tmp_path / "a_file").write_text("x")
        out, message = tmp_path / "a_file" / "sub" / "d.npz", "a_file is a file, not a folder"
    else:
        (tmp_path / "d.npz").mkdir()
        out, message = tmp_path / "d.npz", "is a directory"
    with pytest.raises(SystemExit) as exit_info:
        main(["--task", "reach-v3", "--num-demos", "1", "--out", str(out)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "--out" in err and "Traceback" not in err


def test_train_refuses_an_unusable_demo_dir_before_recording(tmp_path, capsys, monkeypatch):
    import examples.run_demos as run_demos
    from examples.train import main as train_main

    monkeypatch.setattr(run_demos, "generate_demos", _no_recording)
    (tmp_path / "a_file").write_text("x")
    argv = ["--task", "reach-v3", "--frames", "64", "--no-progress", "--demo-dir", str(tmp_path / "a_file")]
    with pytest.raises(SystemExit) as exit_info:
        train_main([*argv, "--logdir", str(tmp_path / "runs")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and "--demo-dir" in err


def test_settings_dataclass_and_keywords_give_the_same_demos():
    from ads_wrappers.envs import MetaWorldSettings

    a = generate_demos("reach-v3", 1, seed=2, settings=MetaWorldSettings(action_repeat=3), progress=False)
    b = generate_demos("reach-v3", 1, seed=2, action_repeat=3, progress=False)
    np.testing.assert_array_equal(a.observations[0], b.observations[0])
    assert a.metadata == b.metadata and a.metadata["action_repeat"] == 3


def test_metadata_keys_are_unchanged():
    """Demo files written before MetaWorldSettings hold exactly these keys; train checks them by name."""
    meta = generate_demos("reach-v3", 1, seed=0, episode_length=40, progress=False).metadata
    settings_keys = {"action_repeat", "episode_length", "camera", "img_size", "frame_stack", "cost_view_size"}
    assert settings_keys | {"fast_render", "task", "obs_type", "horizon", "cost_views", "policy", "suite"} <= set(meta)
    assert meta["episode_length"] == 40 and meta["camera"] == "corner" and meta["fast_render"] is False


def test_state_views_record_the_simulators_states_and_exclude_cost_views(tmp_path, capsys):
    out = tmp_path / "d.npz"
    main(["--task", "door-unlock-v3", "--num-demos", "1", "--state-views", "--no-progress", "--out", str(out)])
    demos = DemoSet.load(out)
    assert demos.cost_views[0].shape == (len(demos.observations[0]), 39) and demos.metadata["cost_view_kind"] == "state"
    np.testing.assert_array_equal(demos.cost_views[0], demos.observations[0])  # state runs: the states themselves
    with pytest.raises(SystemExit) as info:
        main(["--task", "door-unlock-v3", "--state-views", "--cost-views", "--out", str(out)])
    assert info.value.code == 2 and "give one" in capsys.readouterr().err
