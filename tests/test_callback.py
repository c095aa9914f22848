"""ADSCallback with SB3 / sb3-contrib algorithms, against the fake ADS env and fake recognizer."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
from torch.nn import functional as F

from ads_wrappers import ADSRewardWrapper
from ads_wrappers.contract import MissingADSInfoError
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.callback import ADSCallback
from sb3_integration.td3_update import LeanTD3
from tests.envs import PointReach, expert_demos
from tests.test_buffers import FakeADSEnv, FakeRecognizer, dummy, reference

sb3_contrib = pytest.importorskip("sb3_contrib")


class Capture(KVWriter):
    """Logger output format that keeps every dumped row."""

    def __init__(self):
        self.rows: list[tuple[int, dict]] = []

    def write(self, key_values, key_excluded, step=0):
        self.rows.append((step, dict(key_values)))

    def close(self):
        pass

    def series(self, key):
        return [(step, row[key]) for step, row in self.rows if key in row]

    def last(self, key="ads/gamma"):
        """The last dumped row that holds ``key`` (a VecEnv step ending 2 episodes dumps twice)."""
        return [row for _, row in self.rows if key in row][-1]


def make_model(algo=TD3, env=None, n_steps=3, capture=None, **kw):
    env = env if env is not None else dummy(horizons=(10, 7))
    kwargs = dict(
        buffer_size=2000,
        learning_starts=0,
        batch_size=32,
        replay_buffer_class=ADSReplayBuffer,
        replay_buffer_kwargs=dict(n_steps=n_steps),
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
        device="cpu",
    )
    kwargs.update(kw)
    model = algo("MlpPolicy", env, **kwargs)
    if capture is not None:
        model.set_logger(Logger(folder=None, output_formats=[capture]))
    return model


@pytest.mark.parametrize("algo", [TD3, LeanTD3, DDPG])
def test_next_target_uses_the_new_gamma(algo, monkeypatch):
    """Recompute the critic target TD3/DDPG (and LeanTD3) actually regress on, at every gradient step."""
    extra = dict(target_policy_noise=0.0) if algo is not DDPG else {}
    model = make_model(algo, n_steps=3, **extra)
    rec = FakeRecognizer(k=2, horizon=40)
    cb = ADSCallback(rec)
    buf = model.replay_buffer
    last = {}
    orig_sample = buf.sample

    def sample(batch_size, env=None):
        last["batch"] = orig_sample(batch_size, env)
        return last["batch"]

    monkeypatch.setattr(buf, "sample", sample)
    seen = {"gammas": [], "checks": 0}
    orig_mse = F.mse_loss

    def mse(current, target, *args, **kwargs):
        batch = last.get("batch")
        if batch is not None and target.shape == (32, 1) and not target.requires_grad:
            with th.no_grad():
                nxt = batch.next_observations
                next_q = th.cat(model.critic_target(nxt, model.actor_target(nxt).clamp(-1, 1)), dim=1)
                next_q = next_q.min(dim=1, keepdim=True).values.numpy()[:, 0]
            gamma = rec.gamma  # the recognizer's current value, not an attribute we set
            ref = reference(batch.observations.numpy(), 3, gamma, buf.reward_scale)
            expected = ref[:, 0] + (1 - ref[:, 2]) * ref[:, 1] * next_q
            np.testing.assert_allclose(target.numpy()[:, 0], expected, rtol=1e-4, atol=1e-4)
            seen["gammas"].append(gamma)
            seen["checks"] += 1
        return orig_mse(current, target, *args, **kwargs)

    monkeypatch.setattr(F, "mse_loss", mse)
    model.learn(90, callback=cb)
    assert seen["checks"] > 60
    assert len(set(seen["gammas"])) >= 10  # gamma changed many times during training
    assert model.gamma == buf.gamma == rec.gamma == cb.gamma


@pytest.mark.parametrize("algo_name", ["SAC", "TD3", "DDPG", "TQC", "CrossQ"], ids=lambda a: a)
def test_algorithms_train_with_live_gamma(algo_name):
    algo = {"SAC": SAC, "TD3": TD3, "DDPG": DDPG, "TQC": sb3_contrib.TQC, "CrossQ": sb3_contrib.CrossQ}[algo_name]
    cap = Capture()
    policy_kwargs = dict(net_arch=[16])
    if algo_name == "TQC":
        policy_kwargs.update(n_critics=2, n_quantiles=5)
    model = make_model(
        algo, env=dummy(n_envs=2, horizons=(12, 9)), capture=cap, train_freq=2, policy_kwargs=policy_kwargs
    )
    rec = FakeRecognizer(k=3, horizon=30)
    cb = ADSCallback(rec)
    model.learn(240, callback=cb, log_interval=1)
    assert rec.k > 3 and model._n_updates > 50
    assert model.gamma == model.replay_buffer.gamma == pytest.approx(0.2 ** (1 / rec.k))
    gammas = [g for _, g in cap.series("ads/gamma")]
    ks = [k for _, k in cap.series("ads/progress_k")]
    assert gammas == sorted(gammas) and gammas[-1] > gammas[0]
    assert ks == sorted(ks) and ks[-1] == rec.k
    assert cap.series("ads/reward_scale")[-1][1] == 10 / sum(range(1, 13))  # the first episodes (T = 12)
    assert "ads/match_score" in cap.last() and "ads/ref_score" in cap.last()


def test_recognizer_built_from_env_and_logged_stats():
    cap = Capture()
    env = dummy(n_envs=2, horizons=(8,), success_from=4)
    model = make_model(TD3, env=env, capture=cap)
    cb = ADSCallback(recognizer_kwargs=dict(k=4, step=2, rule="paper"))
    model.learn(80, callback=cb, log_interval=1)
    assert isinstance(cb.recognizer, FakeRecognizer) and cb.recognizer.k == 4 + 2 * 10  # 40 VecEnv steps x 2 envs / 8
    assert cb.recognizer.calls == [2] * 5  # two envs end together: one update with both episodes
    row = cap.last()
    assert row["ads/env_success_rate"] == 1.0  # success flag on for 5 > 3 steps
    assert row["ads/proxy_reward_mean"] == pytest.approx(10.0)  # every episode is like the one that fit the scale
    assert row["ads/env_reward_mean"] == pytest.approx(sum(range(1, 9)) / 10.0)
    assert row["rollout/ep_env_rew_mean"] == row["ads/env_reward_mean"] and row["rollout/ep_success_rate"] == 1.0


def test_success_needs_more_than_three_steps():
    cap = Capture()
    model = make_model(TD3, env=dummy(horizons=(8,), success_from=6), capture=cap)  # on for 3 steps
    model.learn(40, callback=ADSCallback(FakeRecognizer()), log_interval=1)
    assert cap.last()["ads/env_success_rate"] == 0.0


def test_one_reward_scale_held_by_the_buffer():
    envs = [FakeADSEnv(horizons=(5,), tag=0), FakeADSEnv(horizons=(9,))]
    venv = DummyVecEnv([lambda e=e: e for e in envs])
    model = make_model(TD3, env=venv)
    cb = ADSCallback(FakeRecognizer())
    model.learn(30, callback=cb)
    buf = model.replay_buffer
    assert buf.reward_scale == cb.reward_scale == 10 / 15  # env 0's first episode (1 + ... + 5) fixed it
    assert not any(hasattr(e, "reward_scale") for e in envs)  # nothing was sent to the envs
    ready = buf.ready_mask()
    obs_t = buf.observations[: buf.size()][..., 0]
    np.testing.assert_allclose(buf.rewards[: buf.size()][ready], (10 / 15) * (obs_t[ready] + 1), rtol=1e-6)


@pytest.mark.parametrize("train_freq", [1, (1, "episode"), (3, "step")])
def test_no_gradient_step_before_first_episode(train_freq):
    model = make_model(TD3, env=dummy(horizons=(20,)), learning_starts=0, train_freq=train_freq)
    updates = []

    class Probe(ADSCallback):
        def _on_step(self):
            updates.append((self.num_timesteps, self.model._n_updates))
            return super()._on_step()

    model.learn(45, callback=Probe(FakeRecognizer()))
    before = [u for t, u in updates if t <= 20]
    assert max(before) == 0  # nothing sampled while only pending transitions existed
    assert model._n_updates >= 2
    assert model.gradient_steps == 1  # restored


def test_fixed_gamma_still_tracks_progress():
    cap = Capture()
    model = make_model(TD3, capture=cap)
    rec = FakeRecognizer(k=2)
    model.learn(60, callback=ADSCallback(rec, fixed_gamma=0.99), log_interval=1)
    assert rec.k > 2 and model.gamma == model.replay_buffer.gamma == 0.99
    assert {g for _, g in cap.series("ads/gamma")} == {0.99}
    assert cap.series("ads/progress_k")[-1][1] == rec.k


def test_eval_mode_updates_from_eval_episodes():
    cap = Capture()
    model = make_model(TD3, env=dummy(horizons=(10,)), capture=cap)
    eval_env = FakeADSEnv(horizons=(6,), success_from=2, tag=9)
    rec = FakeRecognizer(k=2)
    cb = ADSCallback(rec, update_mode="eval", eval_env=eval_env, eval_freq=25, n_eval_episodes=3)
    model.learn(100, callback=cb, log_interval=1)
    assert cb.evaluation.n_evals == 4 and rec.calls == [3, 3, 3, 3] and cb.evaluation.next_eval_step == 125
    assert model.gamma == pytest.approx(0.2 ** (1 / 14))
    assert cb.evaluation.last_eval["env_success_rate"] == 1.0
    assert cb.evaluation.last_eval["env_reward_mean"] == pytest.approx(sum(range(1, 7)) / 10.0)
    assert cap.series("ads/env_success_rate")[-1][1] == 1.0
    assert cb.evaluation.last_eval["proxy_reward_mean"] == pytest.approx(21 * 10 / 55)  # the training episode's scale
    assert eval_env.consumers == {"ADSCallback"}


def test_eval_mode_with_vec_eval_env_counts_episodes():
    model = make_model(TD3, env=dummy(horizons=(5,)))
    rec = FakeRecognizer(k=2)
    eval_env = dummy(n_envs=2, horizons=(4, 6))
    cb = ADSCallback(rec, update_mode="eval", eval_env=eval_env, eval_freq=20, n_eval_episodes=5)
    model.learn(20, callback=cb)
    assert rec.calls == [5]


def test_subproc_training_env():
    venv = SubprocVecEnv(
        [lambda i=i: FakeADSEnv(horizons=(6 + i,), tag=i) for i in range(2)],
        start_method="fork",
    )
    try:
        model = make_model(TD3, env=venv)
        cb = ADSCallback(recognizer_kwargs=dict(k=2, rule="paper"))
        model.learn(40, callback=cb)
        assert cb.recognizer.k > 2 and model.replay_buffer.reward_scale == 10 / 21  # env 0's first episode
        assert venv.get_attr("consumers") == [{"ADSCallback"}] * 2
    finally:
        venv.close()


def test_n_steps_taken_from_algorithm_when_buffer_not_told():
    env = dummy(horizons=(9,))
    with pytest.warns(UserWarning, match="n_steps"):
        model = TD3("MlpPolicy", env, n_steps=5, replay_buffer_class=ADSReplayBuffer, learning_starts=0)
    model.learn(12, callback=ADSCallback(FakeRecognizer()))
    assert model.replay_buffer.n_steps == 5
    with pytest.warns(UserWarning):
        model = TD3(
            "MlpPolicy",
            env,
            n_steps=5,
            replay_buffer_class=ADSReplayBuffer,
            replay_buffer_kwargs=dict(n_steps=2),
        )
    with pytest.raises(ValueError, match="n_steps conflict"):
        model.learn(5, callback=ADSCallback(FakeRecognizer()))


def test_clear_errors():
    with pytest.raises(TypeError, match="on-policy"):
        PPO("MlpPolicy", dummy(), n_steps=16, batch_size=16).learn(16, callback=ADSCallback(FakeRecognizer()))
    with pytest.raises(TypeError, match="on-policy"):
        A2C("MlpPolicy", dummy()).learn(16, callback=ADSCallback(FakeRecognizer()))
    with pytest.raises(TypeError, match="replay_buffer_class=ADSReplayBuffer"):
        TD3("MlpPolicy", dummy()).learn(5, callback=ADSCallback(FakeRecognizer()))
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        ADSCallback(fixed_gamma=1.0)
    with pytest.raises(ValueError, match="eval_env"):
        ADSCallback(update_mode="eval")
    bad = FakeRecognizer(k=2, alpha=1.0)  # gamma = 1
    with pytest.raises(ValueError, match="invalid discount"):
        make_model().learn(5, callback=ADSCallback(bad))


def test_missing_wrapper_is_reported():
    import gymnasium as gym

    env = DummyVecEnv([lambda: gym.wrappers.TimeLimit(gym.make("Pendulum-v1").unwrapped, 5)])
    model = make_model(TD3, env=env)
    with pytest.raises(MissingADSInfoError, match="ADSRewardWrapper"):
        model.learn(10, callback=ADSCallback(FakeRecognizer()))
    with pytest.raises(AttributeError, match="ADSRewardWrapper"):
        make_model(TD3, env=env).learn(10, callback=ADSCallback(recognizer_kwargs=dict(rule="paper")))


def test_single_gym_env_is_auto_wrapped_by_sb3():
    env = FakeADSEnv(horizons=(6,))
    model = make_model(TD3, env=env)  # SB3 adds Monitor and DummyVecEnv around the ADS env
    cb = ADSCallback(recognizer_kwargs=dict(rule="paper"))  # make_recognizer, register_consumer: through Monitor
    model.learn(20, callback=cb)
    assert isinstance(cb.recognizer, FakeRecognizer) and env.consumers == {"ADSCallback"}


def test_reward_normalisation_is_refused():
    from stable_baselines3.common.vec_env import VecNormalize

    model = make_model(TD3, env=VecNormalize(dummy(), norm_obs=False, norm_reward=True))
    with pytest.raises(ValueError, match="norm_reward=False"):
        model.learn(5, callback=ADSCallback(FakeRecognizer()))
    model = make_model(TD3, env=VecNormalize(dummy(), norm_obs=True, norm_reward=False))
    model.learn(12, callback=ADSCallback(FakeRecognizer()))


def test_update_mode_follows_the_rule():
    eval_env = FakeADSEnv()
    assert ADSCallback(recognizer_kwargs=dict(rule="paper")).update_mode == "episodes"
    assert ADSCallback(eval_env=eval_env).update_mode == "eval"  # the default rule is the reference one
    assert ADSCallback(FakeRecognizer()).update_mode == "episodes"  # a recognizer without a rule
    with pytest.raises(ValueError, match=r"derived from rule='reference'.*eval_env.*rule='paper'"):
        ADSCallback()
    rec = FakeRecognizer()
    rec.rule_name = "reference"
    with pytest.raises(ValueError, match="eval_env"):
        ADSCallback(rec)
    with pytest.warns(UserWarning, match="designed for update_mode='eval'"):
        assert ADSCallback(update_mode="episodes").update_mode == "episodes"
    with pytest.warns(UserWarning, match="designed for update_mode='episodes'"):
        ADSCallback(update_mode="eval", eval_env=eval_env, recognizer_kwargs=dict(rule="paper"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ADSCallback(update_mode="eval", eval_env=eval_env)  # the examples' call: a matching pair
        ADSCallback(FakeRecognizer(), update_mode="eval", eval_env=eval_env)


@pytest.fixture(scope="module")
def point_demos():
    return expert_demos(PointReach(horizon=10), n=3)


@pytest.mark.parametrize("monitor_outside", [True, False], ids=["Monitor(ADS(env))", "ADS(Monitor(env))"])
def test_ep_rew_mean_is_the_proxy_return(point_demos, monitor_outside):
    def make():
        if monitor_outside:
            return Monitor(ADSRewardWrapper(PointReach(horizon=10), point_demos))
        return ADSRewardWrapper(Monitor(PointReach(horizon=10)), point_demos)

    cap = Capture()
    model = make_model(TD3, env=DummyVecEnv([make]), capture=cap)
    cb = ADSCallback(recognizer_kwargs=dict(rule="paper"))
    model.learn(40, callback=cb, log_interval=1)
    rows = [row for _, row in cap.rows if "rollout/ep_rew_mean" in row]
    assert len(rows) == 4
    for row in rows:
        assert row["rollout/ep_rew_mean"] == pytest.approx(row["ads/proxy_reward_mean"], rel=1e-6)
        assert row["rollout/ep_rew_mean"] < 0  # OT rewards are negative: not the placeholder 0
        assert row["rollout/ep_env_rew_mean"] == pytest.approx(row["ads/env_reward_mean"])
        assert row["rollout/ep_env_rew_mean"] != pytest.approx(row["rollout/ep_rew_mean"])
        assert 0.0 <= row["rollout/ep_success_rate"] <= 1.0
    assert rows[0]["rollout/ep_rew_mean"] == pytest.approx(-10.0, rel=1e-5)  # the episode that fit the scale


def test_td3_without_the_ads_pieces_warns(point_demos):
    env = ADSRewardWrapper(PointReach(horizon=5), point_demos)
    with pytest.warns(UserWarning, match="no consumer.*ADSReplayBuffer.*ADSCallback"):
        TD3("MlpPolicy", env, learning_starts=0, policy_kwargs=dict(net_arch=[8]), seed=0).learn(12)


def test_td3_with_the_ads_pieces_is_silent(point_demos):
    envs = DummyVecEnv([lambda: ADSRewardWrapper(PointReach(horizon=5), point_demos)] * 2)
    eval_env = ADSRewardWrapper(PointReach(horizon=5), point_demos)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*no consumer.*")
        model = make_model(TD3, env=envs)
        model.learn(20, callback=ADSCallback(eval_env=eval_env, eval_freq=10, n_eval_episodes=1))
    assert envs.get_attr("consumers") == [{"ADSCallback"}] * 2 and eval_env.consumers == {"ADSCallback"}


def test_subproc_wrappers_are_claimed(point_demos):
    venv = SubprocVecEnv(
        [lambda: ADSRewardWrapper(PointReach(horizon=5), point_demos, on_unclaimed="raise")] * 2,
        start_method="fork",
    )
    try:
        model = make_model(TD3, env=venv)
        cb = ADSCallback(recognizer_kwargs=dict(rule="paper"))
        model.learn(20, callback=cb)  # an unclaimed wrapper would raise in its worker
        assert cb.n_train_episodes == 4 and venv.get_attr("consumers") == [{"ADSCallback"}] * 2
    finally:
        venv.close()


def test_evaluation_uses_the_same_episode_bookkeeping(monkeypatch):
    from sb3_integration import evaluation as callback_module

    calls = []
    real = callback_module.evaluate_policy

    def spy(*args, **kwargs):
        calls.append(kwargs["deterministic"])
        return real(*args, **kwargs)

    monkeypatch.setattr(callback_module, "evaluate_policy", spy)
    model = make_model(TD3, env=dummy(horizons=(10,)))
    eval_env = FakeADSEnv(horizons=(6,), success_from=4)  # flag on for exactly 3 steps: not a success
    cb = ADSCallback(FakeRecognizer(), update_mode="eval", eval_env=eval_env, eval_freq=20, n_eval_episodes=2)
    model.learn(20, callback=cb)
    assert calls == [True] and cb.evaluation.last_eval["env_success_rate"] == 0.0


# --------------------------------------------------------------------------------------------- schedules
def _pointmass_venv(vec_cls=DummyVecEnv, n_envs=1):
    from ads_wrappers.envs.pointmass import PointMass, expert_demos

    demos = expert_demos(3)
    return vec_cls([lambda: ADSRewardWrapper(PointMass(), demos)] * n_envs), ADSRewardWrapper(PointMass(), demos)


@pytest.mark.slow
def test_truncating_schedule_logs_horizon_and_reaches_subproc_workers():
    from ads_wrappers.schedules import LinearTruncation

    venv, eval_env = _pointmass_venv(SubprocVecEnv, n_envs=2)
    cap = Capture()
    model = make_model(TD3, env=venv, capture=cap)
    cb = ADSCallback(eval_env=eval_env, eval_freq=40, n_eval_episodes=1, schedule=LinearTruncation(frames=100))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        model.learn(60, callback=cb, log_interval=1)
    try:
        assert cb.discount.demo_horizon == 25 and 1 <= cb.discount.horizon < 25  # 60 steps of 100: ceil(25 * 0.6)
        assert cb.discount.horizon == math.ceil(25 * model.num_timesteps / 100)
        assert venv.get_attr("horizon") == [cb.discount.horizon] * 2 and eval_env.horizon is None
        horizons = [h for _, h in cap.series("ads/horizon")]
        assert horizons and horizons == sorted(horizons) and all(1 <= h <= 25 for h in horizons)
        assert {g for _, g in cap.series("ads/gamma")} == {0.99}
        assert cb.k is not None and cap.series("ads/progress_k")  # k is still tracked
    finally:
        venv.close()


def test_untruncated_horizon_is_logged_as_T():
    venv, eval_env = _pointmass_venv()
    cap = Capture()
    model = make_model(TD3, env=venv, capture=cap)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        model.learn(30, callback=ADSCallback(eval_env=eval_env, eval_freq=20, n_eval_episodes=1), log_interval=1)
    assert {h for _, h in cap.series("ads/horizon")} == {25}


def test_truncating_schedule_without_the_wrapper_is_refused():
    from ads_wrappers.schedules import TieredTruncation

    model = make_model(TD3)
    with pytest.raises(ValueError, match="full horizon T.*ADSRewardWrapper"):
        model.learn(10, callback=ADSCallback(FakeRecognizer(), schedule=TieredTruncation(frames=10)))


def test_episodes_mode_evaluates_without_updating_from_evaluations():
    rec = FakeRecognizer(k=2, horizon=100)
    eval_env = FakeADSEnv(horizons=(6,), success_from=2, tag=9)
    cb = ADSCallback(rec, update_mode="episodes", eval_env=eval_env, eval_freq=20, n_eval_episodes=2)
    model = make_model(TD3)
    model.learn(60, callback=cb)
    assert cb.evaluation.n_evals == 3 and "env_success_rate" in cb.evaluation.last_eval
    assert sum(rec.calls) == cb.n_train_episodes  # only training episodes fed the recognizer


@pytest.mark.parametrize("bad", [1.5, 1.0, 0.0])
def test_a_model_gamma_outside_the_unit_interval_is_refused(bad):
    model = make_model(gamma=bad)
    assert model.replay_buffer.gamma == 0.99  # SB3 gives a custom buffer class no gamma
    with pytest.raises(ValueError, match=rf"ADSCallback: TD3\(gamma=\.\.\.\) must lie in the open interval.*got {bad}"):
        model.learn(4, callback=ADSCallback(FakeRecognizer(), fixed_gamma=0.9))
    with pytest.raises(ValueError, match="open interval"):
        ADSCallback(FakeRecognizer()).attach(model)


def test_the_callback_makes_the_buffer_gamma_the_models():
    model = make_model(gamma=0.9, replay_buffer_kwargs=dict(n_steps=3, gamma=0.5))
    callback = ADSCallback(FakeRecognizer(), fixed_gamma=0.95)
    model.learn(4, callback=callback)
    assert model.gamma == model.replay_buffer.gamma == callback.gamma == 0.95


def test_evaluations_report_demo_progress(point_demos, monkeypatch):
    """``demo_progress`` is k over max_k after the evaluation's update; ``prefix_fraction`` the mean of each
    evaluation episode's matched prefix over max_k; both logged; none for a recognizer without ``max_k``."""
    env = DummyVecEnv([lambda: ADSRewardWrapper(PointReach(horizon=10), point_demos)])
    eval_env = ADSRewardWrapper(PointReach(horizon=10), point_demos)
    cap = Capture()
    model = make_model(TD3, env=env, capture=cap)
    cb = ADSCallback(eval_env=eval_env, eval_freq=20, n_eval_episodes=2)
    seen = []
    original = type(cb).evaluate

    def evaluate(self, final=False):
        records = self.evaluation.run(self.model)
        monkeypatch.setattr(self.evaluation, "run", lambda model, wrappers=(): records)  # the same episodes again
        seen[:] = [self.recognizer.matched_prefix(r.costs) for r in records]
        return original(self, final)

    monkeypatch.setattr(type(cb), "evaluate", evaluate)
    model.learn(40, callback=cb, log_interval=1)
    rec, last = cb.recognizer, cb.evaluation.last_eval
    assert last["demo_progress"] == pytest.approx(rec.k / rec.max_k)
    assert last["prefix_fraction"] == pytest.approx(np.mean(seen) / rec.max_k) and len(seen) == 2
    assert cap.series("ads/demo_progress")[-1][1] == pytest.approx(rec.k / rec.max_k)
    monkeypatch.undo()
    eval_env = FakeADSEnv(horizons=(6,), success_from=2, tag=9)
    fake = ADSCallback(FakeRecognizer(k=2), update_mode="eval", eval_env=eval_env, eval_freq=25, n_eval_episodes=1)
    make_model(TD3, env=dummy(horizons=(10,))).learn(30, callback=fake)
    assert "demo_progress" not in fake.evaluation.last_eval and "prefix_fraction" not in fake.evaluation.last_eval


@pytest.mark.parametrize("algo", [TD3, LeanTD3, SAC])
def test_model_gamma_is_a_mirror_the_update_never_reads(algo):
    """With an ADS buffer the update reads the batch's discounts (``buffer.gamma ** n``), not ``model.gamma``."""
    import copy

    model = make_model(algo)
    model.learn(60, callback=ADSCallback(FakeRecognizer(k=2), fixed_gamma=0.9))
    model.set_logger(Logger(folder=None, output_formats=[]))

    def after_update(gamma_model, gamma_buffer):
        twin = copy.deepcopy(model)
        twin.gamma, twin.replay_buffer.gamma = gamma_model, gamma_buffer
        np.random.seed(5)
        th.manual_seed(5)
        twin.train(gradient_steps=2, batch_size=16)
        return [p.detach().clone() for p in twin.policy.parameters()]

    base = after_update(0.9, 0.9)
    assert all(th.equal(a, b) for a, b in zip(base, after_update(0.3, 0.9), strict=True))  # model.gamma: no effect
    assert not all(th.equal(a, b) for a, b in zip(base, after_update(0.9, 0.3), strict=True))  # buffer.gamma: used
