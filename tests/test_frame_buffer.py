"""ADSFrameReplayBuffer: each frame stored once, stacks rebuilt at sample time, equal to ADSReplayBuffer."""

from __future__ import annotations

import copy
import pickle
from collections import deque

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv

from ads_wrappers.contract import INFO_KEY, MissingADSInfoError
from sb3_integration.buffers import ADSReplayBuffer, NoReadyTransitionsError
from sb3_integration.drq import DrQTD3, DrQTD3Policy
from sb3_integration.frame_buffer import ADSFrameReplayBuffer, NotAFrameStackError

K, C, S = 3, 3, 6  # frame stack, channels per frame, image side (small: the layout does not depend on it)


class PixelADSEnv(gym.Env):
    """Random RGB frames stacked like Meta-World's pixel env: reset frame repeated k times, then a deque.

    Episodes have random lengths in ``[1, max_len]`` and end by termination or truncation at random;
    the final info carries the ``info["ads"]`` payload with random positive raw rewards.
    """

    metadata: dict = {}

    def __init__(self, seed=0, max_len=9, k=K, channels=C, size=S, min_len=1):
        self.observation_space = spaces.Box(0, 255, (channels * k, size, size), np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.k, self.channels, self.size, self.min_len, self.max_len = k, channels, size, min_len, max_len
        self.rng = np.random.default_rng(seed)
        self.frames: deque[np.ndarray] = deque(maxlen=k)

    def _frame(self) -> np.ndarray:
        return self.rng.integers(0, 256, (self.channels, self.size, self.size), dtype=np.uint8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.T = 0, int(self.rng.integers(self.min_len, self.max_len + 1))
        self.terminates = bool(self.rng.integers(2))
        self.frames.extend([self._frame()] * self.k)
        return np.concatenate(list(self.frames)), {}

    def step(self, action):
        self.t += 1
        self.frames.append(self._frame())
        done = self.t >= self.T
        info: dict = {}
        if done:
            info[INFO_KEY] = {
                "rewards": self.rng.uniform(0.5, 2.0, self.T).astype(np.float32),
                "demo_index": 0,
                "demo_scores": np.zeros(1),
                "costs": self.rng.random((1, self.T + 1, 4)),
                "demo_lengths": np.array([4], dtype=np.int64),
                "episode_length": self.T,
            }
        return np.concatenate(list(self.frames)), 0.0, done and self.terminates, done and not self.terminates, info


class PixelADSEnvWithRecognizer(PixelADSEnv):
    """What ADSCallback needs of an ADS-wrapped env (a consumer registry and a recognizer factory)."""

    def register_consumer(self, name: str) -> None:
        pass

    def make_recognizer(self, **kw):
        from tests.test_buffers import FakeRecognizer

        return FakeRecognizer(**kw)


def venv_of(n_envs: int, seed: int = 0, **kw) -> DummyVecEnv:
    return DummyVecEnv([lambda i=i: PixelADSEnv(seed=seed * 10 + i, **kw) for i in range(n_envs)])


def pair(size: int, n_envs: int, space: spaces.Space, n_steps: int = 3, gamma: float = 0.9, **kw):
    """A plain and a frame buffer with the same settings (``size`` slots per env)."""
    common = dict(device="cpu", n_envs=n_envs, n_steps=n_steps, gamma=gamma, **kw)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    return (
        ADSReplayBuffer(size * n_envs, space, action_space, **common),
        ADSFrameReplayBuffer(size * n_envs, space, action_space, **common),
    )


def fill(buffers, venv, n: int, obs=None, rng=None):
    """Step ``venv`` n times and add every transition to every buffer, as SB3's ``_store_transition``."""
    rng = rng or np.random.default_rng(0)
    if obs is None:
        obs = venv.reset()
    for _ in range(n):
        actions = rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32)
        new_obs, rewards, dones, infos = venv.step(actions)
        next_obs = new_obs.copy()
        for i, d in enumerate(dones):
            if d:
                next_obs[i] = infos[i]["terminal_observation"]
        for buffer in buffers:
            buffer.add(obs.copy(), next_obs.copy(), actions, rewards, dones, infos)
        obs = new_obs
    return obs


def assert_same_samples(plain: ADSReplayBuffer, frame: ADSFrameReplayBuffer, batch: int = 128, seed: int = 0):
    np.random.seed(seed)
    slots, envs = plain.sample_ready_indices(batch)
    a = plain._get_samples(slots, env_indices=envs)
    b = frame._get_samples(slots, env_indices=envs)
    for field in ("observations", "next_observations", "actions", "rewards", "dones", "discounts"):
        assert th.equal(getattr(a, field), getattr(b, field)), field
    np.random.seed(seed)  # the whole sample() path draws the same (slots, envs) too
    a = plain.sample(batch)
    np.random.seed(seed)
    b = frame.sample(batch)
    assert th.equal(a.observations, b.observations) and th.equal(a.next_observations, b.next_observations)


def assert_same_storage(plain: ADSReplayBuffer, frame: ADSFrameReplayBuffer):
    """Every filled slot (ready, pending and orphaned) rebuilds exactly the stored stacks."""
    np.testing.assert_array_equal(plain.ready, frame.ready)
    np.testing.assert_array_equal(plain.rewards, frame.rewards)
    assert (plain.pos, plain.full, plain.n_ready) == (frame.pos, frame.full, frame.n_ready)
    size = plain.size()
    slots = np.repeat(np.arange(size), plain.n_envs)
    envs = np.tile(np.arange(plain.n_envs), size)
    np.testing.assert_array_equal(frame.get_observations(slots, envs), plain.observations[slots, envs])
    np.testing.assert_array_equal(frame.get_observations(slots, envs, True), plain.next_observations[slots, envs])


# ---------------------------------------------------------------------------------------------- equality


@pytest.mark.filterwarnings("ignore:ADSFrameReplayBuffer")  # short episodes grow the frame ring
@pytest.mark.parametrize(
    "size, n_envs, max_len, steps, n_steps",
    [
        (200, 1, 9, 150, 3),  # no wrap-around
        (200, 2, 9, 150, 3),  # 2 envs whose episodes end at different times
        (17, 1, 9, 120, 3),  # wrap-around, many times
        (13, 2, 30, 90, 5),  # wrap-around with episodes longer than the buffer
        (11, 2, 2, 80, 1),  # 1-2 step episodes: the frame ring grows
        (9, 3, 6, 70, 4),
    ],
)
def test_equal_to_the_plain_buffer_on_random_episodes(size, n_envs, max_len, steps, n_steps):
    plain, frame = pair(size, n_envs, PixelADSEnv().observation_space, n_steps=n_steps, gamma=0.8)
    venv = venv_of(n_envs, seed=size, max_len=max_len)
    obs, rng = None, np.random.default_rng(size)
    for chunk in np.random.default_rng(size).integers(1, 25, 8):  # stop mid-episode, check, go on
        obs = fill((plain, frame), venv, int(chunk), obs, rng)
        assert_same_storage(plain, frame)
        if plain.n_ready:
            assert_same_samples(plain, frame, seed=int(chunk))
    fill((plain, frame), venv, steps, obs, rng)
    assert_same_storage(plain, frame)
    for seed in range(3):
        assert_same_samples(plain, frame, seed=seed)
    frame.gamma = plain.gamma = 0.97  # live gamma: read at sample time by both
    assert_same_samples(plain, frame)


def test_short_episodes_grow_the_frame_ring_with_a_warning():
    plain, frame = pair(20, 1, PixelADSEnv().observation_space)
    capacity = frame.frame_capacity
    with pytest.warns(UserWarning, match="frame_capacity"):
        fill((plain, frame), venv_of(1, seed=4, max_len=2), 60)
    assert frame.frame_capacity > capacity
    assert_same_storage(plain, frame)
    assert_same_samples(plain, frame)


def test_env_reset_without_done_starts_a_new_chain():
    """An episode abandoned by an env reset (new learn() call, resumed run): its slots stay pending."""
    plain, frame = pair(64, 1, PixelADSEnv().observation_space)
    venv = venv_of(1, seed=5, min_len=8, max_len=12)
    fill((plain, frame), venv, 7)
    fill((plain, frame), venv, 20)  # obs=None: the env is reset, the running episode never ends
    assert plain.n_orphaned_transitions == frame.n_orphaned_transitions == 7  # counted when the next one ends
    assert frame.n_chains >= 3 and not frame.ready[:7, 0].any()
    assert_same_storage(plain, frame)
    assert_same_samples(plain, frame)
    plain.abandon_pending_episodes()
    frame.abandon_pending_episodes()
    fill((plain, frame), venv, 15, obs=None)
    assert plain.n_orphaned_transitions == frame.n_orphaned_transitions > 7
    assert_same_storage(plain, frame)
    assert_same_samples(plain, frame)


def test_first_stack_repeats_the_reset_frame():
    _, frame = pair(32, 1, PixelADSEnv().observation_space)
    venv = venv_of(1, seed=1, max_len=6)
    fill((frame,), venv, 3)
    first = frame.get_observations(np.array([0]), np.array([0]))[0].reshape(K, C, S, S)
    assert all(np.array_equal(first[0], f) for f in first)
    assert frame.n_frames[0] == K + 3  # the reset stack (k frames) and one frame per transition


@pytest.mark.filterwarnings("ignore:ADSFrameReplayBuffer")
def test_frame_stack_of_one_and_other_channel_counts():
    for k, channels in [(1, 3), (4, 1)]:
        space = PixelADSEnv(k=k, channels=channels).observation_space
        plain, frame = _pair_frames(space, channels)
        venv = venv_of(2, seed=k, k=k, channels=channels, max_len=7)
        fill((plain, frame), venv, 40)
        assert frame.frame_stack == k and frame.frame_shape == (channels, S, S)
        assert_same_storage(plain, frame)
        assert_same_samples(plain, frame)


def _pair_frames(space, channels):
    common = dict(device="cpu", n_envs=2, n_steps=3, gamma=0.9)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    plain = ADSReplayBuffer(20, space, action_space, **common)
    return plain, ADSFrameReplayBuffer(20, space, action_space, frame_channels=channels, **common)


# ---------------------------------------------------------------------------------------------- invariants


def test_placeholders_then_relabel_and_no_ready_error():
    _, frame = pair(32, 1, PixelADSEnv().observation_space)
    env = PixelADSEnv(seed=2, max_len=1)
    obs, _ = env.reset()
    env.T = 5  # a known length
    with pytest.raises(NoReadyTransitionsError, match="ADSCallback"):
        frame.sample(4)
    act = np.zeros((1, 2), np.float32)
    for t in range(5):
        nxt, _, term, trunc, info = env.step(act[0])
        frame.add(obs[None], nxt[None], act, np.zeros(1), np.array([term or trunc]), [info])
        obs = nxt
        if t < 4:
            assert frame.n_ready == 0 and frame.reward_scale is None
            np.testing.assert_array_equal(frame.rewards[: t + 1, 0], 0.0)
    assert frame.ready[:5, 0].all() and frame.n_ready == 5 and frame.reward_scale is not None
    assert np.all(frame.sample(64).rewards.numpy() > 0)


def test_missing_ads_info_raises():
    _, frame = pair(8, 1, PixelADSEnv().observation_space)
    obs = np.zeros((1, K * C, S, S), np.uint8)
    with pytest.raises(MissingADSInfoError, match="ADSRewardWrapper"):
        frame.add(obs, obs, np.zeros((1, 2), np.float32), np.zeros(1), np.array([True]), [{}])


def test_sb3_observation_arrays_are_not_allocated():
    space = spaces.Box(0, 255, (9, 84, 84), np.uint8)
    plain, frame = pair(1000, 2, space)
    assert frame.observations.nbytes == frame.next_observations.nbytes == 0
    assert frame.observation_space is space and frame.obs_shape == (9, 84, 84)
    per_transition = frame.nbytes / (1000 * 2)
    assert per_transition < 1.15 * 3 * 84 * 84  # about one frame per transition (+ k per 32 for chain starts)
    assert plain.observations.nbytes + plain.next_observations.nbytes == 2 * 2000 * 9 * 84 * 84


def test_refuses_other_spaces_naming_the_plain_buffer():
    act = spaces.Box(-1.0, 1.0, (2,), np.float32)
    for space in [
        spaces.Box(-1, 1, (39,), np.float32),
        spaces.Box(0, 255, (9, 84, 84), np.float32),
        spaces.Box(0, 255, (8, 84, 84), np.uint8),
        spaces.Dict({"a": spaces.Box(0, 1, (2,))}),
    ]:
        with pytest.raises(ValueError, match="ADSReplayBuffer"):
            ADSFrameReplayBuffer(10, space, act)


def test_refuses_observations_that_are_not_shifting_stacks():
    _, frame = pair(8, 1, PixelADSEnv().observation_space)
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (1, K * C, S, S), dtype=np.uint8)
    nxt = rng.integers(0, 256, (1, K * C, S, S), dtype=np.uint8)
    with pytest.raises(NotAFrameStackError, match="shifted by one frame"):
        frame.add(obs, nxt, np.zeros((1, 2), np.float32), np.zeros(1), np.array([False]), [{}])


