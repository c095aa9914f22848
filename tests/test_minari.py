"""DemoSet <-> Minari: datasets recorded by Minari's own DataCollector, under a temporary datasets root."""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest

from ads_wrappers.demo_checks import DemoValidationError
from ads_wrappers.demos import DemoSet
from ads_wrappers.envs.pointmass import PointMass, expert_action

minari = pytest.importorskip("minari")
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")  # Minari's metadata advice (author, permalink)


@pytest.fixture(autouse=True)
def _datasets_root(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))


def _collect(env: gym.Env, dataset_id: str, episodes: int, policy) -> list[np.ndarray]:
    """Record ``episodes`` episodes with Minari's DataCollector; return the observations seen."""
    pytest.importorskip("jax")  # DataCollector's episode buffers need minari[create]
    collector = minari.DataCollector(env)
    seen = []
    for seed in range(episodes):
        obs, _ = collector.reset(seed=seed)
        frames, done = [obs], False
        while not done:
            obs, _, terminated, truncated, _ = collector.step(policy(obs))
            frames.append(obs)
            done = terminated or truncated
        seen.append(np.stack(frames))
    collector.create_dataset(dataset_id=dataset_id, algorithm_name="scripted expert")
    return seen


class _DictPointMass(gym.ObservationWrapper):
    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Dict(
            {"observation": env.observation_space, "goal": gym.spaces.Box(-1, 1, (2,), np.float32)}
        )

    def observation(self, obs):
        return {"observation": obs, "goal": np.full(2, 0.5, np.float32)}


def test_from_minari_reads_the_collected_observations_by_id_and_by_path(tmp_path):
    seen = _collect(PointMass(horizon=7), "pointmass/expert-v0", 3, expert_action)
    demos = DemoSet.from_minari("pointmass/expert-v0")
    assert len(demos) == 3 and demos.lengths == [8, 8, 8]  # reset frame + 7 steps
    for got, want in zip(demos, seen):
        np.testing.assert_array_equal(got, want)
    assert demos.metadata["source"] == "minari" and demos.metadata["minari_dataset_id"] == "pointmass/expert-v0"
    demos.validate(PointMass().observation_space)
    by_path = DemoSet.from_minari(tmp_path / "datasets" / "pointmass" / "expert-v0", episodes=[2])
    np.testing.assert_array_equal(by_path[0], seen[2])


def test_from_minari_dict_observations_need_a_key():
    seen = _collect(_DictPointMass(PointMass(horizon=5)), "pm-dict-v0", 2, lambda o: expert_action(o["observation"]))
    with pytest.raises(TypeError, match="obs_key"):
        DemoSet.from_minari("pm-dict-v0")
    with pytest.raises(KeyError, match="nope"):
        DemoSet.from_minari("pm-dict-v0", obs_key="nope")
    demos = DemoSet.from_minari("pm-dict-v0", obs_key="observation")
    np.testing.assert_array_equal(demos[1], np.stack([f["observation"] for f in seen[1]]))


def test_from_minari_refuses_discrete_observations():
    _collect(gym.make("FrozenLake-v1", max_episode_steps=4), "frozen-v0", 1, lambda o: 0)
    with pytest.raises(TypeError, match="Discrete observations"):
        DemoSet.from_minari("frozen-v0")


def test_from_minari_never_downloads(tmp_path):
    with pytest.raises(FileNotFoundError, match="never downloads.*MINARI_DATASETS_PATH"):
        DemoSet.from_minari("D4RL/door/human-v2")
    with pytest.raises(FileNotFoundError, match="not found locally"):
        DemoSet.from_minari(tmp_path / "no-such-dir")


def test_from_minari_empty_selection_is_an_error():
    _collect(PointMass(horizon=3), "pm-v0", 1, expert_action)
    with pytest.raises(DemoValidationError, match="no episode"):
        DemoSet.from_minari("pm-v0", episodes=[])


def test_to_minari_round_trip_keeps_observations_and_metadata():
    rng = np.random.default_rng(0)
    demos = DemoSet.from_arrays(
        [rng.normal(size=(6, 3)).astype(np.float32), rng.normal(size=(9, 3)).astype(np.float32)],
        metadata={"task": "toy", "seed": 3},
    )
    dataset = demos.to_minari("ads/toy-v0", author="tests")
    assert dataset.total_episodes == 2 and dataset.total_steps == 5 + 8
    episode = next(iter(dataset.iterate_episodes([0])))
    assert np.isnan(episode.actions).all() and not episode.rewards.any() and episode.truncations[-1]
    back = DemoSet.from_minari("ads/toy-v0")
    assert back.lengths == [6, 9] and back.dtype == np.float32
    for got, want in zip(back, demos):
        np.testing.assert_array_equal(got, want)
    assert back.metadata["task"] == "toy" and back.metadata["seed"] == 3
    with pytest.raises(FileExistsError, match="already exists"):
        demos.to_minari("ads/toy-v0")


def test_to_minari_pixels_are_lossless():
    frames = np.random.default_rng(1).integers(0, 256, size=(4, 8, 8, 3), dtype=np.uint8)
    DemoSet.from_arrays([frames]).to_minari("pix-v0")
    np.testing.assert_array_equal(DemoSet.from_minari("pix-v0")[0], frames)


def test_missing_minari_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "minari", None)
    with pytest.raises(ImportError, match=r"ads-imitation\[minari\]"):
        DemoSet.from_minari("anything-v0")


def test_to_minari_takes_the_envs_action_shape_and_keeps_the_demos_env_id():
    """With ``env=`` the NaN actions have the env's action shape (Pusher-v5: 7), not (1,); without it the
    DemoSet's own ``env_id`` reads back."""
    pytest.importorskip("mujoco")
    env = gym.make("Pusher-v5")
    obs_shape = env.observation_space.shape
    rng = np.random.default_rng(1)
    demos = DemoSet.from_arrays([rng.normal(size=(4, *obs_shape))], metadata={"env_id": "Pusher-v5"})
    dataset = demos.to_minari("ads/pusher-v0", env=env, author="tests")
    episode = next(iter(dataset.iterate_episodes([0])))
    assert episode.actions.shape == (3, 7) and np.isnan(episode.actions).all()
    env.close()
    plain = DemoSet.from_arrays([rng.normal(size=(4, 3)).astype(np.float32)], metadata={"env_id": "Toy-v0"})
    plain.to_minari("ads/plain-v0", author="tests")
    assert DemoSet.from_minari("ads/plain-v0").metadata["env_id"] == "Toy-v0"
