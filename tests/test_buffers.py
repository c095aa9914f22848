"""ADSReplayBuffer: placeholder rewards, relabelling at episode end, never sampling pending data."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stable_baselines3 import TD3
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from ads_wrappers import UnclaimedRewardsError
from ads_wrappers.contract import INFO_KEY, MissingADSInfoError, PayloadError
from ads_wrappers.scale import RewardScale
from sb3_integration.buffers import (
    ADSReplayBuffer,
    NoReadyTransitionsError,
    PayloadOnRunningEpisodeError,
)

# ---------------------------------------------------------------------------------------------
# A fake ADS-wrapped env that emits exactly the ``ads_wrappers.contract`` payload.
# Observation = [t, T, terminates, env_tag]: the step index t, the length T of the running episode,
# whether it ends by termination (1) or truncation (0), and a tag.  The raw reward of transition
# t -> t+1 is t + 1 (unscaled), so every relabelled reward is > 0 while placeholders are 0, and the expected
# n-step return of any sampled observation can be recomputed from the observation alone.
# ---------------------------------------------------------------------------------------------


class FakeRecognizer:
    """Stands in for ads_wrappers.ProgressRecognizer: k grows by ``step`` per episode fed."""

    def __init__(self, demo_features=None, *, k=2, alpha=0.2, horizon=40, step=1, **kwargs):
        self.k, self.alpha, self.horizon, self.step = k, alpha, horizon, step
        self.kwargs = kwargs
        self.calls: list[int] = []
        self.last_agent_score = None
        self.last_ref_score = None

    @property
    def gamma(self) -> float:
        return self.alpha ** (1.0 / self.k)

    def update(self, costs_list) -> int:
        assert isinstance(costs_list, list) and len(costs_list) > 0
        for c in costs_list:
            assert c.ndim == 3
        self.calls.append(len(costs_list))
        self.k = min(self.horizon, self.k + self.step * len(costs_list))
        self.last_agent_score, self.last_ref_score = float(len(costs_list)), 1.0
        return self.k

    def state_dict(self):
        return {"k": self.k, "calls": list(self.calls)}

    def load_state_dict(self, d):
        self.k, self.calls = d["k"], list(d["calls"])


class FakeADSEnv(gym.Env):
    metadata: dict = {}

    def __init__(
        self,
        horizons=(5,),
        terminate_every: int = 2,
        tag: float = 0.0,
        n_demos: int = 2,
        demo_len: int = 6,
        success_from: int | None = None,
        seed: int = 0,
    ):
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.horizons = list(horizons)
        self.terminate_every = terminate_every
        self.tag = float(tag)
        self.n_demos, self.demo_len = n_demos, demo_len
        self.success_from = success_from
        self.n_episodes = 0
        self.consumers: set[str] = set()
        self._rng = np.random.default_rng(seed)
        self.t = 0
        self.T = self.horizons[0]

    # what ADSRewardWrapper offers and the callback uses
    def register_consumer(self, name: str) -> None:
        self.consumers.add(name)

    def make_recognizer(self, **kw) -> FakeRecognizer:
        return FakeRecognizer(**kw)

    def _obs(self, t: int) -> np.ndarray:
        terminates = float(self.terminate_every > 0 and self.n_episodes % self.terminate_every == 0)
        return np.array([t, self.T, terminates, self.tag], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.T = int(self.horizons[self.n_episodes % len(self.horizons)])
        self.t = 0
        return self._obs(0), {}

    def step(self, action):
        self.t += 1
        obs = self._obs(self.t)
        done = self.t >= self.T
        terminates = bool(obs[2])
        info = {"env_reward": float(self.t) / 10.0}
        if self.success_from is not None:
            info["success"] = self.t >= self.success_from
        if done:
            T = self.T
            raw = np.arange(1, T + 1, dtype=np.float32)
            costs = np.full((self.n_demos, T + 1, self.demo_len), np.inf, dtype=np.float64)
            costs[:, :, : self.demo_len] = self._rng.random((self.n_demos, T + 1, self.demo_len))
            info[INFO_KEY] = {
                "rewards": raw,
                "demo_index": 0,
                "demo_scores": np.zeros(self.n_demos),
                "costs": costs,
                "demo_lengths": np.full(self.n_demos, self.demo_len, dtype=np.int64),
                "episode_length": T,
            }
            self.n_episodes += 1
        return obs, 0.0, done and terminates, done and not terminates, info


def make_buffer(size=64, n_envs=1, n_steps=3, gamma=0.9, **kw) -> ADSReplayBuffer:
    """``size`` slots per env (SB3 divides ``buffer_size`` by ``n_envs``)."""
    env = FakeADSEnv()
    return ADSReplayBuffer(
        size * n_envs,
        env.observation_space,
        env.action_space,
        device="cpu",
        n_envs=n_envs,
        n_steps=n_steps,
        gamma=gamma,
        **kw,
    )


def fill(buffer: ADSReplayBuffer, venv, n: int, obs=None):
    """Step ``venv`` n times with random actions and store like SB3's ``_store_transition``."""
    if obs is None:
        obs = venv.reset()
    for _ in range(n):
        actions = np.stack([venv.action_space.sample() for _ in range(venv.num_envs)])
        new_obs, rewards, dones, infos = venv.step(actions)
        next_obs = new_obs.copy()
        for i, d in enumerate(dones):
            if d and infos[i].get("terminal_observation") is not None:
                next_obs[i] = infos[i]["terminal_observation"]
        buffer.add(obs, next_obs, actions, rewards, dones, infos)
        obs = new_obs
    return obs


