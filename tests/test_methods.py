"""The method registry, and a tiny TD3 training run on PointMass for every method family.

Every reward x schedule family runs ~60 agent steps (CPU, a few seconds in all): gamma on the model
and the buffer, the wrapper's reward source, the training envs' horizon (truncating schedules) and
the recognizer's update mode are checked after each.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import DummyVecEnv

from ads_wrappers import ADSRewardWrapper
from ads_wrappers.envs.pointmass import HORIZON, PointMass, expert_demos
from ads_wrappers.schedules import (
    ADSGamma,
    ConstantGamma,
    ExponentialGamma,
    LinearTruncation,
    RecognizerTiers,
    RecognizerTruncation,
    TieredTruncation,
)
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.callback import ADSCallback
from sb3_integration.methods import UnknownMethodError, example_methods, methods_help, parse_frames, parse_method

DEMOS = expert_demos(3)


def test_every_reward_combines_with_every_schedule():
    names = example_methods()
    assert len(names) == 5 * 9 and len(set(names)) == len(names)  # ot, goal, lis, gaifo, env
    for name in ("ot", "ot-ads", "goal-ads", "lis-ads", "ot-ads-paper", "ot-gamma0.9", "ot-exp500k", "ot-exp1m",
                 "ot-trunc-linear1m", "ot-trunc-k", "ot-tiers250k", "ot-tiers-k", "lis-tiers-k"):  # fmt: skip
        assert parse_method(name).name == name
    assert {parse_method(n).reward for n in names} == {"ot", "goal", "lis", "gaifo", "env"}


def test_parsed_schedules_and_update_modes():
    cases = {
        "ot": (ConstantGamma(0.99), "eval"),
        "goal": (ConstantGamma(0.99), "eval"),
        "ot-ads": (ADSGamma("reference"), "eval"),
        "lis-ads-paper": (ADSGamma("paper"), "episodes"),
        "ot-gamma0.93": (ConstantGamma(0.93), "eval"),
        "ot-exp500k": (ExponentialGamma(0.9, 0.99, 500_000), "eval"),
        "goal-exp1m": (ExponentialGamma(0.9, 0.99, 1_000_000), "eval"),
        "ot-trunc-linear1m": (LinearTruncation(1_000_000), "eval"),
        "ot-trunc-k": (RecognizerTruncation("reference"), "eval"),
        "ot-tiers250k": (TieredTruncation(250_000), "eval"),
        "ot-tiers-k": (RecognizerTiers("reference"), "eval"),
    }
    for name, (schedule, mode) in cases.items():
        method = parse_method(name)
        assert (method.schedule, method.update_mode) == (schedule, mode), name
        assert method.section and method.description
    assert parse_method("ot").fixed_gamma == 0.99 and parse_method("ot-ads").fixed_gamma is None
    assert parse_method("ot").section == "Sec. 2.2, App. A.2" and parse_method("ot-ads").section == "Sec. 4.2"
    assert parse_method("goal-ads").section == "App. C.2 + Sec. 4.2"
    assert parse_method("ot-ads").config()["schedule"] == {"type": "ADSGamma", "rule": "reference"}
    assert [parse_frames(t) for t in ("250000", "250k", "1m", "1.5M")] == [250_000, 250_000, 1_000_000, 1_500_000]


def test_unknown_methods_name_close_matches_and_the_grammar():
    with pytest.raises(UnknownMethodError, match=r"Unknown method 'ot-adss'\. Did you mean 'ot-ads'"):
        parse_method("ot-adss")
    with pytest.raises(
        UnknownMethodError, match=r"'goal-gamma1\.5' \(gamma<G>'s G must lie in the open interval \(0, 1\), got '1\.5'"
    ):
        parse_method("goal-gamma1.5")
    with pytest.raises(UnknownMethodError, match="rewards ot, goal, lis, gaifo, env; schedules ads, ads-paper"):
        parse_method("gail-ads")
    with pytest.raises(UnknownMethodError, match="Did you mean 'ot-exp500k'"):
        parse_method("ot-exp500q")


def test_help_lists_every_family_with_its_section():
    text = methods_help()
    for piece in ("-ads-paper", "-exp<N>", "-trunc-linear<N>", "-tiers-k", "[App. C.5]", "[Sec. 4.2]", "lis"):
        assert piece in text


class EpisodeLengths(BaseCallback):
    """Records ``(end step, length)`` of every finished training episode."""

    def __init__(self):
        super().__init__()
        self.episodes: list[tuple[int, int]] = []

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            if done:
                self.episodes.append((self.num_timesteps, info["ads"]["episode_length"]))
        return True


def _train(reward: str, steps: int, seed: int = 0, **callback_kwargs) -> tuple[TD3, ADSCallback, EpisodeLengths]:
    venv = DummyVecEnv([lambda: ADSRewardWrapper(PointMass(), DEMOS, reward=reward)])
    eval_env = ADSRewardWrapper(PointMass(), DEMOS, reward=reward)
    model = TD3(
        "MlpPolicy", venv, learning_starts=0, batch_size=16, buffer_size=1000, seed=seed, device="cpu",
        replay_buffer_class=ADSReplayBuffer, policy_kwargs=dict(net_arch=[8]), train_freq=(1, "episode"),
    )  # fmt: skip
    callback = ADSCallback(eval_env=eval_env, eval_freq=50, n_eval_episodes=1, **callback_kwargs)
    lengths = EpisodeLengths()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the recognizer's unrejectable-prefix note on tiny demos
        model.learn(steps, callback=CallbackList([callback, lengths]))
    return model, callback, lengths


SMOKE = example_methods() + ["ot-exp100", "goal-trunc-linear60", "lis-tiers20"]  # the last three move in 60 steps


@pytest.mark.parametrize("name", SMOKE)
def test_every_method_trains(name):
    method = parse_method(name)
    model, callback, lengths = _train(method.wrapper_reward, 60, frames_per_step=2, **method.callback_kwargs())
    env = model.get_env()
    assert env.get_attr("reward_source")[0].name == method.wrapper_reward
    assert 0.0 < callback.gamma < 1.0 and model.gamma == model.replay_buffer.gamma == callback.gamma
    assert callback.gamma == method.schedule(callback.discount.progress(callback.model)).gamma
    assert callback.n_train_episodes == len(lengths.episodes) >= 1
    assert callback.evaluation.n_evals == 2  # at step 50 and the final policy at 60
    assert callback.evaluation.env.horizon is None  # evaluations keep the full horizon
    if method.schedule.truncates:
        assert 1 <= callback.discount.horizon <= HORIZON and env.get_attr("horizon")[0] == callback.discount.horizon
        assert all(1 <= length <= HORIZON for _, length in lengths.episodes)
    else:
        assert callback.discount.horizon is None and env.get_attr("horizon")[0] is None
        assert all(length == HORIZON for _, length in lengths.episodes)
    if method.update_mode == "episodes":
        assert callback.recognizer.rule_name == "paper" and callback.discount.n_updates == callback.n_train_episodes
    else:
        assert (
            callback.recognizer.rule_name == "reference" and callback.discount.n_updates == callback.evaluation.n_evals
        )
    if isinstance(method.schedule, RecognizerTruncation):
        assert callback.discount.horizon == min(callback.k, HORIZON)


def test_episode_lengths_follow_the_tiered_schedule():
    schedule = TieredTruncation(frames=50)  # tiers 7, 13, 19, 25 steps of T = 25, one every 50 steps
    model, callback, lengths = _train("ot", 260, schedule=schedule)
    tiers = [7, 13, 19, 25]
    start, expected = 0, []
    for end, _ in lengths.episodes:
        # an episode starts (auto-reset) on the step that ended the last one and takes the horizon sent after it
        expected.append(tiers[min(start // 50, 3)])
        start = end
    assert [length for _, length in lengths.episodes] == expected
    assert set(expected) == set(tiers)  # every tier was reached
    assert callback.discount.horizon == 25 and callback.discount.demo_horizon == 25


def test_frames_per_step_scales_the_schedule():
    model, callback, lengths = _train("ot", 30, schedule=LinearTruncation(frames=100), frames_per_step=2)
    frames = 2 * model.num_timesteps
    assert callback.discount.progress(callback.model).frames == frames < 100
    assert callback.discount.horizon == math.ceil(25 * frames / 100) < 25
    assert lengths.episodes[0][1] == 1  # the first episode started at frame 0: horizon ceil(0) -> 1


def test_fixed_gamma_is_constant_gamma_and_conflicts_with_a_schedule():
    assert ADSCallback(fixed_gamma=0.9, recognizer_kwargs={"rule": "paper"}).discount.schedule == ConstantGamma(0.9)
    with pytest.raises(ValueError, match="either fixed_gamma"):
        ADSCallback(fixed_gamma=0.9, schedule=ConstantGamma(0.9))
    with pytest.raises(ValueError, match="wants the 'paper' progress rule"):
        ADSCallback(schedule=ADSGamma("paper"), recognizer_kwargs={"rule": "reference"})


def test_schedule_survives_the_callback_state():
    model, callback, _ = _train("goal", 30, schedule=ExponentialGamma(frames=100))
    restored = ADSCallback.from_state_dict(callback.state_dict(), eval_env=callback.evaluation.env)
    assert restored.discount.schedule == ExponentialGamma(frames=100) and restored.discount.fixed_gamma is None
    restored.attach(model)
    assert restored.gamma == callback.gamma == model.gamma
    t = model.num_timesteps / 100  # frames_per_step 1
    assert 0 < t < 1 and np.isclose(callback.gamma, 1 - 0.1 * 0.1**t)
