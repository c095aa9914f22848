"""Tests of the Meta-World factory (ads_wrappers.envs.metaworld)."""

from __future__ import annotations

import math
import os
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("metaworld")
mujoco = pytest.importorskip("mujoco")

from ads_wrappers.envs import (  # noqa: E402
    DEFAULT_CAMERA,
    DEFAULT_EPISODE_LENGTH,
    PAPER_TASKS,
    UPSIDE_DOWN_CAMERAS,
    expert_policy,
    list_tasks,
    make_metaworld_env,
    metaworld_cost_view,
    metaworld_env_fn,
    metaworld_state_view,
    task_spec,
)
from ads_wrappers.envs import metaworld as mw  # noqa: E402
from ads_wrappers.envs.mujoco_render import CameraRenderer  # noqa: E402

# Reference implementation: episode length (env steps) and camera of the paper tasks.
REFERENCE_SPECS = {
    "assembly-v3": (175, "corner"),
    "basketball-v3": (175, "corner"),
    "pick-place-wall-v3": (175, "corner3"),
    "hammer-v3": (125, "corner3"),
    "door-unlock-v3": (125, "corner"),
    "lever-pull-v3": (125, "corner4"),
    "stick-push-v3": (125, "corner"),
    "door-lock-v3": (125, "corner"),
    "door-open-v3": (125, "corner3"),
    "button-press-v3": (125, "corner"),
}


def _run_episode(env: gym.Env, policy=None) -> tuple[int, list[dict]]:
    """Step until the episode ends; return the number of agent steps and the step infos."""
    _, info = env.reset()
    infos, done = [], False
    while not done:
        action = policy(info["state"]) if policy else np.zeros(4, dtype=np.float32)
        _, _, terminated, truncated, info = env.step(action)
        infos.append(info)
        done = terminated or truncated
    return len(infos), infos


# ---------------------------------------------------------------------------- task table


def test_list_tasks_and_paper_tasks():
    tasks = list_tasks()
    assert len(tasks) == 50
    assert tasks == sorted(tasks)
    assert all(t.endswith("-v3") for t in tasks)
    assert set(PAPER_TASKS) == set(REFERENCE_SPECS)
    assert set(PAPER_TASKS) <= set(tasks)


@pytest.mark.parametrize("task", sorted(REFERENCE_SPECS))
def test_paper_task_specs_match_reference(task):
    spec = task_spec(task)
    assert (spec.episode_length, spec.camera) == REFERENCE_SPECS[task]


def test_other_tasks_have_defaults():
    for task in set(list_tasks()) - set(PAPER_TASKS):
        spec = task_spec(task)
        assert spec.camera == DEFAULT_CAMERA
        assert spec.episode_length >= DEFAULT_EPISODE_LENGTH
    assert task_spec("reach-v3").episode_length == DEFAULT_EPISODE_LENGTH


def test_upside_down_cameras_match_camera_geometry():
    """A camera renders upside down when its image-up axis points below the horizon."""
    env = make_metaworld_env("basketball-v3")
    model, data = env.unwrapped.model, env.unwrapped.data
    mujoco.mj_forward(model, data)
    for cam in ("topview", "corner", "corner2", "corner3", "corner4"):
        up = data.cam_xmat[model.camera(cam).id].reshape(3, 3)[:, 1]
        assert (up[2] < 0) == (cam in UPSIDE_DOWN_CAMERAS), cam
    env.close()


# ---------------------------------------------------------------------------- errors


def test_unknown_task_lists_close_matches():
    with pytest.raises(ValueError, match="basketball-v3"):
        make_metaworld_env("basketbal-v3")
    with pytest.raises(ValueError, match="Unknown Meta-World task"):
        task_spec("not-a-task")
    with pytest.raises(ValueError, match="Unknown Meta-World task"):
        expert_policy("nope-v3")


def test_unknown_obs_type_camera_and_bad_numbers():
    with pytest.raises(ValueError, match="obs_type"):
        make_metaworld_env("reach-v3", "rgb")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="camera"):
        make_metaworld_env("reach-v3", camera="no-such-camera")
    with pytest.raises(ValueError, match="action_repeat"):
        make_metaworld_env("reach-v3", action_repeat=0)
    with pytest.raises(ValueError, match="obs_type"):
        metaworld_env_fn("reach-v3", "rgb")  # type: ignore[arg-type]


