"""One DrQTD3 update (``drqv2_update=True``) against DrQ-v2's update equations, re-stated here in plain torch.

The re-statement follows the paper (Yarats et al. 2021, "Mastering Visual Continuous Control", Sec. 3 and
Algorithm 1) and uses nothing of the library but the initial weights it reads and the batch it feeds:

* augmentation ``aug``: replicate-pad by 4 pixels, crop back at a random integer shift, for s and s' apart;
* encoder ``f = E(aug(s))`` (pixels / 255 - 0.5, four 3x3 convolutions, the first of stride 2, ReLU);
* critic target ``y = r + (1 - d) * gamma_n * min_i Qbar_i(E(aug(s')), a')``, ``a' = clip(mu(E(aug(s'))) +
  clip(sigma * eps, -c, c), -1, 1)``: the online encoder and actor, the target critic's trunk and heads,
  ``gamma_n`` the batch's n-step discount (what the replay buffer computed), ``sigma`` the noise std of
  this step (DrQ-v2 anneals it by a schedule; Table 1 of the ADS paper fixes it, as the library does);
* critic loss ``sum_i mean (Q_i(f, a) - y)^2``, whose gradient updates the encoder, trunk and heads;
* actor loss ``-mean min_i Q_i(sg(f), clip(mu(sg(f)) + clip(sigma * eps, -c, c), -1, 1))`` on the features
  of the critic step, detached (no gradient reaches the encoder), through the critic after its step;
* soft update of the target critic's trunk and heads: ``Qbar <- tau * Q + (1 - tau) * Qbar``.

DrQ-v2's ``TruncatedNormal`` clamps the action to ``[-1 + 1e-6, 1 - 1e-6]``; TD3's ``[-1, 1]`` is used here,
as in the library. The random numbers are the same by seeding: the library draws, in this order, the shifts
of s, the shifts of s', the target's noise and the actor's noise from torch's global generator; the
re-statement draws the same from a generator with the same seed. Plain SGD for both (Adam's first step is
about ``lr * sign(g)``, which would hide a wrong gradient and turn a rounding difference near 0 into 2 lr).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch.nn import functional as F

from sb3_integration.drq import DrQTD3, DrQTD3Policy
from tests.test_drq import DotEnv

BATCH, SIZE, CHANNELS, ACTIONS = 16, 32, 9, 2
PAD, LR, TAU, SIGMA, CLIP, SEED = 4, 0.05, 0.05, 0.2, 0.3, 11
POLICY = dict(net_arch=[32, 32], feature_dim=16, features_extractor_kwargs=dict(n_filters=8))

# The bound. Both sides evaluate the same formulas on the same numbers in float32; they differ in the order of
# the sums (the library's channels-last convolutions, its loss and minimum kernels) and, for the reference
# update, in the shift (grid_sample's bilinear weights at pixel centres are off by float rounding, a relative
# input change below 1e-6). Two orders of a K-term float32 sum differ by about 2 sqrt(K) u of the sum of the
# terms' magnitudes (Higham and Mary 2019, u = 2**-24); the longest sums are the first convolution's weight
# gradients, K = batch * 15 * 15 = 3600 (its output is 15 x 15 at 32 px). A factor 100 for cancellation (an
# entry much smaller than its terms) gives R = 100 * 2 * sqrt(3600) * u = 7.2e-4 of each tensor's change. The
# parameters themselves are rounded up to 3 times by each side (SGD: product and sum; Polyak: two products
# and a sum), at most u |theta| each: 6 u max |theta|. A loss is a sum over the batch: R of its magnitude.
# Measured (2 cores, x86): at most 2 % of the bound, 3e-8 absolute, 1.6e-5 of a tensor's change (fast update;
# 1 % for the reference one), the losses equal to 1.6e-7; SB3's TD3 update is 2000 times the bound away.
U = 2.0**-24
R = 100 * 2 * np.sqrt(BATCH * 15 * 15) * U
ROUNDING = 6 * U


def _model(**kwargs) -> DrQTD3:
    model = DrQTD3(
        DrQTD3Policy,
        DotEnv(size=SIZE, channels=CHANNELS),
        learning_rate=LR,
        tau=TAU,
        policy_delay=1,
        target_policy_noise=SIGMA,
        target_noise_clip=CLIP,
        image_pad=PAD,
        policy_kwargs=dict(copy.deepcopy(POLICY), optimizer_class=th.optim.SGD, optimizer_kwargs={}),
        seed=0,
        device="cpu",
        **kwargs,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))
    with th.no_grad():  # targets apart from the online networks, as after training
        gen = th.Generator().manual_seed(5)
        for module in (model.critic_target, model.actor_target):
            for p in module.parameters():
                p.add_(0.05 * th.randn(p.shape, generator=gen))
    return model


def _batch() -> ReplayBufferSamples:
    """One fixed batch: uint8 frames, done flags on some samples, n-step discounts gamma ** n (n = 1, 2, 3)."""
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, (2, BATCH, CHANNELS, SIZE, SIZE), dtype=np.uint8)
    column = lambda x: th.as_tensor(np.asarray(x, np.float32)).reshape(BATCH, 1)  # noqa: E731
    return ReplayBufferSamples(
        observations=th.as_tensor(frames[0]),
        actions=th.as_tensor(rng.uniform(-1, 1, (BATCH, ACTIONS)).astype(np.float32)),
        next_observations=th.as_tensor(frames[1]),
        dones=column(rng.random(BATCH) < 0.25),
        rewards=column(rng.normal(size=BATCH)),
        discounts=column(0.97 ** rng.integers(1, 4, BATCH)),
    )


def _params(module: th.nn.Module) -> dict[str, th.Tensor]:
    return {name: p.detach().clone().contiguous() for name, p in module.named_parameters()}


def _networks(model: DrQTD3) -> dict[str, dict[str, th.Tensor]]:
    """The tensors the re-statement reads and the update writes, by network."""
    critic, target, actor = model.critic, model.critic_target, model.actor
    return {
        "encoder": _params(critic.features_extractor),
        "trunk": _params(critic.trunk),
        "heads": {f"{i}.{n}": p for i, q in enumerate(critic.q_networks) for n, p in _params(q).items()},
        "target_trunk": _params(target.trunk),
        "target_heads": {f"{i}.{n}": p for i, q in enumerate(target.q_networks) for n, p in _params(q).items()},
        "actor_trunk": _params(actor.trunk),
        "actor_mu": _params(actor.mu),
    }


# ------------------------------------------------------------------ DrQ-v2, re-stated
def shift(x: th.Tensor, shifts: th.Tensor) -> th.Tensor:
    padded = F.pad(x.float(), (PAD, PAD, PAD, PAD), mode="replicate")
    return th.stack([padded[b, :, sy : sy + SIZE, sx : sx + SIZE] for b, (sx, sy) in enumerate(shifts.tolist())])


def encoder(p: dict[str, th.Tensor], x: th.Tensor) -> th.Tensor:
    h = x / 255.0 - 0.5
    for layer, stride in zip((0, 2, 4, 6), (2, 1, 1, 1), strict=True):
        h = F.relu(F.conv2d(h, p[f"convnet.{layer}.weight"], p[f"convnet.{layer}.bias"], stride=stride))
    return h.flatten(1)


def trunk(p: dict[str, th.Tensor], f: th.Tensor) -> th.Tensor:
    h = F.linear(f, p["0.weight"], p["0.bias"])
    return th.tanh(F.layer_norm(h, h.shape[-1:], p["1.weight"], p["1.bias"]))


def mlp(p: dict[str, th.Tensor], x: th.Tensor, prefix: str = "") -> th.Tensor:
    x = F.relu(F.linear(x, p[f"{prefix}0.weight"], p[f"{prefix}0.bias"]))
    x = F.relu(F.linear(x, p[f"{prefix}2.weight"], p[f"{prefix}2.bias"]))
    return F.linear(x, p[f"{prefix}4.weight"], p[f"{prefix}4.bias"])


def q_values(trunk_p, heads_p, f, a) -> list[th.Tensor]:
    z = th.cat([trunk(trunk_p, f), a], dim=1)
    return [mlp(heads_p, z, f"{i}.") for i in range(2)]


def policy(trunk_p, mu_p, f, eps) -> th.Tensor:
    mean = th.tanh(mlp(mu_p, trunk(trunk_p, f)))
    return (mean + (SIGMA * eps).clamp(-CLIP, CLIP)).clamp(-1.0, 1.0)


def sgd(params: dict[str, th.Tensor], loss: th.Tensor) -> dict[str, th.Tensor]:
    grads = th.autograd.grad(loss, list(params.values()), retain_graph=True)
    return {name: (p - LR * g).detach() for (name, p), g in zip(params.items(), grads, strict=True)}


def drqv2_update(nets: dict[str, dict[str, th.Tensor]], batch: ReplayBufferSamples):
    """DrQ-v2's critic step, actor step and soft update on ``batch``: (new networks, critic loss, actor loss)."""
    gen = th.Generator().manual_seed(SEED)
    shifts_obs = th.randint(0, 2 * PAD + 1, (BATCH, 2), generator=gen)
    shifts_next = th.randint(0, 2 * PAD + 1, (BATCH, 2), generator=gen)
    eps_target, eps_actor = th.randn(BATCH, ACTIONS, generator=gen), th.randn(BATCH, ACTIONS, generator=gen)
    nets = {k: {n: p.clone().requires_grad_(True) for n, p in v.items()} for k, v in nets.items()}

    with th.no_grad():
        f_next = encoder(nets["encoder"], shift(batch.next_observations, shifts_next))
        a_next = policy(nets["actor_trunk"], nets["actor_mu"], f_next, eps_target)
        q_next = th.minimum(*q_values(nets["target_trunk"], nets["target_heads"], f_next, a_next))
        y = batch.rewards + (1 - batch.dones) * batch.discounts * q_next
    f = encoder(nets["encoder"], shift(batch.observations, shifts_obs))
    critic_loss = sum(((q - y) ** 2).mean() for q in q_values(nets["trunk"], nets["heads"], f, batch.actions))
    critic_params = {**nets["encoder"], **{f"t{n}": p for n, p in nets["trunk"].items()}}
    critic = sgd({**critic_params, **{f"h{n}": p for n, p in nets["heads"].items()}}, critic_loss)
    new = {
        "encoder": {n: critic[n] for n in nets["encoder"]},
        "trunk": {n: critic[f"t{n}"] for n in nets["trunk"]},
        "heads": {n: critic[f"h{n}"] for n in nets["heads"]},
    }

    f_detached = f.detach()
    a_pi = policy(nets["actor_trunk"], nets["actor_mu"], f_detached, eps_actor)
    actor_loss = -th.minimum(*q_values(new["trunk"], new["heads"], f_detached, a_pi)).mean()
    actor = sgd({**{f"t{n}": p for n, p in nets["actor_trunk"].items()}, **nets["actor_mu"]}, actor_loss)
    new["actor_trunk"] = {n: actor[f"t{n}"] for n in nets["actor_trunk"]}
    new["actor_mu"] = {n: actor[n] for n in nets["actor_mu"]}
    for online, target in (("trunk", "target_trunk"), ("heads", "target_heads")):
        new[target] = {n: TAU * new[online][n] + (1 - TAU) * nets[target][n].detach() for n in nets[target]}
    return new, critic_loss.item(), actor_loss.item()


