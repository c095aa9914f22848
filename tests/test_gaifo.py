"""GAIfO (sb3_integration.gaifo): discriminator, gradient penalty, the buffer override, the callback slot,
persistence, and smoke runs (PointMass through the registry, examples.train on Meta-World state, DrQ pixels)."""

from __future__ import annotations

import copy
import pickle
import warnings
from types import SimpleNamespace

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.vec_env import DummyVecEnv

from ads_wrappers import ADSRewardWrapper
from ads_wrappers.envs.pointmass import HORIZON, PointMass, expert_demos
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.callback import ADSCallback
from sb3_integration.drq import DrQTD3, DrQTD3Policy
from sb3_integration.gaifo import Discriminator, GAIfOReward, gradient_penalty
from sb3_integration.methods import parse_method
from sb3_integration.persistence import load_run, save_run

DEMOS = expert_demos(3)


def _stub_model(dim: int) -> SimpleNamespace:
    """What GAIfOReward reads of a model with SB3's MlpPolicy: policy (no DrQ critic), device, obs space."""
    space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
    return SimpleNamespace(policy=SimpleNamespace(), device=th.device("cpu"), observation_space=space)


# ------------------------------------------------------------------ discriminator and penalty
def test_discriminator_separates_two_gaussians_rewards_have_the_right_sign_and_order():
    th.manual_seed(0)
    rng = np.random.default_rng(0)
    expert_mean, agent_mean = np.array([1.0, 1.0], np.float32), np.array([-1.0, -1.0], np.float32)
    reward = GAIfOReward(rng.normal(expert_mean, 0.5, (2000, 2)).astype(np.float32), hidden=(32, 32),
                         learning_rate=1e-3, batch_size=128)  # fmt: skip
    reward.attach(_stub_model(2))
    for _ in range(300):
        expert = reward.expert[rng.integers(0, len(reward.expert), 128)]
        reward.train_step(expert, rng.normal(agent_mean, 0.5, (128, 2)).astype(np.float32))
    assert reward.n_steps == 300
    expert_r = reward.rewards(rng.normal(expert_mean, 0.5, (500, 2)).astype(np.float32))
    agent_r = reward.rewards(rng.normal(agent_mean, 0.5, (500, 2)).astype(np.float32))
    assert expert_r.dtype == np.float32 and expert_r.shape == (500,)
    assert expert_r.mean() > 0 > agent_r.mean()  # logit log D - log(1 - D): positive where D > 1/2
    assert np.mean(expert_r > agent_r) > 0.95
    t = np.linspace(0, 1, 21, dtype=np.float32)[:, None]
    line = reward.rewards(agent_mean + t * (expert_mean - agent_mean))
    assert np.all(np.diff(line) > 0)  # monotone from the agent's mean to the expert's
    # the logit is log D - log(1 - D) of D = sigmoid(logit)
    d = th.sigmoid(th.as_tensor(line, dtype=th.float64))
    assert np.allclose(line, (th.log(d) - th.log1p(-d)).numpy(), atol=1e-5)


def test_gradient_penalty_equals_a_per_sample_autograd_reference():
    th.manual_seed(1)
    disc = Discriminator(5, (16, 16)).double()
    expert, agent = th.randn(7, 5, dtype=th.float64), th.randn(7, 5, dtype=th.float64)
    alpha = th.rand(7, dtype=th.float64)
    fast = gradient_penalty(disc, expert, agent, weight=10.0, alpha=alpha)
    terms = []
    for i in range(7):
        x = (alpha[i] * expert[i] + (1 - alpha[i]) * agent[i]).clone().requires_grad_(True)
        (g,) = th.autograd.grad(disc(x[None])[0], x, create_graph=True)
        terms.append((th.sqrt((g**2).sum()) - 1) ** 2)
    slow = 10.0 * th.stack(terms).mean()
    assert th.allclose(fast, slow, rtol=1e-10, atol=1e-12)
    # and its gradient with respect to the discriminator's weights agrees too
    params = list(disc.parameters())
    fast_grads = th.autograd.grad(fast, params, retain_graph=True, allow_unused=True)
    slow_grads = th.autograd.grad(slow, params, allow_unused=True)
    assert fast_grads[-1] is None and slow_grads[-1] is None  # the last bias does not move input gradients
    for a, b in zip(fast_grads[:-1], slow_grads[:-1]):
        assert th.allclose(a, b, rtol=1e-8, atol=1e-10)
    # random interpolates by default: still a non-negative scalar
    assert gradient_penalty(disc, expert, agent).ndim == 0 >= -gradient_penalty(disc, expert, agent).item()