def reference(obs: np.ndarray, n: int, gamma: float, scale: float):
    """Slow per-sample n-step target pieces from the encoded observation."""
    out = []
    for t, T, term, _ in obs:
        t, T = int(t), int(T)
        m = min(n, T - t)
        ret = sum(gamma**j * (t + j + 1) * scale for j in range(m))
        reached_end = t + m == T
        out.append((ret, gamma**m, float(reached_end and term == 1.0), t + m))
    return np.array(out)


def check_samples(buffer: ADSReplayBuffer, n_batches=20, batch=256):
    assert buffer.reward_scale is not None
    for _ in range(n_batches):
        s = buffer.sample(batch)
        obs = s.observations.numpy()
        ref = reference(obs, buffer.n_steps, buffer.gamma, buffer.reward_scale)
        rewards = s.rewards.numpy()[:, 0]
        assert np.all(rewards > 0), "a placeholder (pending) reward was sampled"
        np.testing.assert_allclose(rewards, ref[:, 0], rtol=1e-5)
        np.testing.assert_allclose(s.discounts.numpy()[:, 0], ref[:, 1], rtol=1e-6)
        np.testing.assert_array_equal(s.dones.numpy()[:, 0], ref[:, 2])
        np.testing.assert_array_equal(s.next_observations.numpy()[:, 0], ref[:, 3])
        # the next observation belongs to the same episode
        np.testing.assert_array_equal(s.next_observations.numpy()[:, 1], obs[:, 1])


def dummy(n_envs=1, **kw):
    return DummyVecEnv([lambda i=i: FakeADSEnv(tag=i, seed=i, **kw) for i in range(n_envs)])


# ---------------------------------------------------------------------------------------------


def test_placeholders_then_relabel_single_env():
    buf = make_buffer(size=16)
    venv = dummy(horizons=(5,))
    obs = fill(buf, venv, 4)
    assert buf.pos == 4 and buf.n_ready == 0 and buf.n_pending == 4
    np.testing.assert_array_equal(buf.rewards[:4, 0], 0.0)
    with pytest.raises(NoReadyTransitionsError, match="ADSCallback"):
        buf.sample(8)
    assert buf.reward_scale is None
    fill(buf, venv, 1, obs)  # the episode-ending transition: 1 + ... + 5 = 15 fits the scale 10 / 15
    np.testing.assert_allclose(buf.rewards[:5, 0], np.float32(10 / 15) * np.arange(1, 6, dtype=np.float32))
    assert buf.ready[:5, 0].all() and buf.n_ready == 5 and buf.reward_scale == 10 / 15
    assert buf.n_relabelled_episodes == 1


