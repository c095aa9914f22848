"""End to end on CPU: a 2-D point-mass reach, demos from a hand-made expert, TD3 + ADS.

Real ``ADSRewardWrapper`` and ``ProgressRecognizer`` (reference rule), real SB3 TD3, about 10 s.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv

from ads_wrappers import ADSRewardWrapper, ProgressRecognizer
from ads_wrappers.envs.pointmass import HORIZON, PointMass, expert_demos
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.callback import ADSCallback
from tests.test_callback import Capture

__all__ = ["PointMass", "expert_demos", "make_td3"]  # shared with test_resume.py


def make_td3(env, seed=0, algo: type[TD3] = TD3, **kw) -> TD3:
    kwargs = dict(
        learning_starts=200,
        batch_size=64,
        buffer_size=10_000,
        learning_rate=1e-3,
        replay_buffer_class=ADSReplayBuffer,
        replay_buffer_kwargs=dict(n_steps=3),
        action_noise=NormalActionNoise(np.zeros(2), 0.3 * np.ones(2)),
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=seed,
        device="cpu",
    )
    kwargs.update(kw)
    return algo("MlpPolicy", env, **kwargs)


def test_td3_point_mass_end_to_end():
    th.manual_seed(0)
    demos = expert_demos()
    wrappers: list[ADSRewardWrapper] = []

    def make_env():
        wrappers.append(ADSRewardWrapper(PointMass(), demos))
        return wrappers[-1]

    venv = DummyVecEnv([make_env])
    model = make_td3(venv)
    cap = Capture()
    model.set_logger(Logger(folder=None, output_formats=[cap]))
    buf = model.replay_buffer
    sampled = {"batches": 0}
    orig_sample = buf.sample

    def checked_sample(batch_size, env=None):
        batch = orig_sample(batch_size, env)
        assert th.all(batch.rewards != 0), "a placeholder reward was sampled"
        sampled["batches"] += 1
        return batch

    buf.sample = checked_sample
    with pytest.warns(UserWarning, match="designed for update_mode='eval'"):
        cb = ADSCallback(update_mode="episodes")  # recognizer built by the wrapper (reference rule)
    model.learn(900, callback=cb, log_interval=1)

    rec = cb.recognizer
    assert isinstance(rec, ProgressRecognizer) and rec.rule_name == "reference"
    assert sampled["batches"] > 600

    # rewards were relabelled: every finished episode holds its OT rewards at the shared scale
    scale = buf.reward_scale  # held by the buffer only, fitted by the first episode
    assert scale is not None and not hasattr(wrappers[0], "reward_scale")
    size, ready = buf.size(), buf.ready_mask()[:, 0]
    n_done = 900 // HORIZON
    assert ready[: n_done * HORIZON].all() and not ready[n_done * HORIZON :].any()
    np.testing.assert_array_equal(buf.rewards[n_done * HORIZON : size, 0], 0.0)  # pending: placeholders
    for ep in (0, n_done // 2, n_done - 1):
        sl = slice(ep * HORIZON, (ep + 1) * HORIZON)
        frames = np.concatenate([buf.observations[sl.start : sl.start + 1, 0], buf.next_observations[sl, 0]])
        rewards = wrappers[0].relabel(frames)["rewards"]
        if ep == 0:
            assert scale == 10.0 / abs(float(rewards.sum(dtype=np.float64)))
        np.testing.assert_allclose(buf.rewards[sl, 0], rewards * np.float32(scale), rtol=1e-4, atol=1e-6)
    assert np.all(buf.rewards[: n_done * HORIZON, 0] != 0)

    # gamma rose with k, was logged, and model, buffer and recognizer agree
    ks = [k for _, k in cap.series("ads/progress_k")]
    gammas = [g for _, g in cap.series("ads/gamma")]
    assert ks[0] == int(0.2 * (HORIZON + 1)) and ks[-1] > ks[0] + 3
    assert ks == sorted(ks) and gammas == sorted(gammas)
    for _, row in cap.rows:
        if "ads/gamma" in row:
            assert row["ads/gamma"] == pytest.approx(0.2 ** (1 / row["ads/progress_k"]))
    assert model.gamma == buf.gamma == rec.gamma == gammas[-1]
    last = cap.last()
    assert last["ads/reward_scale"] == scale
    assert np.isfinite(last["ads/match_score"]) and np.isfinite(last["ads/ref_score"])
    assert "ads/env_success_rate" in last and "ads/proxy_reward_mean" in last