def _run_without_display(code: str) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_mujoco_gl_defaults_to_egl():
    assert "MUJOCO_GL" in os.environ
    code = "import os, ads_wrappers.envs.metaworld; print(os.environ['MUJOCO_GL'])"
    assert _run_without_display(code) == "egl"


def test_renders_headless_even_if_mujoco_was_imported_first():
    code = (
        "import mujoco\n"
        "from ads_wrappers.envs import make_metaworld_env\n"
        "env = make_metaworld_env('reach-v3', 'pixels', img_size=16, fast_render=True)\n"
        "print(env.reset()[0].shape)\n"
        "env.close()"
    )
    assert _run_without_display(code) == "(9, 16, 16)"


# ---------------------------------------------------------------------------- observations


def test_state_observations():
    env = make_metaworld_env("basketball-v3", seed=0)
    assert env.observation_space.shape == (39,)
    assert env.observation_space.dtype == np.float32
    obs, info = env.reset()
    assert obs.dtype == np.float32 and obs.shape == (39,)
    assert env.observation_space.contains(obs)
    np.testing.assert_array_equal(info["state"], obs)
    assert info["success"] is False
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    np.testing.assert_array_equal(info["state"], obs)
    assert isinstance(reward, float) and not terminated and not truncated
    # goal observable: the last three entries hold the goal position, which experts need
    assert np.abs(obs[-3:]).sum() > 0
    env.close()


def test_pixel_observations_stack_and_shift():
    env = make_metaworld_env("button-press-v3", "pixels", seed=0, fast_render=True, render_cost_view=False)
    assert env.observation_space.shape == (9, 84, 84)
    assert env.observation_space.dtype == np.uint8
    obs0, info = env.reset()
    assert obs0.shape == (9, 84, 84) and obs0.dtype == np.uint8
    assert info["state"].shape == (39,) and info["state"].dtype == np.float32
    np.testing.assert_array_equal(obs0[0:3], obs0[3:6])  # reset fills the stack
    np.testing.assert_array_equal(obs0[3:6], obs0[6:9])
    action = np.array([0.0, 1.0, 0.0, 0.0], dtype=np.float32)
    obs1, *_ = env.step(action)
    obs2, *_ = env.step(action)
    np.testing.assert_array_equal(obs1[0:6], obs0[3:9])  # oldest frame first, shifted by one
    np.testing.assert_array_equal(obs2[0:6], obs1[3:9])
    assert not np.array_equal(obs2[6:9], obs0[6:9])  # the arm moved
    assert env.observation_space.contains(obs2)
    env.close()


@pytest.mark.filterwarnings("ignore:.*WARN:")  # infinite state bounds, no spec: expected
@pytest.mark.parametrize("obs_type", ["state", "pixels"])
def test_passes_gymnasium_env_checker(obs_type):
    from gymnasium.utils.env_checker import check_env

    env = make_metaworld_env("reach-v3", obs_type, seed=0, img_size=32, cost_view_size=32, fast_render=True)
    check_env(env, skip_render_check=False)  # includes reset(seed=...) determinism
    assert env.metadata["render_fps"] == 40  # 80 Hz simulator steps / action repeat 2
    env.close()


def test_pixels_custom_size_and_stack():
    env = make_metaworld_env("reach-v3", "pixels", img_size=32, frame_stack=2, fast_render=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6, 32, 32) == env.observation_space.shape
    env.close()


# ---------------------------------------------------------------------------- horizon, repeat


@pytest.mark.parametrize("task", ["basketball-v3", "hammer-v3"])
def test_horizon_is_ceil_length_over_repeat(task):
    env = make_metaworld_env(task, seed=0)
    length = REFERENCE_SPECS[task][0]
    assert env.max_agent_steps == math.ceil(length / 2)
    steps, infos = _run_episode(env)
    assert steps == math.ceil(length / 2)
    assert env.unwrapped.curr_path_length == length  # exactly `length` MuJoCo env steps
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4, dtype=np.float32))
    env.close()


