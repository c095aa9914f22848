"""Tests of the DrQ-v2-style encoder, augmentation, policies and algorithms (sb3_integration.drq)."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch.nn import functional as F

from sb3_integration.drq import DrQCritic, DrQEncoder, DrQSAC, DrQSACPolicy, DrQTD3, DrQTD3Policy
from sb3_integration.drq.augment import RandomShift, random_shift
from sb3_integration.hyperparams import TABLE1, cpu_state_preset, drq_hyperparams

SMALL_POLICY = dict(net_arch=[32, 32], feature_dim=16, features_extractor_kwargs=dict(n_filters=8))


class DotEnv(gym.Env):
    """Tiny pixel env: a bright dot on a dark (C, S, S) uint8 image moves with the action."""

    def __init__(self, size: int = 32, channels: int = 9, horizon: int = 20):
        self.observation_space = spaces.Box(0, 255, (channels, size, size), np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.size, self.horizon = size, horizon

    def _obs(self) -> np.ndarray:
        obs = np.full(self.observation_space.shape, 10, np.uint8)
        x, y = ((self.pos + 1) / 2 * (self.size - 1)).astype(int)
        obs[:, max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2] = 250
        return obs

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.pos = self.np_random.uniform(-1, 1, 2)
        return self._obs(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.2 * np.asarray(action), -1, 1)
        self.t += 1
        return self._obs(), -float(np.linalg.norm(self.pos)), False, self.t >= self.horizon, {}


def make_model(algo_cls, policy_cls=None, n_steps=3, **kwargs):
    env = DotEnv()
    if policy_cls is None:
        policy_cls = DrQSACPolicy if issubclass(algo_cls, SAC) else DrQTD3Policy
    params = dict(
        buffer_size=2000,
        learning_starts=40,
        batch_size=16,
        n_steps=n_steps,
        policy_kwargs=copy.deepcopy(SMALL_POLICY),  # SB3 writes into policy_kwargs
        seed=0,
        device="cpu",
    )
    if issubclass(algo_cls, TD3):
        params["action_noise"] = NormalActionNoise(np.zeros(2), 0.4 * np.ones(2))
    params.update(kwargs)
    return algo_cls(policy_cls, env, **params)


def filled_model(algo_cls, steps=60, **kwargs):
    """A model whose buffer holds ``steps`` transitions (collected without any gradient step)."""
    model = make_model(algo_cls, learning_starts=10_000, **kwargs)
    model.learn(steps)
    assert model._n_updates == 0
    return model


def encoder_grads(model) -> list[th.Tensor | None]:
    return [p.grad for p in model.critic.features_extractor.parameters()]


# ------------------------------------------------------------------------------------------
# Encoder
# ------------------------------------------------------------------------------------------
def test_encoder_output_shape_84x84x9():
    space = spaces.Box(0, 255, (9, 84, 84), np.uint8)
    encoder = DrQEncoder(space)
    assert encoder.features_dim == 32 * 35 * 35 == 39200
    convs = [m for m in encoder.modules() if isinstance(m, th.nn.Conv2d)]
    assert [c.stride for c in convs] == [(2, 2), (1, 1), (1, 1), (1, 1)]
    assert all(c.out_channels == 32 and c.kernel_size == (3, 3) for c in convs)
    out = encoder(th.randint(0, 256, (2, 9, 84, 84), dtype=th.uint8))
    assert out.shape == (2, 39200)
    assert (out >= 0).all()  # ReLU after the last conv


def test_encoder_small_image_and_bad_space():
    encoder = DrQEncoder(spaces.Box(0, 255, (3, 32, 32), np.uint8), n_filters=8)
    assert encoder.features_dim == 8 * 9 * 9  # 32 -> 15 -> 13 -> 11 -> 9
    assert encoder(th.zeros(1, 3, 32, 32)).shape == (1, 8 * 81)
    with pytest.raises(ValueError):
        DrQEncoder(spaces.Box(0, 255, (10,), np.uint8))
    with pytest.raises(ValueError):
        DrQEncoder(spaces.Box(0, 255, (3, 8, 8), np.uint8))


def test_policy_refuses_sb3_image_normalisation():
    env = DotEnv()
    with pytest.raises(ValueError, match="normalize_images"):
        DrQTD3(
            DrQTD3Policy, env, policy_kwargs=dict(copy.deepcopy(SMALL_POLICY), normalize_images=True), buffer_size=10
        )


@pytest.mark.parametrize("algo_cls", [DrQTD3, DrQSAC])
def test_pixels_scaled_to_half_range_exactly_once(algo_cls):
    model = filled_model(algo_cls, steps=5)
    first_conv = model.critic.features_extractor.convnet[0]
    seen: list[th.Tensor] = []
    handle = first_conv.register_forward_pre_hook(lambda _m, args: seen.append(args[0].detach().clone()))
    try:
        shape = model.observation_space.shape
        # Acting path: SB3 predict -> actor -> shared encoder.
        for value, expected in ((255, 0.5), (0, -0.5)):
            seen.clear()
            model.predict(np.full(shape, value, np.uint8), deterministic=True)
            assert len(seen) == 1
            assert th.equal(seen[0], th.full_like(seen[0], expected))
        # Training path: uint8 buffer -> augmentation -> encoder.
        buf = model.replay_buffer
        buf.observations[: buf.size()] = 255
        buf.next_observations[: buf.size()] = 255
        seen.clear()
        model.train(gradient_steps=1, batch_size=8)
        assert seen  # the online encoder ran on the augmented batch
        for x in seen:
            assert th.allclose(x, th.full_like(x, 0.5), atol=1e-5)
    finally:
        handle.remove()


# ------------------------------------------------------------------------------------------
# Random shift
# ------------------------------------------------------------------------------------------
def reference_shift(x: th.Tensor, pad: int, shifts: th.Tensor) -> th.Tensor:
    """Slow reference: crop each replicate-padded image at (shift_y, shift_x)."""
    n, _, h, w = x.shape
    out = th.empty(x.shape, dtype=th.float32)
    for b in range(n):
        padded = F.pad(x[b : b + 1].float(), (pad,) * 4, mode="replicate")[0]
        sx, sy = int(shifts[b, 0]), int(shifts[b, 1])
        out[b] = padded[:, sy : sy + h, sx : sx + w]
    return out


def test_random_shift_shape_dtype_and_seed():
    x = th.randint(0, 256, (6, 9, 32, 32), dtype=th.uint8)
    out1 = random_shift(x, 4, generator=th.Generator().manual_seed(3))
    out2 = random_shift(x, 4, generator=th.Generator().manual_seed(3))
    out3 = random_shift(x, 4, generator=th.Generator().manual_seed(4))
    assert out1.shape == x.shape and out1.dtype == th.float32
    assert th.equal(out1, out2)
    assert not th.equal(out1, out3)
    th.manual_seed(7)
    a = random_shift(x.float(), 4)
    th.manual_seed(7)
    assert th.equal(a, random_shift(x.float(), 4))
    assert th.equal(random_shift(x, 0), x.float())
    with pytest.raises(ValueError):
        random_shift(x[0], 4)


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(1, 3),
    c=st.integers(1, 3),
    h=st.integers(5, 20),
    w=st.integers(5, 20),
    pad=st.integers(1, 5),
    seed=st.integers(0, 2**16),
)
def test_random_shift_equals_crop_of_replicate_padded_image(n, c, h, w, pad, seed):
    gen = th.Generator().manual_seed(seed)
    x = th.randint(0, 256, (n, c, h, w), generator=gen).float()
    shifts = th.randint(0, 2 * pad + 1, (n, 2), generator=gen)
    out = random_shift(x, pad, shifts=shifts)
    assert th.allclose(out, reference_shift(x, pad, shifts), atol=1e-3)


def test_random_shifts_are_crops_and_cover_the_range():
    pad, n = 2, 200
    x = th.randint(0, 256, (1, 2, 12, 12)).float().expand(n, -1, -1, -1)
    out = random_shift(x, pad, generator=th.Generator().manual_seed(0))
    crops = {
        (sx, sy): reference_shift(x[:1], pad, th.tensor([[sx, sy]]))[0]
        for sx in range(2 * pad + 1)
        for sy in range(2 * pad + 1)
    }
    used = set()
    for b in range(n):
        match = [k for k, crop in crops.items() if th.allclose(out[b], crop, atol=1e-3)]
        assert match, "every augmented sample must be an integer-shift crop"
        used.add(match[0])
    assert len(used) == len(crops)  # 25 shifts, 200 draws: all of them appear


def test_random_shift_module_passes_non_images_through():
    aug = RandomShift(4)
    flat = th.arange(6, dtype=th.uint8).reshape(2, 3)
    assert th.equal(aug(flat), flat.float())
    with pytest.raises(ValueError):
        RandomShift(-1)


# ------------------------------------------------------------------------------------------
# Augmentation only in training
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("algo_cls", [DrQTD3, DrQSAC])
def test_augmentation_only_in_train(algo_cls):
    model = make_model(algo_cls, learning_starts=30)
    calls = {"n": 0}
    model.augmentation.register_forward_hook(lambda *_: calls.__setitem__("n", calls["n"] + 1))

    env = DotEnv()
    obs, _ = env.reset(seed=5)
    first_conv = model.critic.features_extractor.convnet[0]
    seen: list[th.Tensor] = []
    handle = first_conv.register_forward_pre_hook(lambda _m, args: seen.append(args[0].detach().clone()))
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = model.predict(obs, deterministic=True)
    handle.remove()
    np.testing.assert_array_equal(a1, a2)
    # The encoder saw the observation itself, unshifted.
    expected = th.as_tensor(obs, dtype=th.float32)[None] / 255.0 - 0.5
    assert all(th.equal(x, expected) for x in seen)
    assert calls["n"] == 0

    model.learn(70)
    assert model._n_updates > 0
    # Two augmentations (obs, next_obs) per gradient step, none while collecting rollouts.
    assert calls["n"] == 2 * model._n_updates
    before = calls["n"]
    model.predict(obs, deterministic=True)
    assert calls["n"] == before


def test_obs_and_next_obs_get_independent_shifts():
    model = filled_model(DrQTD3, steps=30)
    batch = model.replay_buffer.sample(16)
    same = ReplayBufferSamples(
        batch.observations,
        batch.actions,
        batch.observations.clone(),
        batch.dones,
        batch.rewards,
        batch.discounts,
    )
    outputs: list[th.Tensor] = []
    model.augmentation.register_forward_hook(lambda _m, _i, out: outputs.append(out.detach().clone()))
    model.replay_buffer.sample = lambda *_a, **_k: same  # type: ignore[method-assign]
    model.train(1, 16)
    assert len(outputs) == 2
    assert not th.equal(outputs[0], outputs[1])


# ------------------------------------------------------------------------------------------
# Encoder trained by the critic only
# ------------------------------------------------------------------------------------------
def _shared_encoder_checks(model):
    encoder = model.critic.features_extractor
    assert model.actor.encoder is encoder
    enc_ids = {id(p) for p in encoder.parameters()}
    assert not enc_ids & {id(p) for p in model.actor.parameters()}
    actor_opt_ids = {id(p) for g in model.actor.optimizer.param_groups for p in g["params"]}
    critic_opt_ids = {id(p) for g in model.critic.optimizer.param_groups for p in g["params"]}
    assert not enc_ids & actor_opt_ids
    assert enc_ids <= critic_opt_ids
    # Critic target: a separate full copy (encoder included).
    target_enc = model.critic_target.features_extractor
    assert target_enc is not encoder
    assert not enc_ids & {id(p) for p in target_enc.parameters()}


@pytest.mark.parametrize("drqv2_update", [False, True])
def test_td3_actor_loss_never_reaches_encoder(drqv2_update):
    model = filled_model(DrQTD3, drqv2_update=drqv2_update)
    _shared_encoder_checks(model)
    assert model.actor_target.encoder is model.critic_target.features_extractor
    batch = model.replay_buffer.sample(16)
    features = model.critic.encode(model._augment(batch.observations))

    model.critic.optimizer.zero_grad(set_to_none=True)
    model.actor.optimizer.zero_grad(set_to_none=True)
    model._actor_loss(features).backward(retain_graph=True)
    assert all(g is None or th.count_nonzero(g) == 0 for g in encoder_grads(model))
    assert any(p.grad is not None and th.count_nonzero(p.grad) > 0 for p in model.actor.parameters())

    target = model._target_q(batch, model._augment(batch.next_observations))
    model._critic_loss(features, batch.actions, target).backward()
    grads = encoder_grads(model)
    assert all(g is not None for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0


def test_sac_actor_loss_never_reaches_encoder():
    model = filled_model(DrQSAC)
    _shared_encoder_checks(model)
    batch = model.replay_buffer.sample(16)
    features = model.critic.encode(model._augment(batch.observations))
    ent_coef = th.tensor(0.1)

    model.critic.optimizer.zero_grad(set_to_none=True)
    actions_pi, log_prob = model._policy_sample(features)
    model._actor_loss(features, actions_pi, log_prob, ent_coef).backward(retain_graph=True)
    assert all(g is None or th.count_nonzero(g) == 0 for g in encoder_grads(model))
    assert any(p.grad is not None and th.count_nonzero(p.grad) > 0 for p in model.actor.parameters())

    target = model._target_q(batch, model._augment(batch.next_observations), ent_coef)
    model._critic_loss(features, batch.actions, target).backward()
    assert sum(float(g.abs().sum()) for g in encoder_grads(model)) > 0


@pytest.mark.parametrize("algo_cls", [DrQTD3, DrQSAC])
def test_train_step_updates_encoder_through_critic_and_soft_updates_target(algo_cls):
    model = filled_model(algo_cls, **({"policy_delay": 1} if algo_cls is DrQTD3 else {}))
    enc = model.critic.features_extractor
    before = [p.detach().clone() for p in enc.parameters()]
    target_before = [p.detach().clone() for p in model.critic_target.features_extractor.parameters()]
    model.train(gradient_steps=1, batch_size=16)
    assert any(not th.equal(a, b) for a, b in zip(before, enc.parameters()))
    # Soft update: target moved by tau towards the (updated) online encoder.
    tau = model.tau
    for old, new_t, online in zip(target_before, model.critic_target.features_extractor.parameters(), enc.parameters()):
        assert th.allclose(new_t, (1 - tau) * old + tau * online, atol=1e-6)


# ------------------------------------------------------------------------------------------
# Short training runs
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "algo_cls, policy_cls, extra",
    [
        (DrQTD3, None, {}),
        (DrQTD3, None, {"drqv2_update": True, "policy_delay": 1}),
        (DrQSAC, None, {}),
        (TD3, DrQTD3Policy, {}),  # the policy alone under plain SB3 (no augmentation)
        (SAC, DrQSACPolicy, {}),
    ],
)
def test_short_training_run_uint8_nstep(tmp_path, algo_cls, policy_cls, extra):
    model = make_model(algo_cls, policy_cls, n_steps=3, learning_starts=50, **extra)
    model.learn(160)
    buf = model.replay_buffer
    assert isinstance(buf, NStepReplayBuffer) and buf.n_steps == 3
    assert buf.observations.dtype == np.uint8 and buf.next_observations.dtype == np.uint8
    assert model._n_updates >= 100  # one per step after learning_starts
    logged = model.logger.name_to_value
    assert np.isfinite(logged["train/critic_loss"]) and np.isfinite(logged["train/actor_loss"])

    obs, _ = DotEnv().reset(seed=1)
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = algo_cls.load(path, env=DotEnv(), device="cpu")
    np.testing.assert_allclose(
        model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0], atol=1e-6
    )
    assert loaded.actor.encoder is loaded.critic.features_extractor
    if isinstance(loaded, (DrQTD3, DrQSAC)):
        assert loaded.augmentation.pad == model.augmentation.pad
        assert getattr(loaded, "drqv2_update", False) == extra.get("drqv2_update", False)
    loaded.learn(20)


@pytest.mark.parametrize("algo_cls", [DrQTD3, DrQSAC])
def test_drq_design_on_state_observations(algo_cls):
    env = gym.make("Pendulum-v1")
    policy_kwargs = dict(net_arch=[16], feature_dim=8, features_extractor_class=FlattenExtractor)
    model = algo_cls("DrQPolicy", env, buffer_size=500, learning_starts=30, batch_size=8, policy_kwargs=policy_kwargs)
    model.learn(60)
    assert model._n_updates > 0 and model.replay_buffer.observations.dtype == np.float32
    assert model.actor.encoder is model.critic.features_extractor


def test_drq_algorithms_require_drq_policies():
    with pytest.raises(ValueError, match="unknown"):
        DrQTD3("MlpPolicy", DotEnv(), buffer_size=10)  # not in DrQTD3's aliases
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    with pytest.raises(TypeError, match="DrQTD3Policy"):
        DrQTD3(TD3Policy, DotEnv(), buffer_size=10, policy_kwargs={"net_arch": [8]})
    with pytest.raises(TypeError, match="DrQSACPolicy"):
        DrQSAC(SACPolicy, DotEnv(), buffer_size=10, policy_kwargs={"net_arch": [8]})


# ------------------------------------------------------------------------------------------
# Live gamma
# ------------------------------------------------------------------------------------------
def _frozen_batch(model) -> ReplayBufferSamples:
    batch = model.replay_buffer.sample(16)
    model.replay_buffer.sample = lambda *_a, **_k: batch  # type: ignore[method-assign]
    return batch


def test_td3_train_reads_model_gamma_each_step():
    # n_steps=1: plain ReplayBuffer, no per-sample discounts, so self.gamma is used.
    model = filled_model(DrQTD3, n_steps=1, image_pad=0, target_policy_noise=0.0)
    assert type(model.replay_buffer) is ReplayBuffer
    batch = _frozen_batch(model)
    assert batch.discounts is None
    captured: list[th.Tensor] = []
    original = model._critic_loss

    def spy(features, actions, target):
        captured.append(target.detach().clone())
        return original(features, actions, target)

    model._critic_loss = spy  # type: ignore[method-assign]
    for gamma in (0.99, 0.5):
        model.gamma = gamma
        with th.no_grad():
            next_features = model.critic_target.encode(batch.next_observations)
            next_actions = model.actor_target.forward_features(next_features)
            next_q = th.min(th.cat(model.critic_target.forward_features(next_features, next_actions), 1), 1, True)[0]
            expected = batch.rewards + (1 - batch.dones) * gamma * next_q
        model.train(gradient_steps=1, batch_size=16)
        assert th.allclose(captured[-1], expected, atol=1e-5)
    assert not th.allclose(captured[0], captured[1])


@pytest.mark.parametrize("algo_cls", [DrQTD3, DrQSAC])
def test_nstep_target_follows_buffer_gamma(algo_cls):
    model = filled_model(algo_cls, n_steps=3)
    next_obs_batch = None
    targets = []
    for gamma in (0.99, 0.6):
        model.gamma = gamma
        model.replay_buffer.gamma = gamma  # what the ADS callback does
        np.random.seed(0)
        batch = model.replay_buffer.sample(16)
        assert batch.discounts is not None
        if next_obs_batch is None:
            next_obs_batch = model._augment(batch.next_observations)
        th.manual_seed(0)
        args = (th.tensor(0.1),) if algo_cls is DrQSAC else ()
        targets.append((batch, model._target_q(batch, next_obs_batch, *args)))
    (b1, t1), (b2, t2) = targets
    assert th.allclose(b1.discounts, 0.99 ** th.round(th.log(b1.discounts) / np.log(0.99)))
    assert (b2.discounts < b1.discounts).all()
    # Same sampled transitions and same bootstrap value: only the discounting differs.
    boot1 = (t1 - b1.rewards) / (b1.discounts * (1 - b1.dones)).clamp_min(1e-8)
    boot2 = (t2 - b2.rewards) / (b2.discounts * (1 - b2.dones)).clamp_min(1e-8)
    live = (1 - b1.dones).bool()
    assert th.allclose(boot1[live], boot2[live], atol=1e-4)
    assert not th.allclose(t1, t2)


# ------------------------------------------------------------------------------------------
# Hyperparameters
# ------------------------------------------------------------------------------------------
def test_drq_hyperparams_table1_td3():
    hp = drq_hyperparams("td3", "pixels", action_dim=4)
    assert hp["buffer_size"] == 150_000 and hp["n_steps"] == 3 and hp["batch_size"] == 512
    assert hp["gamma"] == 0.99 and hp["learning_rate"] == 1e-4 and hp["tau"] == 0.005
    assert hp["policy_kwargs"] == {"net_arch": [1024, 1024], "feature_dim": 50}
    assert hp["target_policy_noise"] == 0.1 and hp["target_noise_clip"] == 0.3 and hp["policy_delay"] == 1
    assert hp["train_freq"] == 2 and hp["gradient_steps"] == 1 and hp["learning_starts"] == 2000
    assert hp["image_pad"] == 4 and hp["drqv2_update"] is True  # the paper's learner: DrQ-v2's own update
    assert "drqv2_update" not in drq_hyperparams("td3", "state", action_dim=4)  # plain TD3 has no such keyword
    assert "drqv2_update" not in drq_hyperparams("sac", action_dim=4)
    noise = hp["action_noise"]
    assert isinstance(noise, NormalActionNoise)
    np.testing.assert_array_equal(noise._sigma, np.full(4, TABLE1["exploration_noise_std"]))
    np.testing.assert_array_equal(noise._mu, np.zeros(4))
    assert drq_hyperparams("td3", env=DotEnv())["action_noise"]._sigma.shape == (2,)
    assert drq_hyperparams("td3", action_dim=2, action_repeat=1)["learning_starts"] == 4000
    with pytest.raises(ValueError, match="action"):
        drq_hyperparams("td3")
    with pytest.raises(ValueError):
        drq_hyperparams("ppo")
    with pytest.raises(ValueError):
        drq_hyperparams("td3", obs="rgb", action_dim=2)


def test_drq_hyperparams_sac_state_and_overrides():
    hp = drq_hyperparams("sac")
    assert "action_noise" not in hp and "policy_delay" not in hp
    assert hp["ent_coef"] == "auto_0.1" and hp["batch_size"] == 512
    state = drq_hyperparams("td3", "state", action_dim=2)
    assert state["policy_kwargs"] == {"net_arch": [1024, 1024]} and "image_pad" not in state
    hp = drq_hyperparams("td3", action_dim=2, batch_size=8, policy_kwargs={"feature_dim": 8})
    assert hp["batch_size"] == 8 and hp["policy_kwargs"] == {"net_arch": [1024, 1024], "feature_dim": 8}
    assert drq_hyperparams("sac")["policy_kwargs"] is not drq_hyperparams("sac")["policy_kwargs"]


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_hyperparams_are_accepted_by_constructors(algo):
    env = DotEnv()
    small = dict(buffer_size=100, policy_kwargs={"net_arch": [16], "features_extractor_kwargs": {"n_filters": 4}})
    algo_cls = DrQTD3 if algo == "td3" else DrQSAC
    model = algo_cls("DrQPolicy", env, **drq_hyperparams(algo, env=env, **small))
    assert model.batch_size == 512 and model.train_freq.frequency == 2
    assert getattr(model, "drqv2_update", None) is (True if algo == "td3" else None)
    assert model.policy.critic.trunk[0].out_features == 50

    state_env = gym.make("Pendulum-v1")
    plain = TD3 if algo == "td3" else SAC
    model = plain("MlpPolicy", state_env, **cpu_state_preset(algo, env=state_env))
    assert model.batch_size == 256 and model.learning_rate == 3e-4  # Table 1 but sizes, lr, seed frames, updates
    assert model.train_freq.frequency == 1 and model.learning_starts == 6000 and model.buffer_size == 150_000
    assert model.tau == 0.005 and model.gamma == 0.99
    assert model.policy.actor.latent_pi[0].out_features == 256 if algo == "sac" else True
    assert isinstance(model.replay_buffer, NStepReplayBuffer)
    model = plain("MlpPolicy", state_env, **drq_hyperparams(algo, "state", env=state_env, buffer_size=100))
    assert model.learning_starts == 2000


def test_critic_interface_matches_sb3():
    model = filled_model(DrQTD3, steps=20)
    critic: DrQCritic = model.critic
    batch = model.replay_buffer.sample(4)
    qs = critic(batch.observations, batch.actions)
    assert len(qs) == 2 and all(q.shape == (4, 1) for q in qs)
    q1 = critic.q1_forward(batch.observations, batch.actions)
    assert th.allclose(q1, qs[0])


def test_partial_policy_kwargs_merge_over_the_presets():
    """A user's policy_kwargs change only their keys: the preset's (or Table 1's) net_arch stays."""
    cpu = cpu_state_preset(action_dim=4, policy_kwargs=dict(activation_fn=th.nn.Tanh))
    foreach = {"optimizer_kwargs": {"foreach": True}}  # the preset's Adam (bit-identical, faster)
    assert cpu["policy_kwargs"] == {"net_arch": [256, 256], "activation_fn": th.nn.Tanh, **foreach}
    narrow = cpu_state_preset(action_dim=4, policy_kwargs=dict(net_arch=[64]))["policy_kwargs"]
    assert narrow == {"net_arch": [64], **foreach}
    assert cpu_state_preset(action_dim=4, policy_kwargs=None)["policy_kwargs"] == {"net_arch": [256, 256], **foreach}
    pixels = drq_hyperparams("td3", action_dim=4, policy_kwargs=dict(activation_fn=th.nn.Tanh))
    assert pixels["policy_kwargs"] == {"net_arch": [1024, 1024], "feature_dim": 50, "activation_fn": th.nn.Tanh}
    state = drq_hyperparams("sac", "state", policy_kwargs=dict(feature_dim=8))
    assert state["policy_kwargs"] == {"net_arch": [1024, 1024], "feature_dim": 8}
    mine = dict(activation_fn=th.nn.Tanh)
    cpu_state_preset(action_dim=4, policy_kwargs=mine)
    assert mine == dict(activation_fn=th.nn.Tanh)  # the caller's dict is not modified


@pytest.mark.parametrize(
    ("algo_cls", "kwargs"),
    [(DrQTD3, {}), (DrQTD3, {"drqv2_update": True}), (DrQTD3, {"policy_delay": 2}), (DrQSAC, {})],
    ids=["td3", "td3-drqv2", "td3-delay2", "sac"],
)
def test_lean_update_learns_the_same_bits(algo_cls, kwargs, monkeypatch):
    """The critic frozen in the actor step and the multi-tensor Polyak update change no bit: the same updates
    with both undone (critic weight gradients computed, SB3's one-by-one Polyak update) give the same model."""
    import contextlib

    from stable_baselines3.common.utils import polyak_update

    module = f"sb3_integration.drq.{'td3' if algo_cls is DrQTD3 else 'sac'}"

    def trained() -> list[th.Tensor]:
        model = filled_model(algo_cls, **kwargs)
        th.manual_seed(4)
        np.random.seed(4)
        model.train(gradient_steps=6, batch_size=16)
        return [p.detach().clone() for p in model.policy.parameters()]

    lean = trained()
    monkeypatch.setattr(f"{module}.no_grad_for", lambda params: contextlib.nullcontext())
    monkeypatch.setattr(f"{module}.polyak_update_foreach", polyak_update)
    plain = trained()
    assert len(lean) == len(plain) and all(th.equal(a, b) for a, b in zip(lean, plain, strict=True))


# ------------------------------------------------------------------------------------------
# The fast update against the reference update (reference_update=True: the update as it was)
# ------------------------------------------------------------------------------------------
def test_crop_shift_is_the_exact_crop_with_random_shift_draws():
    from sb3_integration.drq.augment import crop_shift

    x = th.randint(0, 256, (12, 9, 20, 20), dtype=th.uint8)
    th.manual_seed(5)
    shifted = random_shift(x, 3)
    th.manual_seed(5)
    cropped = crop_shift(x, 3)
    th.manual_seed(5)
    shifts = th.randint(0, 7, (12, 2))  # the draws both made
    assert th.equal(cropped, reference_shift(x, 3, shifts))  # exact, where grid_sample rounds
    assert th.allclose(shifted, cropped, atol=1e-3)
    assert cropped.dtype == th.float32 and cropped.is_contiguous(memory_format=th.channels_last)
    assert th.equal(crop_shift(x, 0), x.float())
    with pytest.raises(ValueError):
        crop_shift(x[0], 3)
    assert RandomShift(4).exact and not RandomShift(4, exact=False).exact


def test_channels_last_encoder_forward_is_the_same_arithmetic():
    """The fast forward (one temporary fewer, the last output reordered before its ReLU) changes no bit of what
    channels-last convolutions compute, and agrees with the contiguous encoder to float rounding."""
    space = spaces.Box(0, 255, (9, 32, 32), np.uint8)
    encoder = DrQEncoder(space, n_filters=8)
    reference = copy.deepcopy(encoder)
    obs = th.randint(0, 256, (5, 9, 32, 32), dtype=th.uint8)
    encoder.to_channels_last()
    assert all(th.equal(a, b) for a, b in zip(encoder.parameters(), reference.parameters(), strict=True))
    restated = encoder.convnet((obs.float() / 255.0 - 0.5).contiguous(memory_format=th.channels_last)).flatten(1)
    assert th.equal(encoder(obs), restated)
    assert th.allclose(encoder(obs), reference(obs), rtol=1e-5, atol=1e-6)


def _trained_params(algo_cls, steps: int, **kwargs) -> tuple[list[th.Tensor], list[th.Tensor]]:
    """(parameters before, parameters after ``steps`` updates) of a filled model; fixed seeds for the updates."""
    model = filled_model(algo_cls, **kwargs)
    before = [p.detach().clone() for p in model.policy.parameters()]
    th.manual_seed(4)
    np.random.seed(4)
    model.train(gradient_steps=steps, batch_size=16)
    return before, [p.detach().clone() for p in model.policy.parameters()]


def _sgd() -> dict:
    """``SMALL_POLICY`` with plain SGD (a new dict each time: SB3 writes into ``policy_kwargs``)."""
    return dict(copy.deepcopy(SMALL_POLICY), optimizer_class=th.optim.SGD, optimizer_kwargs={})


@pytest.mark.parametrize(
    ("algo_cls", "kwargs"),
    [(DrQTD3, {"drqv2_update": True}), (DrQTD3, {}), (DrQSAC, {})],
    ids=["td3-drqv2", "td3", "sac"],
)
def test_fast_update_learns_what_the_reference_update_learns(algo_cls, kwargs):
    """The fast update (exact crop, channels-last convolutions, multi-tensor optimiser step) against the
    reference update, from the same seed (so the same weights and batches), ``N`` updates.

    Plain SGD, so that the parameters are a Lipschitz function of the gradients: Adam's first steps are about
    ``lr * sign(g)``, which turns any rounding difference in a gradient entry near 0 into a jump of ``2 lr``
    (Adam's own step is the same code in both; its multi-tensor form is checked bit for bit below).

    The bound. Both updates evaluate the same formulas on the same numbers; they differ in the order of the
    float32 sums inside the convolutions (another oneDNN kernel) and in the shift (the exact crop against
    ``grid_sample``, whose bilinear weights at pixel centres are off by rounding: 2.4e-4 of a pixel value at
    32 px, i.e. a relative input change below 1e-6). Two orders of a K-term float32 sum differ by about
    ``2 sqrt(K) u`` relative to the sum of the terms' magnitudes (Higham and Mary 2019, probabilistic bound;
    ``u = 2**-24``); the longest sums are the first layer's weight gradients, K = batch * 15 * 15 = 3600.
    Allowing a factor 100 for cancellation (a gradient entry much smaller than its terms), each update's change
    agrees to ``r = 100 * 2 * sqrt(3600) * u = 7.2e-4`` of its size, and N updates to ``N * r`` of the total
    change, per parameter tensor. On top comes the rounding of the parameters themselves: every update adds
    to each of them with up to two roundings (SGD's step; Polyak's multiply and add) of at most
    ``u * |theta|`` each, in each of the two runs: ``4 * N * u * max |theta|`` (what the slowly moving target
    networks show). Measured: at most 5e-7 of the change beyond that rounding. A wrong shift (pad 3 for 4)
    changes the parameters by 0.4-2.5 times the change itself.
    """
    steps, u = 6, 2.0**-24
    rtol = steps * 100 * 2 * np.sqrt(16 * 15 * 15) * u
    start, reference = _trained_params(algo_cls, steps, reference_update=True, policy_kwargs=_sgd(), **kwargs)
    start_fast, fast = _trained_params(algo_cls, steps, policy_kwargs=_sgd(), **kwargs)
    assert all(th.equal(a, b) for a, b in zip(start, start_fast, strict=True))  # the same weights before
    for p0, ref, new in zip(start, reference, fast, strict=True):
        change = (ref - p0).abs().max().item()
        diff = (new - ref).abs().max().item()
        assert diff <= rtol * change + 4 * steps * u * ref.abs().max().item(), (diff, change)
    assert any(not th.equal(a, b) for a, b in zip(start, fast, strict=True))  # it did learn


@pytest.mark.parametrize("algo_cls", [DrQTD3, DrQSAC])
def test_multi_tensor_adam_step_changes_no_bit(algo_cls):
    """The fast update's only change to Adam, its multi-tensor (foreach) step, learns the same bits."""
    plain = _trained_params(algo_cls, 6, reference_update=True)[1]
    multi = dict(copy.deepcopy(SMALL_POLICY), optimizer_kwargs={"foreach": True})
    foreach = _trained_params(algo_cls, 6, reference_update=True, policy_kwargs=multi)[1]
    assert all(th.equal(a, b) for a, b in zip(plain, foreach, strict=True))


def test_fast_update_settings_and_reference_switch(tmp_path):
    model = filled_model(DrQTD3, drqv2_update=True)
    assert not model.reference_update and model.augmentation.exact
    encoder = model.critic.features_extractor
    assert encoder.channels_last and model.critic_target.features_extractor.channels_last
    assert encoder.convnet[0].weight.is_contiguous(memory_format=th.channels_last)
    model.train(1, 16)
    assert all(g["foreach"] for opt in (model.actor.optimizer, model.critic.optimizer) for g in opt.param_groups)
    model.save(tmp_path / "m.zip")
    loaded = DrQTD3.load(tmp_path / "m.zip", env=DotEnv(), device="cpu")
    assert not loaded.reference_update and loaded.critic.features_extractor.channels_last
    assert all(th.equal(a, b) for a, b in zip(model.policy.parameters(), loaded.policy.parameters(), strict=True))

    reference = filled_model(DrQTD3, drqv2_update=True, reference_update=True)
    reference.train(1, 16)
    assert not reference.augmentation.exact and not reference.critic.features_extractor.channels_last
    assert all(g["foreach"] is None for g in reference.critic.optimizer.param_groups)
    chosen = filled_model(DrQSAC, policy_kwargs=dict(copy.deepcopy(SMALL_POLICY), optimizer_kwargs={"foreach": False}))
    chosen.train(1, 16)
    assert all(g["foreach"] is False for g in chosen.critic.optimizer.param_groups)  # the user's choice is kept