def test_pickle_keeps_only_the_filled_part_and_restores_the_capacity():
    plain, frame = pair(400, 2, PixelADSEnv().observation_space)
    venv = venv_of(2, seed=3, max_len=9)
    obs = fill((plain, frame), venv, 30)
    data = pickle.dumps(frame, protocol=pickle.HIGHEST_PROTOCOL)
    frames_needed = int(frame.n_frames.sum())
    assert len(data) < 1.2 * frames_needed * C * S * S + 20_000  # not the 400-slot capacity
    assert len(data) < 0.5 * frame.nbytes
    clone = pickle.loads(data)
    assert clone.buffer_size == frame.buffer_size and clone.frames.shape == frame.frames.shape
    assert_same_storage(plain, clone)
    assert_same_samples(plain, clone)
    # the clone keeps working: more transitions, wrap-around
    plain2 = copy.deepcopy(plain)
    fill((plain2, clone), venv, 900, obs)
    assert clone.full
    assert_same_storage(plain2, clone)
    clone2 = pickle.loads(pickle.dumps(clone))  # full and wrapped: the needed frames wrap the ring
    assert_same_storage(plain2, clone2)
    assert_same_samples(plain2, clone2)


def test_reset_forgets_everything():
    plain, frame = pair(16, 1, PixelADSEnv().observation_space)
    venv = venv_of(1, max_len=5)
    fill((plain, frame), venv, 20)
    plain.reset()
    frame.reset()
    assert frame.n_ready == 0 and frame.n_frames[0] == 0
    fill((plain, frame), venv, 12, obs=None)
    assert_same_storage(plain, frame)