def test_relabel_across_wraparound_and_vec_envs():
    buf = make_buffer(size=10, n_envs=2, n_steps=3, reward_scale_target=50.0)
    venv = DummyVecEnv([lambda: FakeADSEnv(horizons=(7,), tag=0), lambda: FakeADSEnv(horizons=(4, 3), tag=1)])
    fill(buf, venv, 14)
    # env 1 finished first (step 4, rewards summing to 10): scale 50 / 10, shared by every env
    assert buf.reward_scale == 5.0
    # env 0: episodes at steps 1..7 and 8..14: the second wraps (slots 7,8,9,0,1,2,3)
    np.testing.assert_allclose(buf.rewards[[7, 8, 9, 0, 1, 2, 3], 0], 5.0 * np.arange(1, 8))
    assert buf.ready[:, 0].sum() == 10
    np.testing.assert_array_equal(buf.observations[[7, 8, 9, 0, 1, 2, 3], 0, 0], np.arange(7))
    check_samples(buf)


def test_episode_longer_than_buffer_keeps_its_tail():
    buf = make_buffer(size=6, n_steps=3, reward_scale=1.0)
    venv = dummy(horizons=(15,))
    fill(buf, venv, 15)
    assert buf.full and buf.n_ready == 6
    # slots hold transitions t = 9..14 (raw rewards 10..15)
    order = np.argsort(buf.observations[:, 0, 0])
    np.testing.assert_array_equal(buf.rewards[order, 0], np.arange(10, 16))
    check_samples(buf, n_batches=3)


def test_missing_ads_info_raises_naming_the_wrapper():
    buf = make_buffer()
    obs = np.zeros((1, 4), np.float32)
    act = np.zeros((1, 1), np.float32)
    buf.add(obs, obs, act, np.zeros(1), np.array([False]), [{}])
    with pytest.raises(MissingADSInfoError, match="ADSRewardWrapper"):
        buf.add(obs, obs, act, np.zeros(1), np.array([True]), [{"TimeLimit.truncated": True}])


def test_mid_episode_sampling_never_returns_pending():
    # 3 envs with different horizons: at any time each env has a running (pending) episode
    buf = make_buffer(size=50, n_envs=3, n_steps=3, gamma=0.8)
    venv = DummyVecEnv(
        [
            lambda i=i, h=h: FakeADSEnv(horizons=h, tag=i, terminate_every=2 + i)
            for i, h in enumerate([(5, 9), (7,), (3, 11, 4)])
        ]
    )
    obs = None
    for chunk in [6, 3, 10, 17, 40, 31]:  # stop at arbitrary mid-episode points, wrap around
        obs = fill(buf, venv, chunk, obs)
        assert buf.n_pending > 0
        check_samples(buf, n_batches=10)
        # bookkeeping: n_ready matches the mask, ready slots have non-zero rewards
        assert buf.n_ready == buf.ready_mask().sum()
        assert np.all(buf.rewards[: buf.size()][buf.ready_mask()] > 0)


def test_sampling_is_uniform_over_ready_slots():
    for size, steps in [(400, 130), (400, 397)]:  # sparse regime (< 50 % ready) and dense regime
        buf = make_buffer(size=size, n_steps=1)
        fill(buf, dummy(horizons=(64,)), steps)
        slots, envs = buf.sample_ready_indices(200_000)
        assert buf.ready[slots, envs].all()
        counts = np.bincount(slots, minlength=size)[buf.ready[:, 0]]
        expected = 200_000 / buf.n_ready
        assert counts.min() > 0.8 * expected and counts.max() < 1.2 * expected


