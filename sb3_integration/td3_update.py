"""SB3's TD3 update without the work whose result is thrown away: the same parameters bit for bit, less time.

Two parts of SB3's ``TD3.train`` (2.9) compute something no one reads:

* The actor step backpropagates ``-Q_1(s, mu(s))`` through the critic, and autograd fills the critic's
  weight gradients on the way, although only the actor's optimizer steps; the critic's next
  ``zero_grad`` discards them. Here the critic's own parameters (not those it shares with the actor)
  stop requiring a gradient for the actor step (:func:`no_grad_for`): autograd then computes
  ``dQ/da`` and the actor's gradients only, the same operations on the same numbers.
* The Polyak update ``target <- (1 - tau) * target + tau * online`` walks the parameters one by one.
  :func:`polyak_update_foreach` does the same two roundings per element as two multi-tensor operations.

:class:`LeanTD3` is SB3's ``TD3`` with both; everything else is SB3's update line by line, and
``tests/test_td3_update.py`` checks every parameter after many updates against SB3's ``TD3``, bit for bit
(policy delays 1 and 2, a features extractor shared by actor and critic). ``benchmarks.bench_learner``
measures the time saved. The DrQ learners use the same two helpers.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager

import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F


@contextmanager
def no_grad_for(parameters: Iterable[th.nn.Parameter]) -> Iterator[None]:
    """Inside the block, ``parameters`` that require a gradient do not; afterwards they do again."""
    frozen = [p for p in parameters if p.requires_grad]
    for p in frozen:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in frozen:
            p.requires_grad_(True)


def own_parameters(module: th.nn.Module, other: th.nn.Module) -> list[th.nn.Parameter]:
    """``module``'s parameters that ``other`` does not hold too (e.g. the critic's, less a shared extractor)."""
    shared = {id(p) for p in other.parameters()}
    return [p for p in module.parameters() if id(p) not in shared]


def polyak_update_foreach(params: Iterable[th.Tensor], target_params: Iterable[th.Tensor], tau: float) -> None:
    """SB3's ``polyak_update`` (``target *= 1 - tau``, then ``target += tau * online``) as two multi-tensor
    operations: the same roundings, so the same bits."""
    params, targets = list(params), list(target_params)
    if len(params) != len(targets):
        raise ValueError(f"{len(params)} parameters against {len(targets)} target parameters")
    if not targets:
        return
    with th.no_grad():
        th._foreach_mul_(targets, 1.0 - tau)
        th._foreach_add_(targets, params, alpha=tau)


class LeanTD3(TD3):
    """SB3's ``TD3``, whose ``train`` skips the critic's weight gradients in the actor step and runs the Polyak
    updates as multi-tensor operations; what it learns is the same to the bit. Parameters as ``TD3``."""

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """``gradient_steps`` TD3 updates, step by step as SB3's ``TD3.train``."""
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        critic_only = own_parameters(self.critic, self.actor)
        actor_losses, critic_losses = [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            critic_losses.append(self._critic_step(replay_data))
            if self._n_updates % self.policy_delay == 0:
                with no_grad_for(critic_only):
                    actor_losses.append(self._actor_step(replay_data.observations))
                self._update_targets()
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if len(actor_losses) > 0:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))

    def _critic_step(self, replay_data: ReplayBufferSamples) -> float:
        """One critic step on ``sum_i MSE(Q_i(s, a), y)``, ``y = r + (1 - d) * discount * min_i Q'_i(s',
        clip(mu'(s') + clip(eps), -1, 1))``; the discount is the batch's n-step one, else ``gamma``."""
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            noise = replay_data.actions.clone().data.normal_(0, self.target_policy_noise)
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (self.actor_target(replay_data.next_observations) + noise).clamp(-1, 1)
            next_q_values = th.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
            next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
            target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values
        current_q_values = self.critic(replay_data.observations, replay_data.actions)
        critic_loss = sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
        assert isinstance(critic_loss, th.Tensor)
        self.critic.optimizer.zero_grad()
        critic_loss.backward()
        self.critic.optimizer.step()
        return critic_loss.item()

    def _actor_step(self, observations: th.Tensor) -> float:
        """One actor step on ``-mean Q_1(s, mu(s))``."""
        actor_loss = -self.critic.q1_forward(observations, self.actor(observations)).mean()
        self.actor.optimizer.zero_grad()
        actor_loss.backward()
        self.actor.optimizer.step()
        return actor_loss.item()

    def _update_targets(self) -> None:
        """Polyak-average critic and actor into their targets; copy batch-norm running statistics."""
        polyak_update_foreach(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        polyak_update_foreach(self.actor.parameters(), self.actor_target.parameters(), self.tau)
        polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
        polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