@pytest.mark.parametrize(("length", "repeat", "agent_steps"), [(7, 2, 4), (9, 3, 3), (5, 1, 5)])
def test_truncation_step_and_partial_last_repeat(length, repeat, agent_steps):
    env = make_metaworld_env("reach-v3", seed=0, episode_length=length, action_repeat=repeat)
    env.reset()
    flags = []
    for _ in range(agent_steps):
        _, _, terminated, truncated, _ = env.step(np.zeros(4, dtype=np.float32))
        flags.append((terminated, truncated))
    assert flags[-1] == (False, True)
    assert all(f == (False, False) for f in flags[:-1])
    assert env.unwrapped.curr_path_length == length
    env.close()


def test_action_repeat_equals_manual_env_steps():
    env = make_metaworld_env("push-v3", seed=11)
    raw = mw._make_base_env("push-v3", seed=11)
    raw.max_path_length = env.unwrapped.max_path_length
    obs, _ = env.reset()
    raw_obs, _ = raw.reset()
    np.testing.assert_array_equal(obs, raw_obs.astype(np.float32))
    rng = np.random.default_rng(0)
    for _ in range(5):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        obs, reward, *_ = env.step(action)
        raw_steps = [raw.step(action) for _ in range(2)]
        raw_rewards = [float(r[1]) for r in raw_steps]
        np.testing.assert_array_equal(obs, raw_steps[-1][0].astype(np.float32))
        assert reward == pytest.approx(sum(raw_rewards))
    assert env.unwrapped.curr_path_length == 10
    env.close()
    raw.close()


class _FlagEnv(gym.Env):
    """Minimal stand-in: success on chosen underlying steps, reward = step index."""

    def __init__(self, success_steps: set[int]) -> None:
        self.model = mujoco.MjModel.from_xml_string("<mujoco/>")
        self.max_path_length = 500
        self.success_steps = success_steps
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (39,), np.float64)
        self.action_space = gym.spaces.Box(-1, 1, (4,), np.float32)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(39), {}

    def step(self, action):
        self.t += 1
        info = {"success": float(self.t in self.success_steps), "near_object": self.t}
        return np.full(39, self.t, dtype=np.float64), float(self.t), False, False, info


def test_success_is_or_over_repeats_and_reward_is_sum():
    env = mw.MetaWorldWrapper(_FlagEnv({3}), "state", episode_length=8, action_repeat=2)
    env.reset()
    results = [env.step(np.zeros(4, dtype=np.float32)) for _ in range(4)]
    assert [r[4]["success"] for r in results] == [False, True, False, False]
    assert [r[1] for r in results] == [1 + 2, 3 + 4, 5 + 6, 7 + 8]
    assert results[1][4]["near_object"] == 4  # other keys from the last repeated step
    np.testing.assert_array_equal(results[1][0], np.full(39, 4, dtype=np.float32))


def test_expert_reaches_success_in_info():
    env = make_metaworld_env("button-press-v3", seed=0)
    steps, infos = _run_episode(env, expert_policy("button-press-v3"))
    flags = [info["success"] for info in infos]
    assert all(isinstance(f, bool) for f in flags)
    assert sum(flags) > 3  # the reference counts an episode as a success after > 3 flagged steps
    assert not flags[0]
    env.close()


# ---------------------------------------------------------------------------- variations, seeds


def test_new_variation_at_every_reset():
    env = make_metaworld_env("pick-place-v3", seed=0)
    objects = [env.reset()[0][4:7] for _ in range(4)]
    for a in range(4):
        for b in range(a + 1, 4):
            assert not np.allclose(objects[a], objects[b])
    env.close()