def test_abandoned_episode_is_never_sampled():
    buf = make_buffer(size=32, n_steps=3)
    venv = dummy(horizons=(6,))
    fill(buf, venv, 9)  # one full episode + 3 steps of the next
    # the env is reset without the episode ending (e.g. a new learn() call): its 3 slots are orphans
    fill(buf, venv, 6)
    assert buf.n_ready == 12 and buf.n_orphaned_transitions == 3
    assert not buf.ready[6:9, 0].any()
    check_samples(buf)


def test_abandon_pending_episodes():
    buf = make_buffer(size=32)
    venv = dummy(horizons=(6,))
    fill(buf, venv, 4)
    buf.abandon_pending_episodes()
    assert buf.n_orphaned_transitions == 4 and buf.episode_lengths[0] == 0
    fill(buf, venv, 6)
    assert buf.ready[4:10, 0].all() and not buf.ready[:4, 0].any()


def test_set_reward_scale_rescales_existing_and_future():
    buf = make_buffer(size=32)
    venv = dummy(horizons=(4,))
    obs = fill(buf, venv, 4)
    buf.set_reward_scale(3.0)
    np.testing.assert_allclose(buf.rewards[:4, 0], 3.0 * np.arange(1, 5))
    fill(buf, venv, 4, obs)
    np.testing.assert_allclose(buf.rewards[4:8, 0], 3.0 * np.arange(1, 5))
    with pytest.raises(ValueError):
        buf.set_reward_scale(0.0)


def test_fixed_reward_scale_is_never_refitted():
    buf = make_buffer(size=16, reward_scale=0.5)
    fill(buf, dummy(horizons=(4,)), 8)
    np.testing.assert_allclose(buf.rewards[:8, 0], 0.5 * np.tile(np.arange(1, 5), 2))
    shared = RewardScale(target=20.0)
    buf = make_buffer(size=16, reward_scale=shared)
    fill(buf, dummy(horizons=(4,)), 4)
    assert buf.scale is shared and shared.value == 2.0  # the buffer holds (and fitted) the given object


def test_payload_is_validated():
    buf = make_buffer()
    obs = np.zeros((1, 4), np.float32)
    act = np.zeros((1, 1), np.float32)
    ok = FakeADSEnv(horizons=(1,))
    ok.reset()
    payload = ok.step(act[0])[-1][INFO_KEY]
    bad = dict(payload, rewards=payload["rewards"].astype(np.float64))
    with pytest.raises(PayloadError, match="float32"):
        buf.add(obs, obs, act, np.zeros(1), np.array([True]), [{INFO_KEY: bad}])
    bad = dict(payload, raw_rewards=payload["rewards"])
    with pytest.raises(PayloadError, match="unknown keys \\['raw_rewards'\\]"):
        buf.add(obs, obs, act, np.zeros(1), np.array([True]), [{INFO_KEY: bad}])


def test_no_ready_transitions_names_the_cause_and_fix():
    """TD3 + ADSReplayBuffer on an env without ADSRewardWrapper, learning_starts shorter than an episode."""
    env = gym.wrappers.TimeLimit(gym.make("Pendulum-v1").unwrapped, 50)
    model = TD3("MlpPolicy", env, learning_starts=5, replay_buffer_class=ADSReplayBuffer,
                policy_kwargs=dict(net_arch=[8]), seed=0, device="cpu")  # fmt: skip
    with pytest.raises(NoReadyTransitionsError) as err:
        model.learn(20)
    message = str(err.value)
    for part in ("not wrapped with ads_wrappers.ADSRewardWrapper", "no episode has ended", "ADSCallback",
                 "learning_starts"):  # fmt: skip
        assert part in message


def test_unpickles_a_buffer_saved_before_reward_scale_objects():
    buf = make_buffer(size=16)
    fill(buf, dummy(horizons=(4,)), 4)
    state = dict(buf.__dict__)
    del state["scale"]
    state["reward_scale"] = 2.0  # the old layout: a float attribute
    old = ADSReplayBuffer.__new__(ADSReplayBuffer)
    old.__setstate__(state)
    assert old.reward_scale == 2.0 and old.scale.target == 10.0


