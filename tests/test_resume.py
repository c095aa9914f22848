"""save_run / load_run: a resumed run continues with the same gamma, k, reward scale and targets."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv
from torch.nn import functional as F

from ads_wrappers import ADSRewardWrapper
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.callback import ADSCallback
from sb3_integration.persistence import (
    BUFFER_FILE,
    MANIFEST_FILE,
    MODEL_FILE,
    STATE_FILE,
    WEIGHTS_FILE,
    CheckpointError,
    load_run,
    save_run,
)
from sb3_integration.td3_update import LeanTD3
from tests.test_e2e_training import PointMass, expert_demos, make_td3


@pytest.fixture(scope="module")
def demos():
    return expert_demos()


def make_venv(demos, n_envs=2):
    return DummyVecEnv([lambda: ADSRewardWrapper(PointMass(), demos) for _ in range(n_envs)])


def next_updates(model, monkeypatch, seed=7, steps=2):
    """The critic targets and parameters of the next ``steps`` gradient steps, with fixed RNG."""
    targets = []
    orig = F.mse_loss

    def hook(current, target, *args, **kwargs):
        targets.append(target.detach().clone())
        return orig(current, target, *args, **kwargs)

    monkeypatch.setattr(F, "mse_loss", hook)
    model.set_logger(Logger(folder=None, output_formats=[]))
    np.random.seed(seed)
    th.manual_seed(seed)
    model.train(gradient_steps=steps, batch_size=model.batch_size)
    monkeypatch.setattr(F, "mse_loss", orig)
    return targets, [p.detach().clone() for p in model.policy.parameters()]


def test_resume_restores_gamma_k_scale_and_targets(tmp_path, demos, monkeypatch):
    model = make_td3(make_venv(demos), learning_starts=50)
    cb = ADSCallback(recognizer_kwargs=dict(rule="paper"))  # k starts at 1, +1 per passing episode
    model.learn(310, callback=cb)  # 155 steps per env: 6 episodes each + 5 pending transitions
    buf = model.replay_buffer
    assert buf.n_pending == 10 and cb.k > 1
    run = save_run(tmp_path / "run", model, cb)
    assert sorted(os.listdir(run)) == sorted([WEIGHTS_FILE, MODEL_FILE, BUFFER_FILE, STATE_FILE, MANIFEST_FILE])
    manifest = json.loads((run / MANIFEST_FILE).read_text())
    assert manifest["k"] == cb.k and manifest["gamma"] == cb.gamma
    assert manifest["reward_scale"] == buf.reward_scale and "wrapper_reward_scales" not in manifest

    fresh_env = make_venv(demos)
    assert not fresh_env.has_attr("reward_scale")  # the wrappers hold no scale
    model2, cb2 = load_run(run, make_td3(fresh_env, learning_starts=50))
    buf2 = model2.replay_buffer
    assert cb2.k == cb.k and cb2.gamma == cb.gamma
    assert model2.gamma == buf2.gamma == cb2.recognizer.gamma == model.gamma
    assert cb2.recognizer.state_dict() == cb.recognizer.state_dict()
    assert buf2.reward_scale == buf.reward_scale and buf2.scale.state_dict() == buf.scale.state_dict()
    assert fresh_env.get_attr("consumers") == [{"ADSCallback"}] * 2  # attach() registered the callback
    assert buf2.n_steps == buf.n_steps == 3 and model2.num_timesteps == model.num_timesteps
    np.testing.assert_array_equal(buf2.rewards, buf.rewards)
    np.testing.assert_array_equal(buf2.ready, buf.ready)
    assert buf2.n_orphaned_transitions == 10 and (buf2.episode_lengths == 0).all()

    # the next training targets and updates are identical to the uninterrupted run
    targets1, params1 = next_updates(model, monkeypatch)
    targets2, params2 = next_updates(model2, monkeypatch)
    assert len(targets1) == len(targets2) == 4  # 2 steps x 2 critics
    for a, b in zip(targets1, targets2, strict=True):
        assert th.equal(a, b)
    for a, b in zip(params1, params2, strict=True):
        assert th.equal(a, b)

    # and training goes on from there, without rebuilding the recognizer
    rec = cb2.recognizer
    model2.learn(100, callback=cb2, reset_num_timesteps=False)
    assert cb2.recognizer is rec and cb2.k >= cb.k and model2.num_timesteps == 410
    assert model2.replay_buffer.gamma == model2.gamma == rec.gamma


def test_resume_without_replay_buffer(tmp_path, demos):
    model = make_td3(make_venv(demos, 1), learning_starts=20, replay_buffer_kwargs=dict(reward_scale_target=3.0))
    cb = ADSCallback(recognizer_kwargs=dict(rule="paper"))
    model.learn(60, callback=cb)
    run = save_run(tmp_path / "run", model, cb)
    save_run(run, model, cb, save_replay_buffer=False)  # overwrite: the stale buffer is removed
    assert not (run / BUFFER_FILE).exists()
    model2, cb2 = load_run(run, make_td3(make_venv(demos, 1), learning_starts=20))
    buf2 = model2.replay_buffer
    # the scale (value and target) came from ads_state.json: the fresh buffer was built with target 10
    assert buf2.size() == 0 and buf2.reward_scale == model.replay_buffer.reward_scale is not None
    assert buf2.scale.target == 3.0
    assert buf2.gamma == model2.gamma == cb.gamma and cb2.k == cb.k
    updates = []

    class Probe(ADSCallback):
        def _on_step(self):
            updates.append((self.num_timesteps, self.model._n_updates))
            return super()._on_step()

    probe = Probe.from_state_dict(cb.state_dict())
    model3, _ = load_run(run, make_td3(make_venv(demos, 1), learning_starts=20))
    probe.attach(model3)
    n0 = model3._n_updates
    model3.learn(40, callback=probe, reset_num_timesteps=False)  # learning_starts long passed
    assert all(u == n0 for t, u in updates if t <= 60 + 25)  # no gradient step before an episode ends
    assert model3._n_updates > n0


def test_resume_eval_mode_counters(tmp_path, demos):
    model = make_td3(make_venv(demos, 1), learning_starts=20)
    cb = ADSCallback(
        update_mode="eval", eval_env=ADSRewardWrapper(PointMass(), demos), eval_freq=50, n_eval_episodes=2,
        eval_at_end=False,
    )  # fmt: skip
    model.learn(120, callback=cb)
    assert cb.evaluation.n_evals == 2 and cb.evaluation.next_eval_step == 150
    run = save_run(tmp_path / "run", model, cb)
    eval_env = ADSRewardWrapper(PointMass(), demos)
    model2, cb2 = load_run(run, make_td3(make_venv(demos, 1), learning_starts=20), eval_env=eval_env)
    assert cb2.update_mode == "eval" and cb2.evaluation.eval_freq == 50 and cb2.evaluation.n_eval_episodes == 2
    assert cb2.evaluation.next_eval_step == 150 and cb2.evaluation.n_evals == 2 and cb2.k == cb.k
    assert cb2.evaluation.last_eval == cb.evaluation.last_eval
    assert eval_env.consumers == {"ADSCallback"}
    assert model2.replay_buffer.reward_scale == model.replay_buffer.reward_scale
    model2.learn(40, callback=cb2, reset_num_timesteps=False)
    assert cb2.evaluation.n_evals == 3 and cb2.evaluation.next_eval_step == 200


def test_interrupted_save_keeps_previous_files(tmp_path, demos):
    model = make_td3(make_venv(demos, 1), learning_starts=20)
    cb = ADSCallback(recognizer_kwargs=dict(rule="paper"))
    model.learn(30, callback=cb)
    run = save_run(tmp_path / "run", model, cb)
    before = {name: (run / name).read_bytes() for name in os.listdir(run)}

    def broken_save(f):
        f.write(b"partial garbage")
        raise OSError("disk full")

    model.save = broken_save
    with pytest.raises(OSError, match="disk full"):
        save_run(run, model, cb)
    assert {name: (run / name).read_bytes() for name in os.listdir(run)} == before  # no temp file left
    load_run(run, make_td3(make_venv(demos, 1), learning_starts=20))


def test_load_errors(tmp_path, demos):
    with pytest.raises(CheckpointError, match="save_run"):
        load_run(tmp_path / "nothing", make_td3(make_venv(demos, 1)))
    model = make_td3(make_venv(demos, 2), learning_starts=20)
    cb = ADSCallback(recognizer_kwargs=dict(rule="paper"))
    model.learn(60, callback=cb)
    run = save_run(tmp_path / "run", model, cb)
    with pytest.raises(CheckpointError, match="number of envs|n_envs"):
        load_run(run, make_td3(make_venv(demos, 3), learning_starts=20))


def test_gated_gradient_steps_are_saved_as_the_users_value(tmp_path, demos):
    model = make_td3(make_venv(demos, 1), learning_starts=0, gradient_steps=2)
    cb = ADSCallback(recognizer_kwargs=dict(rule="paper"))
    model.learn(10, callback=cb)  # no episode has ended: nothing is ready
    cb.on_rollout_end()  # what SB3 calls after a rollout: gates the gradient steps
    assert cb.gate.gated and model.gradient_steps == 0
    run = save_run(tmp_path / "run", model, cb)
    assert model.gradient_steps == 0  # still gated after the save
    assert json.loads((run / STATE_FILE).read_text())["model"]["gradient_steps"] == 2
    model2, _ = load_run(run, make_td3(make_venv(demos, 1), learning_starts=0, gradient_steps=2))
    assert model2.gradient_steps == 2


def test_a_td3_checkpoint_resumes_into_lean_td3_with_the_same_next_updates(tmp_path, demos, monkeypatch):
    """Runs saved by SB3's TD3 (the learner of earlier versions) resume into LeanTD3, which learns the same bits."""
    model = make_td3(make_venv(demos), learning_starts=50)
    cb = ADSCallback(recognizer_kwargs=dict(rule="paper"))
    model.learn(310, callback=cb)
    run = save_run(tmp_path / "run", model, cb)
    td3, _ = load_run(run, make_td3(make_venv(demos), learning_starts=50))
    lean, lean_cb = load_run(run, make_td3(make_venv(demos), learning_starts=50, algo=LeanTD3))
    assert type(lean) is LeanTD3 and lean_cb.k == cb.k
    targets, params = next_updates(td3, monkeypatch)
    lean_targets, lean_params = next_updates(lean, monkeypatch)
    assert all(th.equal(a, b) for a, b in zip(targets, lean_targets, strict=True)) and len(targets) == 4
    assert all(th.equal(a, b) for a, b in zip(params, lean_params, strict=True))