def test_seed_determinism():
    def resets(seed: int | None, n: int = 3, reset_seed: int | None = None) -> np.ndarray:
        env = make_metaworld_env("basketball-v3", seed=seed)
        first = env.reset(seed=reset_seed)[0]
        out = [first] + [env.reset()[0] for _ in range(n - 1)]
        env.close()
        return np.stack(out)

    np.testing.assert_array_equal(resets(3), resets(3))
    assert not np.allclose(resets(3), resets(4))
    np.testing.assert_array_equal(resets(None, reset_seed=3), resets(3, reset_seed=3))

    env = make_metaworld_env("basketball-v3", seed=0)
    a = env.reset(seed=7)[0]
    env.reset()
    b = env.reset(seed=7)[0]
    np.testing.assert_array_equal(a, b)
    env.close()


def test_seeded_pixel_rollouts_are_identical():
    def rollout() -> np.ndarray:
        env = make_metaworld_env("reach-v3", "pixels", seed=5, img_size=32, fast_render=True)
        frames = [env.reset()[0]]
        for _ in range(3):
            frames.append(env.step(np.array([0.5, 0.5, 0.0, 1.0], dtype=np.float32))[0])
        env.close()
        return np.stack(frames)

    np.testing.assert_array_equal(rollout(), rollout())


# ---------------------------------------------------------------------------- cost view


def test_cost_view_shape_caching_and_wrapper_lookup(monkeypatch):
    env = make_metaworld_env("lever-pull-v3", "pixels", seed=0, fast_render=True)
    with pytest.raises(RuntimeError, match="reset"):
        env.cost_view()
    env.reset()
    calls = []
    original = CameraRenderer.render

    def counting(self, data):
        calls.append(self.size)
        return original(self, data)

    monkeypatch.setattr(CameraRenderer, "render", counting)
    wrapped = gym.wrappers.RecordEpisodeStatistics(env)  # any outer wrapper
    view = metaworld_cost_view(wrapped)
    assert view.shape == (224, 224, 3) and view.dtype == np.uint8
    assert metaworld_cost_view(wrapped) is view  # cached, not re-rendered
    assert calls == [224]
    for _ in range(3):
        wrapped.step(np.array([0.0, 1.0, 1.0, 0.0], dtype=np.float32))
    assert calls == [224, 84, 84, 84]  # steps render only the agent frame until asked
    new_view = metaworld_cost_view(wrapped)
    assert calls[-1] == 224 and not np.array_equal(new_view, view)
    assert env.render().shape == (224, 224, 3) and env.render_mode == "rgb_array"
    assert pickle.loads(pickle.dumps(metaworld_cost_view)) is metaworld_cost_view
    env.close()