def test_gamma_change_applies_at_next_sample():
    buf = make_buffer(size=64, n_steps=3, gamma=0.5)
    fill(buf, dummy(horizons=(9,)), 30)
    check_samples(buf, n_batches=2)
    buf.gamma = 0.97
    check_samples(buf, n_batches=2)


def test_invalid_arguments():
    with pytest.raises(ValueError, match="gamma"):
        make_buffer(gamma=1.0)
    with pytest.raises(ValueError, match="n_steps"):
        make_buffer(n_steps=0)
    with pytest.raises(NotImplementedError, match="Dict"):
        ADSReplayBuffer(8, spaces.Dict({"a": spaces.Box(0, 1, (2,))}), spaces.Box(-1, 1, (1,)))


def test_pickle_roundtrip_keeps_state():
    buf = make_buffer(size=20, n_envs=2)
    fill(buf, dummy(n_envs=2, horizons=(3, 5)), 13)
    clone = pickle.loads(pickle.dumps(buf))
    assert clone.reward_scale == buf.reward_scale and clone.n_ready == buf.n_ready
    np.testing.assert_array_equal(clone.ready, buf.ready)
    np.testing.assert_array_equal(clone.episode_lengths, buf.episode_lengths)
    np.random.seed(3)
    a = buf.sample(64)
    np.random.seed(3)
    b = clone.sample(64)
    assert th.equal(a.rewards, b.rewards) and th.equal(a.observations, b.observations)


def test_subproc_vec_env():
    venv = SubprocVecEnv([lambda i=i: FakeADSEnv(horizons=(4 + i, 6), tag=i) for i in range(2)], start_method="fork")
    try:
        buf = make_buffer(size=40, n_envs=2)
        fill(buf, venv, 37)
        check_samples(buf)
    finally:
        venv.close()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    size=st.integers(2, 40),
    n_envs=st.integers(1, 3),
    n_steps=st.integers(1, 5),
    horizons=st.lists(st.integers(1, 30), min_size=1, max_size=4),
    total=st.integers(1, 120),
    gamma=st.floats(0.05, 0.999),
)
def test_property_random_fills(size, n_envs, n_steps, horizons, total, gamma):
    buf = make_buffer(size=size, n_envs=n_envs, n_steps=n_steps, gamma=gamma)
    venv = DummyVecEnv([lambda i=i: FakeADSEnv(horizons=horizons[i:] + horizons[:i], tag=i) for i in range(n_envs)])
    fill(buf, venv, total)
    assert buf.n_ready == buf.ready_mask().sum()
    if buf.n_ready == 0:
        with pytest.raises(NoReadyTransitionsError):
            buf.sample(4)
        return
    check_samples(buf, n_batches=2, batch=64)


# ----------------------------------------------------------------- used through SB3 itself


@pytest.mark.parametrize("n_steps", [1, 3])
def test_td3_builds_and_fills_the_buffer(n_steps):
    model = TD3(
        "MlpPolicy",
        dummy(n_envs=2, horizons=(6, 4)),
        buffer_size=200,
        learning_starts=10**6,
        replay_buffer_class=ADSReplayBuffer,
        replay_buffer_kwargs=dict(n_steps=n_steps),
        gamma=0.9,
        policy_kwargs=dict(net_arch=[8]),
        seed=0,
    )
    assert isinstance(model.replay_buffer, ADSReplayBuffer) and model.replay_buffer.n_steps == n_steps
    model.replay_buffer.gamma = model.gamma
    model.learn(33)
    check_samples(model.replay_buffer, n_batches=5)
    if n_steps == 1:
        np.testing.assert_allclose(model.replay_buffer.sample(16).discounts.numpy(), 0.9)