# ---------------------------------------------------------------------------------------------- with DrQ


def test_drq_td3_trains_with_the_frame_buffer():
    env = PixelADSEnv(seed=0, max_len=8, size=32)
    model = DrQTD3(
        DrQTD3Policy,
        env,
        buffer_size=300,
        learning_starts=20,
        batch_size=16,
        replay_buffer_class=ADSFrameReplayBuffer,
        replay_buffer_kwargs=dict(n_steps=3),
        action_noise=NormalActionNoise(np.zeros(2), 0.3 * np.ones(2)),
        policy_kwargs=dict(net_arch=[16, 16], feature_dim=8, features_extractor_kwargs=dict(n_filters=4)),
        seed=0,
        device="cpu",
    )
    assert isinstance(model.replay_buffer, ADSFrameReplayBuffer)
    model.learn(60)
    assert model._n_updates > 0
    buffer = model.replay_buffer
    assert buffer.n_ready > 0 and buffer.observations.nbytes == 0
    batch = buffer.sample(8)
    assert batch.observations.shape == (8, K * C, 32, 32) and batch.observations.dtype == th.uint8


# ---------------------------------------------------------------------------------------------- examples.train


@pytest.mark.parametrize(
    "argv, capacity, buffer_class",
    [
        (["--obs", "pixels", "--frames", "3000"], 1500, ADSFrameReplayBuffer),  # 3000 frames / action repeat 2
        (["--obs", "pixels", "--frames", "2000000"], 150_000, ADSFrameReplayBuffer),  # Table 1's capacity
        (["--obs", "pixels", "--frames", "3000", "--buffer-size", "7000"], 7000, ADSFrameReplayBuffer),
        (["--obs", "state", "--frames", "3001", "--n-envs", "2"], 1502, ADSReplayBuffer),  # whole steps of all envs
    ],
)
def test_train_hyperparams_pick_the_buffer_and_cap_its_capacity(argv, capacity, buffer_class):
    from examples.run_setup import hyperparams
    from examples.run_spec import resolve_args
    from examples.train import build_parser

    class Venv:
        action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)

    args = resolve_args(build_parser("train").parse_args(["--task", "door-unlock-v3", *argv]))
    params = hyperparams(args, Venv())
    assert params["buffer_size"] == capacity and params["replay_buffer_class"] is buffer_class