class _HoldsCostView(gym.Wrapper):
    """An outer wrapper with its own ``cost_view`` attribute (like the ADS reward wrapper)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.cost_view = metaworld_cost_view


def test_cost_view_lookup_is_not_shadowed_by_outer_attribute():
    env = make_metaworld_env("reach-v3", seed=0, cost_view_size=32, fast_render=True)
    outer = _HoldsCostView(gym.wrappers.RecordEpisodeStatistics(env))
    outer.reset()
    assert metaworld_cost_view(outer).shape == (32, 32, 3)
    assert outer.cost_view(outer.env) is metaworld_cost_view(outer)
    env.close()


def test_cost_view_of_state_env_and_disabled():
    env = make_metaworld_env("hammer-v3", seed=0, cost_view_size=64, fast_render=True)
    env.reset()
    assert metaworld_cost_view(env).shape == (64, 64, 3)
    env.close()
    off = make_metaworld_env("hammer-v3", seed=0, render_cost_view=False)
    off.reset()
    with pytest.raises(RuntimeError, match="render_cost_view=False"):
        metaworld_cost_view(off)
    with pytest.raises(AttributeError, match="MetaWorldWrapper"):
        metaworld_cost_view(gym.make("CartPole-v1"))
    off.close()


def test_state_view_is_the_simulators_state_under_pixels():
    env = make_metaworld_env("hammer-v3", "pixels", seed=0, img_size=32, render_cost_view=False, fast_render=True)
    with pytest.raises(RuntimeError, match="reset"):
        metaworld_state_view(env)
    obs, info = env.reset()
    assert obs.shape == (9, 32, 32) and np.array_equal(metaworld_state_view(env), info["state"])
    _, _, _, _, info = env.step(env.action_space.sample())
    view = metaworld_state_view(env)
    assert view.shape == (39,) and view.dtype == np.float32 and np.array_equal(view, info["state"])
    view[:] = 0  # a copy: the env's state is untouched
    assert np.array_equal(metaworld_state_view(env), info["state"])
    env.close()


def test_fast_render_changes_settings_not_shapes():
    default = make_metaworld_env("basketball-v3", "pixels", seed=0, render_cost_view=False)
    fast = make_metaworld_env("basketball-v3", "pixels", seed=0, fast_render=True, render_cost_view=False)
    assert fast.unwrapped.model.vis.quality.offsamples == 0
    assert default.unwrapped.model.vis.quality.offsamples > 0
    a, _ = default.reset()
    b, _ = fast.reset()
    assert a.shape == b.shape and a.dtype == b.dtype
    assert not np.array_equal(a, b)  # shadows are gone
    assert np.abs(a.astype(int) - b.astype(int)).mean() < 40  # but it is the same scene
    default.close()
    fast.close()


def test_images_are_upright_rotations_of_raw_renders():
    env = make_metaworld_env("door-open-v3", "pixels", seed=0, img_size=48, fast_render=True, frame_stack=1)
    obs, _ = env.reset()
    renderer = mujoco.Renderer(env.unwrapped.model, 48, 48)
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    renderer.update_scene(env.unwrapped.data, camera="corner3")
    raw = renderer.render()
    renderer.close()
    np.testing.assert_array_equal(obs.transpose(1, 2, 0), raw[::-1, ::-1])  # rotated, not mirrored
    env.close()


# ---------------------------------------------------------------------------- experts, pickling


def test_expert_policy_actions_and_pickling():
    policy = expert_policy("basketball-v3")
    env = make_metaworld_env("basketball-v3", seed=0)
    _, info = env.reset()
    action = policy(info["state"])
    assert action.shape == (4,) and action.dtype == np.float32
    assert np.all(np.abs(action) <= 1.0)
    clone = pickle.loads(pickle.dumps(policy))
    np.testing.assert_array_equal(clone(info["state"]), action)
    env.close()


@pytest.mark.slow
def test_subproc_vec_env_construction():
    sb3 = pytest.importorskip("stable_baselines3")
    env_fns = [metaworld_env_fn("reach-v3", "state", seed=i, episode_length=10) for i in range(2)]
    assert pickle.loads(pickle.dumps(env_fns[0]))().observation_space.shape == (39,)
    vec = sb3.common.vec_env.SubprocVecEnv(env_fns)
    try:
        obs = vec.reset()
        assert obs.shape == (2, 39)
        for _ in range(5):
            obs, _, dones, infos = vec.step(np.zeros((2, 4), dtype=np.float32))
        assert dones.all() and all(info["TimeLimit.truncated"] for info in infos)
        assert infos[0]["state"].shape == (39,)
    finally:
        vec.close()


def test_settings_are_one_frozen_dataclass():
    import dataclasses

    from ads_wrappers.envs import MetaWorldSettings

    settings = MetaWorldSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.action_repeat = 4  # type: ignore[misc]
    resolved = dataclasses.replace(settings, img_size=32).for_task("lever-pull-v3")
    assert resolved.camera == "corner4" and resolved.episode_length == 125 and resolved.img_size == 32
    assert resolved.as_dict() == {
        "action_repeat": 2, "episode_length": 125, "camera": "corner4", "img_size": 32, "frame_stack": 3,
        "cost_view_size": 224, "fast_render": False,
    }  # fmt: skip
    with pytest.raises(ValueError, match="frame_stack must be >= 1"):
        MetaWorldSettings(frame_stack=0)
    env = make_metaworld_env("reach-v3", "pixels", settings=resolved, episode_length=20)  # keyword overrides
    assert env.settings == dataclasses.replace(resolved, episode_length=20)
    assert env.observation_space.shape == (9, 32, 32) and env.max_agent_steps == 10 and env.camera == "corner4"
    env.close()
    with pytest.raises(TypeError):
        make_metaworld_env("reach-v3", no_such_setting=1)