# ------------------------------------------------------------------ the comparison
def library_update(**kwargs):
    """(networks before, networks after, critic loss, actor loss) of one DrQTD3 update on the fixed batch."""
    model = _model(**kwargs)
    batch = _batch()
    model._sample_batch = lambda batch_size: batch  # the fixed batch, as the replay buffer would hand it over
    before = _networks(model)
    th.manual_seed(SEED)
    model.train(gradient_steps=1, batch_size=BATCH)
    values = model.logger.name_to_value
    return before, _networks(model), values["train/critic_loss"], values["train/actor_loss"]


def worst(before, library, restated) -> tuple[float, str]:
    """The largest ``diff / bound`` over all tensors (at most 1 where the two agree), and which tensor."""
    ratios = {}
    for net, tensors in restated.items():
        for name, expected in tensors.items():
            change = (expected - before[net][name]).abs().max().item()
            bound = R * change + ROUNDING * expected.abs().max().item()
            ratios[f"{net}.{name}"] = (library[net][name] - expected).abs().max().item() / bound
    name = max(ratios, key=ratios.__getitem__)
    return ratios[name], name


@pytest.mark.parametrize("reference_update", [False, True], ids=["fast", "reference"])
def test_one_update_is_drqv2s_equations(reference_update):
    before, after, critic_loss, actor_loss = library_update(drqv2_update=True, reference_update=reference_update)
    restated, critic_expected, actor_expected = drqv2_update(before, _batch())
    ratio, name = worst(before, after, restated)
    assert ratio <= 1.0, (name, ratio)
    assert abs(critic_loss - critic_expected) <= R * abs(critic_expected)
    assert abs(actor_loss - actor_expected) <= R * abs(actor_expected)
    # every network moved, far beyond the bound: a check of something that happened
    for net in restated:
        assert all((after[net][n] - before[net][n]).abs().max() > 0 for n in restated[net]), net


def test_the_comparison_tells_sb3s_td3_update_apart():
    """SB3's TD3 update (actor target and target encoder in the target, actor loss on Q_1 without noise) is
    outside the bound: the check would see an update that is not DrQ-v2's."""
    before, after, _, actor_loss = library_update(drqv2_update=False)
    restated, _, actor_expected = drqv2_update(before, _batch())
    ratio, _ = worst(before, after, restated)
    assert ratio > 100 and abs(actor_loss - actor_expected) > 100 * R * abs(actor_expected)