# ---------------------------------------------------------------------------------------------- save_run / load_run


def _pixel_td3(n_envs: int = 2, buffer_size: int = 400):
    venv = DummyVecEnv([lambda i=i: PixelADSEnvWithRecognizer(seed=i, max_len=8, size=32) for i in range(n_envs)])
    return DrQTD3(
        DrQTD3Policy,
        venv,
        buffer_size=buffer_size,
        learning_starts=20,
        batch_size=16,
        replay_buffer_class=ADSFrameReplayBuffer,
        action_noise=NormalActionNoise(np.zeros(2), 0.3 * np.ones(2)),
        policy_kwargs=dict(net_arch=[16, 16], feature_dim=8, features_extractor_kwargs=dict(n_filters=4)),
        seed=0,
        device="cpu",
    )


def test_save_run_writes_only_the_filled_part_and_resumes(tmp_path, monkeypatch):
    from sb3_integration import persistence
    from sb3_integration.callback import ADSCallback

    model = _pixel_td3()
    callback = ADSCallback(recognizer_kwargs=dict(rule="paper"))
    model.learn(60, callback=callback)  # 30 of 200 slots per env
    buffer = model.replay_buffer
    run = persistence.save_run(tmp_path / "run", model, callback)
    written = (run / persistence.BUFFER_FILE).stat().st_size
    frame_bytes = C * 32 * 32
    assert written < (int(buffer.n_frames.sum()) + 40) * frame_bytes < 0.5 * buffer.nbytes
    assert 0.8 * written < persistence.buffer_pickle_nbytes(buffer) < written  # + the spaces, scalars

    model2, callback2 = persistence.load_run(run, _pixel_td3())
    buffer2 = model2.replay_buffer
    assert isinstance(buffer2, ADSFrameReplayBuffer)
    assert buffer2.buffer_size == buffer.buffer_size and buffer2.frames.shape == buffer.frames.shape
    np.random.seed(1)
    a = buffer.sample(32)
    np.random.seed(1)
    b = buffer2.sample(32)
    for field in ("observations", "next_observations", "actions", "rewards", "dones", "discounts"):
        assert th.equal(getattr(a, field), getattr(b, field)), field
    model2.learn(400, callback=callback2, reset_num_timesteps=False)  # past the capacity: wraps around
    assert buffer2.full and buffer2.n_ready > 0
    buffer2.sample(64)

    # resumed with more frames than the capped capacity: the loaded buffer is enlarged, nothing moves
    model3, _ = persistence.load_run(run, _pixel_td3(buffer_size=1000))
    buffer3 = model3.replay_buffer
    assert buffer3.buffer_size == 500 and model3.buffer_size == 1000 and buffer3.pos == buffer.pos
    np.random.seed(1)
    assert th.equal(buffer3.sample(32).next_observations, a.next_observations)

    # a buffer above the threshold is announced before it is written
    monkeypatch.setattr(persistence, "LARGE_BUFFER_BYTES", 1000)
    with pytest.warns(UserWarning, match=r"GB replay buffer .*--no-save-buffer"):
        persistence.save_run(tmp_path / "run2", model, callback)


