"""SBX (the JAX port of SB3) as an ADS learner: n-step discounts honoured, runs saved and resumed as data."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

pytest.importorskip("sbx")

from sbx import TD3 as SbxTD3  # noqa: E402
from stable_baselines3 import TD3  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from ads_wrappers import ADSRewardWrapper  # noqa: E402
from ads_wrappers.envs.pointmass import PointMass, expert_demos  # noqa: E402
from sb3_integration import ADSCallback, ADSReplayBuffer, load_run, save_run  # noqa: E402
from sb3_integration.jax_weights import is_jax_model, jax_weights  # noqa: E402
from sb3_integration.persistence import CheckpointError, load_weights  # noqa: E402

pytestmark = pytest.mark.slow  # end-to-end: every test here runs training or simulators at length

DEMOS = expert_demos(2)


def _model(algo: type = SbxTD3, seed: int = 1):
    venv = DummyVecEnv([lambda: ADSRewardWrapper(PointMass(), DEMOS)])
    return algo(
        "MlpPolicy", venv, replay_buffer_class=ADSReplayBuffer, replay_buffer_kwargs={"n_steps": 3},
        learning_starts=60, batch_size=32, policy_kwargs={"net_arch": [16, 16]}, seed=seed,
    )  # fmt: skip


def _trained(steps: int = 200):
    model, callback = _model(), ADSCallback(recognizer_kwargs={"rule": "paper"})
    model.learn(steps, callback=callback)
    return model, callback


def test_sbx_td3_bootstraps_with_the_buffers_n_step_discounts():
    model, _ = _trained()
    assert is_jax_model(model) and not is_jax_model(_model(TD3))
    gamma = model.gamma
    assert model.replay_buffer.gamma == gamma < 0.99  # the callback scheduled it, on both
    seen = {}
    real_train = model._train
    model._train = lambda *args: seen.setdefault("data", args[2]) and real_train(*args)
    np.random.seed(0)
    model.train(gradient_steps=1, batch_size=64)
    np.random.seed(0)
    expected = model.replay_buffer.sample(64).discounts.numpy().ravel()
    np.testing.assert_array_equal(np.asarray(seen["data"].discounts), expected)
    # 3-step returns: gamma ** 3 inside an episode, less near its end; never the 1-step model.gamma alone
    assert np.all(np.isclose(expected, gamma**3) | np.isclose(expected, gamma**2) | np.isclose(expected, gamma))
    assert np.isclose(expected, gamma**3).any()


def test_save_run_round_trips_an_sbx_learner(tmp_path):
    model, callback = _trained()
    save_run(tmp_path, model, callback)
    saved = th.load(tmp_path / "weights.pt", weights_only=True)["jax"]
    assert any(k.startswith("qf_state/params/") for k in saved) and "key" in saved
    fresh, _ = load_run(tmp_path, _model(seed=7))
    mine, theirs = jax_weights(model), jax_weights(fresh)
    assert mine.keys() == theirs.keys()
    for name in mine:
        assert th.equal(mine[name], theirs[name]), name
    assert fresh.num_timesteps == model.num_timesteps and fresh.gamma == model.gamma
    fresh.set_logger(model.logger)  # a loaded model has none until it learns
    for m in (model, fresh):  # the same batch, key and optimiser moments: the same update, bit for bit
        np.random.seed(3)
        m.train(gradient_steps=2, batch_size=32)
    after, after_fresh = jax_weights(model), jax_weights(fresh)
    for name in after:
        assert th.equal(after[name], after_fresh[name]), name


def test_sbx_and_torch_weights_do_not_load_into_each_other(tmp_path):
    model, callback = _trained(80)
    save_run(tmp_path / "jax", model, callback)
    with pytest.raises(CheckpointError, match="library 'sbx'.*has 'torch'"):
        load_run(tmp_path / "jax", _model(TD3))
    torch_model, torch_callback = _model(TD3), ADSCallback(recognizer_kwargs={"rule": "paper"})
    torch_model.learn(80, callback=torch_callback)
    save_run(tmp_path / "torch", torch_model, torch_callback)
    with pytest.raises(CheckpointError, match="library 'torch'.*has 'sbx'"):
        load_run(tmp_path / "torch", _model())
    with pytest.raises(CheckpointError, match="does not fit"):  # the weights alone (to act with a saved policy)
        load_weights(tmp_path / "torch", _model())


def test_sbx_sac_round_trips_with_its_exploration_keys_and_a_bad_save_leaves_the_model_as_it_was(tmp_path):
    from sbx import SAC as SbxSAC

    model, callback = _model(SbxSAC), ADSCallback(recognizer_kwargs={"rule": "paper"})
    model.learn(120, callback=callback)
    save_run(tmp_path, model, callback)
    saved = th.load(tmp_path / "weights.pt", weights_only=True)["jax"]
    assert {"policy/key", "policy/noise_key"} <= set(saved) and any(k.startswith("ent_coef_state/") for k in saved)
    fresh, _ = load_run(tmp_path, _model(SbxSAC, seed=9))  # its steps still Python ints: they take the saved dtype
    mine, theirs = jax_weights(model), jax_weights(fresh)
    assert mine.keys() == theirs.keys() and all(th.equal(mine[k], theirs[k]) for k in mine)
    wrong = _model(SbxSAC, seed=9)
    wrong_before = jax_weights(wrong)
    bad = dict(saved)
    bad["qf_state/params/params/VmapContinuousCritic_0/Dense_0/kernel"] = th.zeros(3)
    from sb3_integration.jax_weights import JaxWeightsError, load_jax_weights

    with pytest.raises(JaxWeightsError, match="VmapContinuousCritic_0/Dense_0/kernel"):
        load_jax_weights(wrong, bad)
    after = jax_weights(wrong)
    assert all(th.equal(after[k], wrong_before[k]) for k in after)  # all or nothing