# ----------------------------------------------------------------- loud when wrong
@pytest.mark.parametrize("bad", [1.0, 1.5, 0.0, -0.3, float("nan")])
def test_gamma_outside_the_unit_interval_is_refused_everywhere(bad):
    with pytest.raises(ValueError, match=r"gamma must lie in the open interval \(0, 1\)"):
        make_buffer(gamma=bad)
    buf = make_buffer(gamma=0.9)
    with pytest.raises(ValueError, match=r"ADSReplayBuffer.gamma must lie in the open interval"):
        buf.gamma = bad
    assert buf.gamma == 0.9  # unchanged
    buf.gamma = 0.5
    assert buf.gamma == 0.5 and pickle.loads(pickle.dumps(buf)).gamma == 0.5


def test_unpickles_a_buffer_saved_with_a_plain_gamma_attribute():
    buf = make_buffer(size=16, gamma=0.7)
    state = dict(buf.__dict__)
    state["gamma"] = state.pop("_gamma")  # the layout before gamma was a checked property
    old = ADSReplayBuffer.__new__(ADSReplayBuffer)
    old.__setstate__(state)
    assert old.gamma == 0.7 and "gamma" not in old.__dict__


def test_the_payload_on_a_step_not_flagged_done_raises():
    """``done=terminated`` drops truncated episodes: the payload on a running step names the fix."""
    buf = make_buffer(size=32)
    venv = dummy(horizons=(4,), terminate_every=0)  # every episode is truncated
    obs = venv.reset()
    for _ in range(3):
        actions = np.zeros((1, 1), dtype=np.float32)
        new_obs, _, dones, infos = venv.step(actions)
        buf.add(obs, new_obs, actions, np.zeros(1), dones, infos)
        obs = new_obs
    new_obs, _, dones, infos = venv.step(np.zeros((1, 1), dtype=np.float32))
    assert dones[0] and infos[0]["TimeLimit.truncated"] and INFO_KEY in infos[0]  # SB3: done = term | trunc
    terminated = dones & ~np.array([info["TimeLimit.truncated"] for info in infos])
    before = (buf.pos, buf.n_ready)
    with pytest.raises(PayloadOnRunningEpisodeError, match="done = terminated or truncated"):
        buf.add(obs, new_obs, np.zeros((1, 1)), np.zeros(1), terminated, infos)
    assert (buf.pos, buf.n_ready) == before  # refused before anything was stored
    buf.add(obs, new_obs, np.zeros((1, 1)), np.zeros(1), dones, infos)  # SB3's flags: relabelled
    assert buf.n_ready == 4


def test_the_buffer_claims_the_wrappers_rewards_in_a_dummy_vec_env():
    """ADSReplayBuffer without ADSCallback: the wrapper's unclaimed-rewards check sees the buffer's claim."""
    from ads_wrappers import ADSRewardWrapper
    from tests.envs import PointReach, expert_demos

    demos = expert_demos(PointReach(horizon=5), n=2)
    venv = DummyVecEnv([lambda: ADSRewardWrapper(PointReach(horizon=5), demos, on_unclaimed="raise")] * 2)
    model = TD3("MlpPolicy", venv, learning_starts=10, batch_size=8, replay_buffer_class=ADSReplayBuffer,
                policy_kwargs=dict(net_arch=[8]), seed=0, device="cpu")  # fmt: skip
    model.learn(20)  # past the first episodes: an unclaimed wrapper would raise
    assert venv.get_attr("consumers") == [{"ADSReplayBuffer"}] * 2 and model.replay_buffer.n_ready > 0
    lonely = DummyVecEnv([lambda: ADSRewardWrapper(PointReach(horizon=5), demos, on_unclaimed="raise")])
    with pytest.raises(UnclaimedRewardsError, match="no consumer"):  # SB3's default buffer reads no payload
        TD3("MlpPolicy", lonely, learning_starts=0, policy_kwargs=dict(net_arch=[8]), device="cpu").learn(8)