def test_metaworld_episodes_never_grow_the_default_frame_ring():
    """63-step episodes (125 frames, action repeat 2): the default spare frames hold every chain start."""
    import warnings

    plain, frame = pair(700, 1, PixelADSEnv().observation_space, n_steps=3)
    capacity = frame.frame_capacity
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fill((plain, frame), venv_of(1, seed=6, min_len=63, max_len=63), 2500)
    assert frame.frame_capacity == capacity and frame.full
    assert_same_storage(plain, frame)


@pytest.mark.parametrize("first, then", [(20, 30), (27, 40), (9, 5)])  # exactly full, wrapped, not full
def test_enlarge_keeps_the_transitions_in_order(first, then):
    space = PixelADSEnv().observation_space
    plain, frame = pair(20, 2, space)
    big_plain, _ = pair(60, 2, space)
    venv, venv2 = venv_of(2, seed=7, max_len=9), venv_of(2, seed=7, max_len=9)
    obs = fill((plain, frame), venv, first, rng=np.random.default_rng(1))
    obs2 = fill((big_plain,), venv2, first, rng=np.random.default_rng(1))
    kept = min(first, 20)
    slots, envs = np.repeat(np.arange(kept), 2), np.tile(np.arange(2), kept)
    oldest_first = (plain.pos + np.arange(kept)) % 20 if plain.full else np.arange(kept)
    expected = plain.observations[np.repeat(oldest_first, 2), envs]
    plain.enlarge(120)
    frame.enlarge(120)
    assert plain.buffer_size == frame.buffer_size == 60 and plain.pos == frame.pos == kept and not frame.full
    np.testing.assert_array_equal(plain.observations[slots, envs], expected)
    assert_same_storage(plain, frame)
    rng = np.random.default_rng(2)
    fill((plain, frame), venv, then, obs, rng=rng)
    fill((big_plain,), venv2, then, obs2, rng=np.random.default_rng(2))
    assert_same_storage(plain, frame)
    assert_same_samples(plain, frame)
    if first <= 20:  # nothing was overwritten: the same layout as a buffer that was large from the start
        assert_same_storage(big_plain, frame)