# ------------------------------------------------------------------ replay buffer override
@pytest.mark.parametrize("buffer_size", [200, 10])  # 10 < HORIZON: only the episode's last 10 slots remain
def test_buffer_override_is_what_gets_written(buffer_size):
    env = ADSRewardWrapper(PointMass(), DEMOS, reward="none", on_unclaimed="ignore")
    env.action_space.seed(0)
    buf = ADSReplayBuffer(buffer_size, env.observation_space, env.action_space, device="cpu", reward_scale=1.0)
    calls = []

    def override(next_obs):
        calls.append(next_obs.copy())
        return 3.0 * next_obs[:, 0] + next_obs[:, 1]

    buf.set_reward_override(override)
    obs, _ = env.reset(seed=0)
    seen = []
    for t in range(HORIZON):
        action = env.action_space.sample()
        nxt, r, term, trunc, info = env.step(action)
        assert (term or trunc) == (t == HORIZON - 1)
        buf.add(obs[None], nxt[None], action[None], np.array([r]), np.array([term or trunc]), [info])
        seen.append(nxt)
        obs = nxt
        if t < HORIZON - 1:  # placeholders: 0 and pending until the episode ends
            assert not calls and buf.n_ready == 0 and np.all(buf.rewards == 0)
    assert len(calls) == 1
    # the "none" source: zero payload rewards (never written here), but the costs the recognizer needs
    assert np.all(info["ads"]["rewards"] == 0) and np.isfinite(info["ads"]["costs"]).any()
    n = min(HORIZON, buffer_size)
    assert np.array_equal(calls[0], np.stack(seen[HORIZON - n :]))  # the episode's next frames, in order
    idx = np.arange(HORIZON - n, HORIZON) % buffer_size
    assert np.array_equal(buf.rewards[idx, 0], override(calls[0]).astype(np.float32))  # scale 1
    assert buf.ready[idx, 0].all() and buf.n_ready == n
    slots, _ = buf.sample_ready_indices(64)  # only ready slots are drawn
    assert set(slots.tolist()) <= set(idx.tolist())
    # the override (here an unpicklable closure) is not pickled with the buffer
    restored = pickle.loads(pickle.dumps(buf))
    assert restored._reward_override is None and np.array_equal(restored.rewards, buf.rewards)
    buf.set_reward_override(lambda next_obs: np.zeros(3))  # a wrong shape is refused
    obs, _ = env.reset(seed=1)
    with pytest.raises(ValueError, match="override returned shape"):
        for _ in range(HORIZON):
            action = env.action_space.sample()
            nxt, r, term, trunc, info = env.step(action)
            buf.add(obs[None], nxt[None], action[None], np.array([r]), np.array([term or trunc]), [info])
            obs = nxt


def test_without_override_the_payload_rewards_are_written():
    env = ADSRewardWrapper(PointMass(), DEMOS, reward="ot", on_unclaimed="ignore")
    env.action_space.seed(0)
    buf = ADSReplayBuffer(200, env.observation_space, env.action_space, device="cpu", reward_scale=2.0)
    obs, _ = env.reset(seed=0)
    for _ in range(HORIZON):
        action = env.action_space.sample()
        nxt, r, term, trunc, info = env.step(action)
        buf.add(obs[None], nxt[None], action[None], np.array([r]), np.array([term or trunc]), [info])
        obs = nxt
    assert np.array_equal(buf.rewards[:HORIZON, 0], buf.scale(info["ads"]["rewards"]))


# ------------------------------------------------------------------ the callback slot and training runs
def _train(method_name: str, steps: int, seed: int = 0, model_kwargs=None, **callback_kwargs):
    """TD3 on PointMass with the method's wrapper source, buffer scale and GAIfO reward (as examples.train)."""
    method = parse_method(method_name)
    venv = DummyVecEnv([lambda: ADSRewardWrapper(PointMass(), DEMOS, reward=method.wrapper_reward)])
    eval_env = ADSRewardWrapper(PointMass(), DEMOS, reward=method.wrapper_reward)
    kwargs = dict(learning_starts=30, batch_size=16, buffer_size=1000, seed=seed, device="cpu",
                  policy_kwargs=dict(net_arch=[8]))  # fmt: skip
    kwargs.update(model_kwargs or {})
    model = TD3(
        "MlpPolicy", venv, replay_buffer_class=ADSReplayBuffer,
        replay_buffer_kwargs=dict(reward_scale=method.reward_scale), **kwargs,
    )  # fmt: skip
    reward = GAIfOReward(DEMOS, hidden=(16, 16), batch_size=32) if method.learner_side else None
    callback = ADSCallback(eval_env=eval_env, eval_freq=50, n_eval_episodes=1, learner_reward=reward,
                           **method.callback_kwargs(), **callback_kwargs)  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the recognizer's unrejectable-prefix note on tiny demos
        model.learn(steps, callback=callback)
    return model, callback, reward


