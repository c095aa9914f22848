"""TD3 with DrQ-v2 augmentation and encoder handling."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.td3 import TD3

from sb3_integration.drq.common import _DrQAlgorithmMixin, _min_q, _optimizer_step
from sb3_integration.drq.networks import DrQTD3Actor
from sb3_integration.drq.policies import DrQTD3Policy
from sb3_integration.td3_update import no_grad_for, own_parameters, polyak_update_foreach


class DrQTD3(_DrQAlgorithmMixin, TD3):  # type: ignore[misc]  # DrQCritic is no ContinuousCritic
    """TD3 with DrQ-v2 augmentation and encoder handling; everything else is SB3's ``TD3``.

    :param policy: ``DrQTD3Policy`` (alias ``"DrQPolicy"``) or a subclass.
    :param image_pad: random-shift padding in pixels (4 in DrQ-v2); ``0`` disables augmentation.
        Non-image (non 4-D) observations are never augmented.
    :param drqv2_update: ``False`` (default) keeps SB3's TD3 update: next action from the actor
        target, target Q from the full critic target (encoder included), actor loss
        ``-Q1(s, mu(s))``. ``True`` uses DrQ-v2's update instead: next observations encoded by the
        online encoder, next action from the online actor plus clipped noise, target from the
        target critic's trunk and heads on those features, actor loss
        ``-min_i Q_i(s, clip(mu(s) + clipped noise))``.
    :param reference_update: ``True`` runs the update as before the fast one (``grid_sample`` shift,
        contiguous convolutions, for-loop Adam), for equivalence checks and benchmarks; the default
        ``False`` learns the same up to float rounding (see :class:`~sb3_integration.drq.common._DrQAlgorithmMixin`).
    Other parameters as :class:`stable_baselines3.TD3`.
    """

    _drq_name = "DrQTD3"
    _drq_policy_class = DrQTD3Policy
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "DrQPolicy": DrQTD3Policy,
        "CnnPolicy": DrQTD3Policy,
    }
    policy: DrQTD3Policy
    actor: DrQTD3Actor
    actor_target: DrQTD3Actor

    def __init__(
        self,
        policy: str | type[DrQTD3Policy],
        env: Any,
        *args: Any,
        image_pad: int = 4,
        drqv2_update: bool = False,
        reference_update: bool = False,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        super().__init__(
            policy,
            env,
            *args,
            image_pad=image_pad,
            reference_update=reference_update,
            _init_setup_model=False,
            **kwargs,
        )
        self.drqv2_update = bool(drqv2_update)
        if _init_setup_model:
            self._setup_model()

    def _target_noise(self, actions: th.Tensor) -> th.Tensor:
        """Target policy smoothing noise ``clip(N(0, target_policy_noise^2), -c, c)``, ``c = target_noise_clip``."""
        noise = th.randn_like(actions) * self.target_policy_noise
        return noise.clamp(-self.target_noise_clip, self.target_noise_clip)

    def _target_q(self, replay_data: ReplayBufferSamples, next_obs: th.Tensor) -> th.Tensor:
        """TD target from (already augmented) next observations; reads the discount now.

        ``y = r + (1 - d) * discount * min_i Q'_i(f', clip(mu(f') + eps, -1, 1))`` where ``Q'`` is
        the critic target's trunk and heads; ``f'`` and ``mu`` are the critic target's encoder and
        the actor target (SB3), or the online encoder and actor (``drqv2_update``).
        """
        with th.no_grad():
            if self.drqv2_update:
                next_features = self.critic.encode(next_obs)
                next_mu = self.actor.forward_features(next_features)
            else:
                next_features = self.critic_target.encode(next_obs)
                next_mu = self.actor_target.forward_features(next_features)
            next_actions = (next_mu + self._target_noise(next_mu)).clamp(-1, 1)
            next_q_values = _min_q(self.critic_target.forward_features(next_features, next_actions))
            return self._td_target(replay_data, next_q_values)

    def _actor_loss(self, features: th.Tensor) -> th.Tensor:
        """Actor loss on detached features ``sg(f)``: no gradient ever reaches the encoder.

        SB3: ``-mean Q_1(sg(f), mu(sg(f)))``; ``drqv2_update``:
        ``-mean min_i Q_i(sg(f), clip(mu(sg(f)) + eps, -1, 1))``.
        """
        features = features.detach()
        actions_pi = self.actor.forward_features(features)
        if self.drqv2_update:
            actions_pi = (actions_pi + self._target_noise(actions_pi)).clamp(-1, 1)
            return -_min_q(self.critic.forward_features(features, actions_pi)).mean()
        return -self.critic.q1_forward_features(features, actions_pi).mean()

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """``gradient_steps`` TD3 updates on augmented batches, step by step as SB3's ``TD3.train``.

        Per step: sample, shift ``s`` and ``s'`` independently, TD target ``y`` (:meth:`_target_q`),
        encode ``f = encoder(aug(s))`` once, one critic step on ``sum_i MSE(Q_i(f, a), y)``; every
        ``policy_delay`` updates one actor step (:meth:`_actor_loss`) and the Polyak updates
        ``target <- tau * online + (1 - tau) * target`` of critic (encoder included) and actor.
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        self._prepare_optimizers([self.actor.optimizer, self.critic.optimizer])

        critic_only = own_parameters(self.critic, self.actor)  # no weight gradients for them in the actor step
        actor_losses, critic_losses = [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self._sample_batch(batch_size)
            obs, next_obs = self._augment_batch(replay_data)

            target_q_values = self._target_q(replay_data, next_obs)

            features = self.critic.encode(obs)  # encoded once, with gradient for the critic
            critic_loss = self._critic_loss(features, replay_data.actions, target_q_values)
            critic_losses.append(_optimizer_step(self.critic.optimizer, critic_loss))

            if self._n_updates % self.policy_delay == 0:
                with no_grad_for(critic_only):
                    actor_losses.append(_optimizer_step(self.actor.optimizer, self._actor_loss(features)))

                # critic -> critic_target covers encoder + trunk + heads; the actor's parameters
                # exclude the (shared) encoder, so nothing is averaged twice.
                polyak_update_foreach(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update_foreach(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if len(actor_losses) > 0:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