def test_a_big_buffer_saves_its_filled_slots_only_and_resumes_the_same(tmp_path, demos, monkeypatch):
    """SAC with SB3's default 1M-slot buffer after a few hundred steps: the checkpoint holds those steps (in
    their own dtypes), not a million slots, and the resumed buffer samples the same batches."""
    from stable_baselines3 import SAC

    def make(seed=0):
        venv = make_venv(demos, n_envs=2)
        return SAC("MlpPolicy", venv, replay_buffer_class=ADSReplayBuffer, learning_starts=50, seed=seed, device="cpu")

    model = make()
    assert model.replay_buffer.buffer_size == 500_000  # 1M transitions over 2 envs
    callback = ADSCallback(recognizer_kwargs=dict(rule="paper"))
    model.learn(300, callback=callback)
    save_run(tmp_path, model, callback)
    size = (tmp_path / "replay_buffer.npz").stat().st_size
    filled = model.replay_buffer.size()
    assert filled == 150 and size < 200_000  # 150 x 2 slots; the full arrays would be about 70 MB
    with np.load(tmp_path / "replay_buffer.npz") as data:
        assert data["a.observations"].shape[0] == filled and data["a.observations"].dtype == np.float32
    loaded, _ = load_run(tmp_path, make(seed=1))
    mine, theirs = model.replay_buffer, loaded.replay_buffer
    assert theirs.buffer_size == 500_000 and theirs.pos == mine.pos and theirs.n_ready == mine.n_ready
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "ready"):
        np.testing.assert_array_equal(getattr(theirs, name)[:filled], getattr(mine, name)[:filled])
        assert not getattr(theirs, name)[filled:].any()
    np.random.seed(3)
    a = mine.sample(16)
    np.random.seed(3)
    b = theirs.sample(16)
    np.testing.assert_array_equal(a.observations.numpy(), b.observations.numpy())
