"""LeanTD3 and its helpers against SB3's own TD3 and polyak_update: the same bits, not just close."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from hypothesis import given
from hypothesis import strategies as st
from stable_baselines3 import TD3
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.utils import polyak_update

from sb3_integration.td3_update import LeanTD3, no_grad_for, own_parameters, polyak_update_foreach

OBS = 3  # Pendulum-v1


class _LinearExtractor(BaseFeaturesExtractor):
    """A features extractor with weights, so that sharing it between actor and critic matters."""

    def __init__(self, observation_space: gym.spaces.Box):
        super().__init__(observation_space, features_dim=8)
        self.linear = th.nn.Linear(OBS, 8)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return th.tanh(self.linear(obs))


def _model(algo: type, policy_delay: int, shared: bool, n_steps: int = 3) -> TD3:
    """A TD3-like model whose buffer holds 400 Pendulum transitions, collected before any gradient step."""
    policy_kwargs: dict = {"net_arch": [32, 32], "optimizer_kwargs": {"foreach": True}}
    if shared:
        policy_kwargs |= {"features_extractor_class": _LinearExtractor, "share_features_extractor": True}
    model = algo("MlpPolicy", gym.make("Pendulum-v1"), batch_size=32, learning_rate=1e-3, policy_kwargs=policy_kwargs,
                 n_steps=n_steps, seed=0, policy_delay=policy_delay, buffer_size=400, learning_starts=1000,
                 device="cpu")  # fmt: skip
    model.learn(400)
    assert model._n_updates == 0
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _trained(algo: type, steps: int = 40, **kwargs) -> tuple[TD3, list[th.Tensor]]:
    model = _model(algo, **kwargs)
    th.manual_seed(1)
    np.random.seed(1)
    model.train(gradient_steps=steps, batch_size=32)
    return model, [p.detach().clone() for p in model.policy.parameters()]


@pytest.mark.parametrize(("policy_delay", "shared"), [(1, False), (2, False), (1, True), (2, True)])
def test_lean_td3_learns_the_same_bits_as_sb3(policy_delay, shared):
    sb3, expected = _trained(TD3, policy_delay=policy_delay, shared=shared)
    lean, got = _trained(LeanTD3, policy_delay=policy_delay, shared=shared)
    assert len(got) == len(expected)
    assert all(th.equal(a, b) for a, b in zip(got, expected, strict=True))
    assert any(not th.equal(a, b) for a, b in zip(got, _model(TD3, policy_delay, shared).policy.parameters()))
    assert lean._n_updates == sb3._n_updates == 40
    for key in ("train/critic_loss", "train/actor_loss"):
        assert lean.logger.name_to_value[key] == sb3.logger.name_to_value[key]
    assert all(p.requires_grad for p in lean.critic.parameters())  # restored after every actor step


def test_own_parameters_leave_out_the_shared_extractor():
    model = _model(LeanTD3, policy_delay=1, shared=True)
    own = {id(p) for p in own_parameters(model.critic, model.actor)}
    assert all(id(p) not in own for p in model.actor.features_extractor.parameters())
    assert {id(p) for q in model.critic.q_networks for p in q.parameters()} <= own


def test_no_grad_for_restores_even_after_an_error():
    a, b = th.nn.Parameter(th.ones(2)), th.nn.Parameter(th.ones(2))
    b.requires_grad_(False)
    with pytest.raises(RuntimeError, match="boom"), no_grad_for([a, b]):
        assert not a.requires_grad
        raise RuntimeError("boom")
    assert a.requires_grad and not b.requires_grad  # b was frozen before: it stays so


@given(
    shapes=st.lists(st.tuples(st.integers(1, 5), st.integers(1, 7)), min_size=1, max_size=4),
    tau=st.floats(1e-4, 1.0),
    seed=st.integers(0, 2**16),
)
def test_polyak_update_foreach_is_sb3s_bit_for_bit(shapes, tau, seed):
    gen = th.Generator().manual_seed(seed)
    online = [th.randn(s, generator=gen) * 10 for s in shapes]
    targets = [th.randn(s, generator=gen) for s in shapes]
    expected = [t.clone() for t in targets]
    polyak_update(online, expected, tau)
    polyak_update_foreach(online, targets, tau)
    assert all(th.equal(a, b) for a, b in zip(targets, expected, strict=True))


def test_polyak_update_foreach_refuses_mismatched_lists():
    with pytest.raises(ValueError, match="2 parameters against 1 target"):
        polyak_update_foreach([th.zeros(1), th.zeros(1)], [th.zeros(1)], 0.5)


def test_bench_learner_compares_every_variant_with_sb3s_td3():
    from benchmarks.bench_learner import VARIANTS, measure_variants

    result = measure_variants(steps=3, rounds=1)
    assert list(result) == [name for name, _, _ in VARIANTS]
    assert result[VARIANTS[0][0]]["bit_identical"] and result[VARIANTS[0][0]]["max_abs_diff"] == 0.0
    lean = next(name for name, algo, _ in VARIANTS if algo is LeanTD3)
    assert result[lean]["bit_identical"] and len(result[lean]["ms_per_step_rounds"]) == 1
