"""SAC with DrQ augmentation and encoder handling."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.sac import SAC

from sb3_integration.drq.common import _DrQAlgorithmMixin, _min_q, _optimizer_step
from sb3_integration.drq.networks import DrQSACActor
from sb3_integration.drq.policies import DrQSACPolicy
from sb3_integration.td3_update import no_grad_for, own_parameters, polyak_update_foreach


class DrQSAC(_DrQAlgorithmMixin, SAC):  # type: ignore[misc]  # DrQCritic is no ContinuousCritic
    """SAC with DrQ augmentation and encoder handling; everything else is SB3's ``SAC``.

    The next action and its log-probability come from the online actor on the online encoder's
    (detached) features of the augmented next observations; the target Q from the full critic
    target (encoder included), as SB3's SAC does with its own networks.

    :param policy: ``DrQSACPolicy`` (alias ``"DrQPolicy"``) or a subclass.
    :param image_pad: random-shift padding in pixels (4); ``0`` disables augmentation.
    :param reference_update: ``True`` runs the update as before the fast one, as :class:`DrQTD3`.
    Other parameters as :class:`stable_baselines3.SAC`.
    """

    _drq_name = "DrQSAC"
    _drq_policy_class = DrQSACPolicy
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "DrQPolicy": DrQSACPolicy,
        "CnnPolicy": DrQSACPolicy,
    }
    policy: DrQSACPolicy
    actor: DrQSACActor

    def _policy_sample(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Reparameterised action and log-prob ``(N, 1)`` from detached features."""
        actions_pi, log_prob = self.actor.action_log_prob_features(features.detach())
        return actions_pi, log_prob.reshape(-1, 1)

    def _target_q(self, replay_data: ReplayBufferSamples, next_obs: th.Tensor, ent_coef: th.Tensor) -> th.Tensor:
        """Soft TD target from (already augmented) next observations; reads the discount now.

        ``y = r + (1 - d) * discount * (min_i Q'_i(s', a') - alpha * log pi(a' | s'))`` with
        ``a' ~ pi(. | encoder(s'))`` (online encoder and actor) and ``Q'`` the full critic target.
        """
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob_features(self.critic.encode(next_obs))
            next_q_values = _min_q(self.critic_target(next_obs, next_actions))
            next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
            return self._td_target(replay_data, next_q_values)

    def _critic_loss(self, features: th.Tensor, actions: th.Tensor, target_q_values: th.Tensor) -> th.Tensor:
        """``0.5 * sum_i MSE(Q_i(f, a), y)``, as SB3's SAC."""
        return 0.5 * super()._critic_loss(features, actions, target_q_values)

    def _actor_loss(
        self, features: th.Tensor, actions_pi: th.Tensor, log_prob: th.Tensor, ent_coef: th.Tensor
    ) -> th.Tensor:
        """``mean(alpha * log pi - min_i Q_i(sg(f), a~))`` on detached features: no gradient reaches the encoder."""
        min_qf_pi = _min_q(self.critic.forward_features(features.detach(), actions_pi))
        return (ent_coef * log_prob - min_qf_pi).mean()

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """``gradient_steps`` SAC updates on augmented batches, step by step as SB3's ``SAC.train``.

        Per step: sample, shift ``s`` and ``s'`` independently, encode ``f = encoder(aug(s))``
        once, draw ``a~, log pi`` on ``sg(f)``; if ``alpha`` is learnt, one step on
        ``-mean(log alpha * (log pi + target_entropy))``; then one critic step
        (:meth:`_critic_loss` against :meth:`_target_q`), one actor step (:meth:`_actor_loss`, on
        the updated critic) and, every ``target_update_interval`` steps, the Polyak update of the
        critic target (encoder included).
        """
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)
        self._prepare_optimizers(optimizers)

        ent_coef_losses, ent_coefs = [], []
        actor_losses, critic_losses = [], []
        critic_only = own_parameters(self.critic, self.actor)  # no weight gradients for them in the actor step

        for gradient_step in range(gradient_steps):
            replay_data = self._sample_batch(batch_size)
            if self.use_sde:
                self.actor.reset_noise()

            obs, next_obs = self._augment_batch(replay_data)
            features = self.critic.encode(obs)

            actions_pi, log_prob = self._policy_sample(features)

            ent_coef_loss = None
            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())
                assert isinstance(self.target_entropy, float)
                ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
            else:
                ent_coef = self.ent_coef_tensor
            ent_coefs.append(ent_coef.item())

            if ent_coef_loss is not None and self.ent_coef_optimizer is not None:
                ent_coef_losses.append(_optimizer_step(self.ent_coef_optimizer, ent_coef_loss))

            target_q_values = self._target_q(replay_data, next_obs, ent_coef)

            critic_loss = self._critic_loss(features, replay_data.actions, target_q_values)
            critic_losses.append(_optimizer_step(self.critic.optimizer, critic_loss))

            with no_grad_for(critic_only):
                actor_loss = self._actor_loss(features, actions_pi, log_prob, ent_coef)
                actor_losses.append(_optimizer_step(self.actor.optimizer, actor_loss))

            if gradient_step % self.target_update_interval == 0:
                polyak_update_foreach(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(ent_coefs))
        self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        if len(ent_coef_losses) > 0:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))