@pytest.mark.parametrize("name", ["gaifo", "gaifo-ads", "gaifo-ads-paper", "gaifo-gamma0.9"])
def test_gaifo_methods_train_through_the_registry(name):
    method = parse_method(name)
    assert method.reward == "gaifo" and method.wrapper_reward == "none" and method.reward_scale == 1.0
    assert method.learner_side and "App. A.2" in method.section
    model, callback, reward = _train(name, 80)
    buf = model.replay_buffer
    assert model.get_env().get_attr("reward_source")[0].name == "none"
    assert buf.reward_scale == 1.0 and buf._reward_override == reward.rewards
    assert reward.model is model and not reward.uses_critic_features  # MlpPolicy: the raw state vector
    ready = buf.rewards[: buf.size(), 0][buf.ready[: buf.size(), 0]]
    assert ready.size == 75 and np.all(ready != 0)  # 3 episodes relabelled with the discriminator's logits
    assert reward.n_steps == model._n_updates > 0 and callback.learner.n_steps == reward.n_steps
    assert 0.0 < callback.gamma < 1.0 and callback.n_train_episodes == 3
    assert callback.evaluation.n_evals == 2  # at step 50 and the final policy at 80
    if method.update_mode == "episodes":
        assert callback.discount.n_updates == callback.n_train_episodes


@pytest.mark.parametrize(
    "model_kwargs",
    [dict(), dict(gradient_steps=2), dict(train_freq=(1, "episode"), gradient_steps=-1),
     dict(train_freq=4, gradient_steps=-1)],
)  # fmt: skip
def test_one_discriminator_step_per_gradient_step(model_kwargs):
    model, callback, reward = _train("gaifo-ads", 90, model_kwargs=dict(learning_starts=10, **model_kwargs))
    assert model._n_updates > 0 and reward.n_steps == model._n_updates  # gated rollouts: 0 of each


def test_state_dict_round_trip_and_save_load_run(tmp_path):
    model, callback, reward = _train("gaifo-ads", 60)
    state = callback.state_dict()
    assert state["learner_reward"]["n_steps"] == reward.n_steps > 0
    fresh = GAIfOReward(DEMOS, hidden=(16, 16), batch_size=32)
    restored = ADSCallback.from_state_dict(copy.deepcopy(state), eval_env=callback.evaluation.env, learner_reward=fresh)
    assert restored.state_dict()["learner_reward"]["n_steps"] == reward.n_steps  # kept until attached
    restored.attach(model)
    for a, b in zip(fresh.discriminator.parameters(), reward.discriminator.parameters()):
        assert th.equal(a, b)
    assert fresh.optimizer.state_dict()["state"].keys() == reward.optimizer.state_dict()["state"].keys()
    obs = np.stack(DEMOS[0])
    assert np.array_equal(fresh.rewards(obs), reward.rewards(obs))
    # the same through save_run / load_run (the GAIfO object goes in through callback_kwargs)
    save_run(tmp_path / "ckpt", model, callback)
    venv = DummyVecEnv([lambda: ADSRewardWrapper(PointMass(), DEMOS, reward="none")])
    again = GAIfOReward(DEMOS, hidden=(16, 16), batch_size=32)

    def fresh_model():
        return TD3("MlpPolicy", venv, replay_buffer_class=ADSReplayBuffer, learning_starts=30, batch_size=16,
                   buffer_size=1000, device="cpu", policy_kwargs=dict(net_arch=[8]),
                   replay_buffer_kwargs=dict(reward_scale=1.0))  # fmt: skip

    loaded, cb = load_run(tmp_path / "ckpt", fresh_model(), eval_env=callback.evaluation.env,
                          callback_kwargs={"learner_reward": again})  # fmt: skip
    assert again.model is loaded and loaded.replay_buffer._reward_override == again.rewards
    assert np.array_equal(again.rewards(obs), reward.rewards(obs)) and again.n_steps == reward.n_steps
    with pytest.raises(ValueError, match="learner-side reward"):
        load_run(tmp_path / "ckpt", fresh_model(), eval_env=callback.evaluation.env)


