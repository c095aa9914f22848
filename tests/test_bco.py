"""BCO(alpha) (sb3_integration.bco): inverse model, cloning, the alpha schedule, PointMass, save/load, CLI.

All CPU, a few seconds each; the PointMass run is the slowest (~5 s).
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import DummyVecEnv

from ads_wrappers import ADSRewardWrapper
from ads_wrappers.envs.pointmass import PointMass, expert_demos
from sb3_integration.bco import BCO, BCOPolicy
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.callback import ADSCallback
from sb3_integration.methods import methods_help, parse_method

DEMOS = expert_demos(4)
SMALL = {"net_arch": [64, 64], "inverse_net_arch": [64, 64]}


class LinearSystem(gym.Env):
    """s' = A s + B a, with B of full column rank (so a = B^+ (s' - A s) is identifiable)."""

    def __init__(self, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.A = (0.9 * np.eye(4) + 0.05 * rng.standard_normal((4, 4))).astype(np.float32)
        self.B = rng.standard_normal((4, 2)).astype(np.float32)
        self.observation_space = spaces.Box(-10, 10, (4,), np.float32)
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)
        self.s = np.zeros(4, np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = self.np_random.uniform(-1, 1, 4).astype(np.float32)
        return self.s.copy(), {}

    def step(self, action):
        self.s = (self.A @ self.s + self.B @ np.clip(action, -1, 1)).astype(np.float32)
        return self.s.copy(), 0.0, False, False, {}


def _linear_data(env: LinearSystem, n: int, seed: int):
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
    a = rng.uniform(-0.9, 0.9, (n, 2)).astype(np.float32)
    return s, a, (s @ env.A.T + a @ env.B.T).astype(np.float32)


def test_inverse_model_recovers_the_actions_of_a_linear_system():
    env = LinearSystem()
    model = BCO(BCOPolicy, env, seed=0, device="cpu", learning_rate=1e-3, batch_size=64, policy_kwargs=SMALL)
    s, a, s_next = _linear_data(env, 4000, seed=1)
    before = model.policy.infer_actions(*map(_t, (s[:500], s_next[:500]))).detach().numpy()
    model.fit_inverse_model(s, a, s_next, epochs=30)
    s, a, s_next = _linear_data(env, 500, seed=2)  # unseen pairs
    inferred = model.policy.infer_actions(_t(s), _t(s_next)).detach().numpy()
    assert np.abs(before - a).mean() > 0.3  # untrained: far off
    assert np.abs(inferred - a).mean() < 0.05
    assert np.corrcoef(inferred[:, 0], a[:, 0])[0, 1] > 0.99


def _t(x):
    import torch as th

    return th.as_tensor(x)


def test_bc_policy_fits_given_pairs_and_predict_unscales_the_actions():
    env = LinearSystem()
    env.action_space = spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))
    model = BCO(BCOPolicy, env, seed=0, device="cpu", learning_rate=1e-3, batch_size=64, policy_kwargs=SMALL)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (2000, 4)).astype(np.float32)
    w = rng.standard_normal((4, 2)).astype(np.float32)
    scaled = np.tanh(obs @ w).astype(np.float32) * 0.9
    model.fit_policy(obs, scaled, epochs=40)
    pred, _ = model.predict(obs[:300], deterministic=True)
    want = model.policy.unscale_action(scaled[:300])  # predict returns actions in the env's bounds
    assert np.abs(pred - want).mean() < 0.05 * (env.action_space.high - env.action_space.low).mean()
    assert env.action_space.contains(pred[0])


class _Recorder:
    """Wraps fit_inverse_model: (num_timesteps, data size) at every update."""

    def __init__(self, model: BCO):
        self.calls: list[tuple[int, int]] = []
        fit = model.fit_inverse_model

        def wrapped(obs, actions, next_obs, epochs):
            self.calls.append((int(model.num_timesteps), len(obs)))
            return fit(obs, actions, next_obs, epochs)

        model.fit_inverse_model = wrapped


@pytest.mark.parametrize(
    ("i_pre", "alpha", "steps", "expected"),
    [
        (100, 0.25, 200, [100, 125, 150, 175, 200]),
        (50, 1.0, 120, [50, 100]),  # the budget ends between update points
        (60, 0.0, 200, [60]),  # plain BCO: one update, then the policy is only run
    ],
)
def test_alpha_schedule_updates_and_data_sizes(i_pre, alpha, steps, expected):
    model = BCO("MlpPolicy", PointMass(), demos=DEMOS, pre_demo_steps=i_pre, alpha=alpha, inverse_epochs=1,
                policy_epochs=1, seed=0, device="cpu", policy_kwargs=SMALL)  # fmt: skip
    recorder = _Recorder(model)
    model.learn(steps)
    assert recorder.calls == [(n, n) for n in expected]
    assert model.n_bco_updates == len(expected) and model.num_timesteps == steps
    assert model.last_update_sizes == {"agent_transitions": expected[-1], "demo_pairs": 4 * 25}


def test_random_actions_until_the_first_update(monkeypatch):
    model = BCO("MlpPolicy", PointMass(), demos=DEMOS, pre_demo_steps=30, alpha=1.0, inverse_epochs=1,
                policy_epochs=1, seed=0, device="cpu", policy_kwargs=SMALL)  # fmt: skip
    policy_steps = []
    predict = model.predict

    def spy(*args, **kwargs):
        policy_steps.append(model.num_timesteps)
        return predict(*args, **kwargs)

    monkeypatch.setattr(model, "predict", spy)
    model.learn(60)
    assert policy_steps == list(range(30, 60))


def _ads_setup(i_pre: int, alpha: float, eval_freq: int = 1000, **kwargs):
    venv = DummyVecEnv([lambda: ADSRewardWrapper(PointMass(), DEMOS)])
    eval_env = ADSRewardWrapper(PointMass(), DEMOS)
    model = BCO("MlpPolicy", venv, demos=DEMOS, pre_demo_steps=i_pre, alpha=alpha, seed=0, device="cpu",
                replay_buffer_class=ADSReplayBuffer, replay_buffer_kwargs={"n_steps": 1}, **kwargs)  # fmt: skip
    callback = ADSCallback(eval_env=eval_env, eval_freq=eval_freq, n_eval_episodes=5, fixed_gamma=0.99)
    return model, callback


def test_updates_before_the_first_episode_ends_with_the_ads_callback():
    # I_pre = 10 < the 25-step episode: the callback skips SB3's train() (nothing relabelled yet);
    # the update then runs at the start of the next rollout, on the same 10 transitions.
    model, callback = _ads_setup(10, 1.0, inverse_epochs=1, policy_epochs=1, policy_kwargs=SMALL)
    recorder = _Recorder(model)
    model.learn(40, callback=callback)
    assert recorder.calls == [(10, 10), (20, 20), (30, 30), (40, 40)]
    assert model.gamma == 0.99 and callback.k is not None


class _EvalLog(BaseCallback):
    def __init__(self, ads: ADSCallback):
        super().__init__()
        self.ads, self.rows = ads, []

    def _on_step(self) -> bool:
        if self.ads.evaluation.n_evals > len(self.rows):
            self.rows.append(dict(self.ads.evaluation.last_eval))
        return True


def test_bco_alpha_on_pointmass_improves_over_the_random_policy():
    model, callback = _ads_setup(500, 0.5, eval_freq=500, inverse_epochs=10, policy_epochs=50,
                                 learning_rate=1e-3, batch_size=64, policy_kwargs=SMALL)  # fmt: skip
    log = _EvalLog(callback)
    model.learn(1500, callback=CallbackList([callback, log]))
    assert model.n_bco_updates == 5  # at 500, 750, 1000, 1250, 1500
    random_eval, *_, last = log.rows  # the evaluation at step 500 runs before the first update
    assert len(log.rows) == 3
    # env reward = -distance to the goal per step: the cloned policy ends much closer
    assert last["env_reward_mean"] > 0.5 * random_eval["env_reward_mean"]
    assert last["env_reward_mean"] > -12.0 > random_eval["env_reward_mean"]


def test_save_load_round_trip(tmp_path):
    model = BCO("MlpPolicy", PointMass(), demos=DEMOS, pre_demo_steps=50, alpha=0.5, inverse_epochs=2,
                policy_epochs=2, seed=0, device="cpu", policy_kwargs=SMALL)  # fmt: skip
    model.learn(100)
    model.save(tmp_path / "bco.zip")
    loaded = BCO.load(tmp_path / "bco.zip", env=PointMass(), device="cpu")
    obs = np.random.default_rng(0).uniform(-1, 1, (20, 2)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    pairs = (_t(obs), _t(obs[::-1].copy()))
    np.testing.assert_array_equal(
        loaded.policy.infer_actions(*pairs).detach().numpy(), model.policy.infer_actions(*pairs).detach().numpy()
    )
    assert (loaded.n_bco_updates, loaded.pre_demo_steps, loaded.alpha_steps) == (3, 50, 25)
    assert loaded.policy.net_arch == [64, 64] and loaded.n_demo_pairs == 0  # demos are not saved
    with pytest.raises(ValueError, match="set_demos"):
        loaded.infer_demo_actions()
    loaded.set_demos(DEMOS)
    loaded.learn(25, reset_num_timesteps=False)  # continues the schedule: the next update at 125
    assert loaded.n_bco_updates == 4 and loaded.num_timesteps == 125


def test_set_demos_checks_shapes():
    model = BCO("MlpPolicy", PointMass(), seed=0, device="cpu", policy_kwargs=SMALL)
    with pytest.raises(ValueError, match="expected"):
        model.set_demos([np.zeros((10, 3), np.float32)])
    with pytest.raises(ValueError, match="at least one"):
        model.set_demos([])


def test_registry_entry():
    method = parse_method("bco")
    assert method.learner == "bco" and method.section == "Sec. 5.1, App. A.2"
    assert method.fixed_gamma == 0.99 and method.update_mode == "eval" and method.config()["learner"] == "bco"
    assert "learner" not in parse_method("ot-ads").config()  # other methods' config.json unchanged
    assert "bco" in methods_help() and "Sec. 5.1, App. A.2" in methods_help()


@pytest.mark.slow
def test_train_cli_smoke(tmp_path):
    pytest.importorskip("metaworld")
    from examples.common import read_eval_csv
    from examples.run_setup import algo
    from examples.run_spec import resolve_args
    from examples.train import build_parser, main

    argv = ["--task", "door-unlock-v3", "--method", "bco", "--obs", "state", "--frames", "600", "--eval-freq", "200",
            "--eval-episodes", "1", "--num-demos", "2", "--learning-starts", "200", "--demo-dir",
            str(tmp_path / "demos"), "--logdir", str(tmp_path / "runs"), "--no-progress"]  # fmt: skip
    assert algo(resolve_args(build_parser().parse_args(argv)))[0] is BCO
    directory = main(argv)
    rows = read_eval_csv(directory / "eval.csv")
    assert [r["frames"] for r in rows] == [200, 400, 600]
    assert all(r["gamma"] == 0.99 and r["k"] >= 1 for r in rows)
    config = json.loads((directory / "config.json").read_text())
    assert config["algo"] == "BCO" and config["method"]["learner"] == "bco"
    assert config["hyperparameters"]["pre_demo_steps"] == 100  # 200 frames / action repeat 2
    assert (directory / "checkpoint" / "model.zip").is_file()
    model = BCO.load(directory / "checkpoint" / "model.zip", device="cpu")
    assert model.n_bco_updates == 5  # at 100, 150, 200, 250, 300 agent steps


class TinyImages(gym.Env):
    """uint8 (3, 32, 32) frames whose brightness is the 1-D position (tests the DrQEncoder path)."""

    observation_space = spaces.Box(0, 255, (3, 32, 32), np.uint8)
    action_space = spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = 0.0, 0
        return self._obs(), {}

    def _obs(self):
        return np.full((3, 32, 32), int(127 + 100 * self.x), np.uint8)

    def step(self, action):
        self.x = float(np.clip(self.x + 0.1 * float(action[0]), -1, 1))
        self.t += 1
        return self._obs(), 0.0, False, self.t >= 10, {}


def test_pixel_observations_use_the_drq_encoder():
    from sb3_integration.drq import DrQEncoder

    demo = np.stack([np.full((3, 32, 32), 127 + 10 * i, np.uint8) for i in range(11)])
    model = BCO("CnnPolicy", TinyImages(), demos=[demo], pre_demo_steps=20, alpha=0.5, inverse_epochs=1,
                policy_epochs=1, batch_size=16, seed=0, device="cpu", buffer_size=100)  # fmt: skip
    assert isinstance(model.policy.actor_features.encoder, DrQEncoder)
    assert isinstance(model.policy.inverse.features.encoder, DrQEncoder)
    model.learn(30)
    assert model.n_bco_updates == 2 and model.last_update_sizes == {"agent_transitions": 30, "demo_pairs": 10}
    action, _ = model.predict(demo[0])
    assert action.shape == (1,) and -1 <= action[0] <= 1


def test_schedule_counts_agent_steps_over_all_envs():
    venv = DummyVecEnv([PointMass, PointMass])
    model = BCO("MlpPolicy", venv, demos=DEMOS, pre_demo_steps=40, alpha=0.5, inverse_epochs=1, policy_epochs=1,
                seed=0, device="cpu", policy_kwargs=SMALL)  # fmt: skip
    recorder = _Recorder(model)
    model.learn(80)
    assert recorder.calls == [(40, 40), (60, 60), (80, 80)]