# ------------------------------------------------------------------ pixels: DrQ critic features
def _dot_env():
    from tests.test_drq import DotEnv as _Dot  # the tiny pixel env of the DrQ tests

    return _Dot(size=32, channels=3, horizon=10)


def test_pixel_features_come_from_the_critic_trunk_and_get_no_gradient():
    env = _dot_env()
    demos = []
    for seed in range(2):
        obs, _ = env.reset(seed=seed)
        frames = [obs]
        for _ in range(env.horizon):
            obs = env.step(np.zeros(2, np.float32))[0]
            frames.append(obs)
        demos.append(np.stack(frames))
    wrapped = DummyVecEnv([lambda: ADSRewardWrapper(_dot_env(), demos, reward="none")])
    model = DrQTD3(
        DrQTD3Policy, wrapped, buffer_size=500, learning_starts=15, batch_size=8, seed=0, device="cpu",
        replay_buffer_class=ADSReplayBuffer, replay_buffer_kwargs=dict(reward_scale=1.0),
        policy_kwargs=dict(net_arch=[16], feature_dim=8, features_extractor_kwargs=dict(n_filters=4)),
    )  # fmt: skip
    reward = GAIfOReward(demos, hidden=(16,), batch_size=8)
    callback = ADSCallback(recognizer_kwargs=dict(rule="paper"), learner_reward=reward)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        model.learn(40, callback=callback)
    assert reward.uses_critic_features and reward.discriminator.in_dim == 8  # the trunk's feature_dim
    assert reward.n_steps == model._n_updates > 0
    critic = model.policy.critic
    obs = demos[0]
    with th.no_grad():
        expected = critic.trunk(critic.encode(th.as_tensor(obs)))
    assert th.equal(reward.features(obs), expected)
    # a discriminator step changes the discriminator only: no gradient reaches the encoder or the trunk
    before = [p.detach().clone() for p in critic.parameters()]
    for p in critic.parameters():
        p.grad = None
    disc_before = [p.detach().clone() for p in reward.discriminator.parameters()]
    reward.train_steps(1)
    assert all(p.grad is None for p in critic.parameters())
    assert all(th.equal(a, b) for a, b in zip(before, critic.parameters()))
    assert any(not th.equal(a, b) for a, b in zip(disc_before, reward.discriminator.parameters()))
    assert reward.rewards(obs).shape == (len(obs),)


# ------------------------------------------------------------------ examples.train
def test_help_lists_gaifo_with_its_sections():
    from sb3_integration.methods import methods_help

    text = methods_help()
    assert "gaifo" in text and "[Sec. 5.1, App. A.2; with a schedule: App. C.1]" in text
    assert parse_method("gaifo-ads").section == "Sec. 5.1, App. A.2; with a schedule: App. C.1 + Sec. 4.2"
    assert parse_method("gaifo").config()["reward_scale"] == 1.0 and parse_method("ot").config()["reward_scale"] is None


@pytest.mark.slow
def test_examples_train_gaifo_on_metaworld_state(tmp_path):
    pytest.importorskip("metaworld")
    from examples.common import read_eval_csv
    from examples.train import main as train_main

    args = [
        "--task", "door-unlock-v3", "--method", "gaifo", "--obs", "state", "--frames", "400",
        "--eval-freq", "200", "--eval-episodes", "1", "--learning-starts", "100", "--num-demos", "2",
        "--batch-size", "32", "--hidden", "32,32", "--buffer-size", "2000", "--checkpoint-freq", "0",
        "--demo-dir", str(tmp_path / "demos"), "--logdir", str(tmp_path / "runs"), "--no-progress",
        "--torch-threads", "1",
    ]  # fmt: skip
    directory = train_main(args)
    rows = read_eval_csv(directory / "eval.csv")
    assert [r["frames"] for r in rows] == [200, 400]
    import json

    config = json.loads((directory / "config.json").read_text())
    assert config["method"]["reward"] == "gaifo" and config["method"]["wrapper_reward"] == "none"
    assert config["hyperparameters"]["replay_buffer_kwargs"]["reward_scale"] == 1.0
    state = json.loads((directory / "checkpoint" / "ads_state.json").read_text())
    steps = th.load(directory / "checkpoint" / "weights.pt", weights_only=True)["learner_reward"]["n_steps"]
    assert steps > 0 and state["reward_scale"]["value"] == 1.0
    # resume to 600 frames: the discriminator is restored and keeps training
    resumed = train_main([*args, "--frames", "600", "--resume"])
    assert th.load(resumed / "checkpoint" / "weights.pt", weights_only=True)["learner_reward"]["n_steps"] > steps
