"""DrQ-v2 policies for SB3's TD3 and SAC: the critic owns the encoder, the actors read it detached.

A policy builds, in this order (it fixes the initial weights for a given seed): the critic, the
critic target (a copy of the critic, encoder included), the actor on the critic's encoder, the
actor and critic optimisers, then for TD3 the actor target on the critic target's encoder.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.sac.policies import SACPolicy
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from sb3_integration.drq.encoder import DEFAULT_FEATURE_DIM, DrQEncoder
from sb3_integration.drq.networks import DrQCritic, DrQSACActor, DrQTD3Actor

DEFAULT_NET_ARCH = [1024, 1024]  # DrQ-v2 hidden_dim 1024, two hidden layers; paper Table 1


def _check_normalize_images(normalize_images: bool) -> None:
    """Refuse SB3's ``/ 255``: :class:`DrQEncoder` scales the pixels itself."""
    if normalize_images:
        raise ValueError(
            "DrQ policies scale pixels inside DrQEncoder (obs / 255 - 0.5); pass normalize_images=False "
            "(the default) so that SB3 does not divide by 255 a second time."
        )


class _DrQPolicyMixin(BasePolicy):
    """What :class:`DrQTD3Policy` and :class:`DrQSACPolicy` share (put before SB3's policy class).

    Constructor defaults (``net_arch``, :class:`DrQEncoder`, no SB3 image scaling, separate
    feature extractors), the critic, the actor on the critic's encoder, the critic target and the
    two optimisers. Each policy's :meth:`make_actor` builds its own actor class.
    """

    feature_dim: int
    # Set by SB3's TD3Policy / SACPolicy constructor.
    actor_kwargs: dict[str, Any]
    critic_kwargs: dict[str, Any]
    activation_fn: type[nn.Module]
    actor: DrQTD3Actor | DrQSACActor
    critic: DrQCritic
    critic_target: DrQCritic

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        *,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = DrQEncoder,
        normalize_images: bool = False,
        feature_dim: int = DEFAULT_FEATURE_DIM,
        **kwargs: Any,
    ):
        _check_normalize_images(normalize_images)
        # Read by _build(), which the SB3 policy's __init__ calls.
        self.feature_dim = int(feature_dim)
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=list(DEFAULT_NET_ARCH) if net_arch is None else net_arch,
            features_extractor_class=features_extractor_class,
            normalize_images=False,
            share_features_extractor=False,
            **kwargs,
        )

    def _make_optimizer(self, module: nn.Module, lr_schedule: Schedule) -> th.optim.Optimizer:
        """``optimizer_class`` on ``module.parameters()`` at the initial learning rate, as SB3."""
        return self.optimizer_class(
            module.parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **self.optimizer_kwargs,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        """Critic, critic target, actor on the critic's encoder, then the two optimisers."""
        self.critic = self.make_critic()
        self.critic_target = self.make_critic()
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.actor = self.make_actor(encoder=self.critic.features_extractor)

        # The actor's parameters exclude the encoder, which only the critic optimiser updates.
        self.actor.optimizer = self._make_optimizer(self.actor, lr_schedule)
        self.critic.optimizer = self._make_optimizer(self.critic, lr_schedule)
        self.critic_target.set_training_mode(False)

    def _actor_kwargs(
        self, features_extractor: BaseFeaturesExtractor | None, encoder: BaseFeaturesExtractor | None
    ) -> dict[str, Any]:
        """SB3's ``actor_kwargs`` (the gSDE ones included for SAC) plus the encoder and its sizes."""
        encoder = encoder if encoder is not None else features_extractor
        if encoder is None:
            raise ValueError("a DrQ actor needs the critic's encoder")
        return dict(self.actor_kwargs, features_dim=encoder.features_dim, feature_dim=self.feature_dim, encoder=encoder)

    def make_actor(
        self, features_extractor: BaseFeaturesExtractor | None = None, encoder: BaseFeaturesExtractor | None = None
    ) -> DrQTD3Actor | DrQSACActor:
        """The actor on ``encoder`` (``features_extractor``, SB3's name for it, if not given)."""
        raise NotImplementedError

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> DrQCritic:
        """A :class:`DrQCritic` on ``features_extractor``, or on a new encoder if ``None``."""
        if features_extractor is None:
            features_extractor = self.make_features_extractor()
        return DrQCritic(
            observation_space=self.observation_space,
            action_space=self.action_space,
            net_arch=self.critic_kwargs["net_arch"],
            features_extractor=features_extractor,
            features_dim=features_extractor.features_dim,
            activation_fn=self.activation_fn,
            normalize_images=False,
            n_critics=self.critic_kwargs["n_critics"],
            feature_dim=self.feature_dim,
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        """SB3's, without ``share_features_extractor`` (always off), with ``feature_dim``."""
        data = super()._get_constructor_parameters()
        data.pop("share_features_extractor", None)
        data["feature_dim"] = self.feature_dim
        return data


class DrQTD3Policy(_DrQPolicyMixin, TD3Policy):  # type: ignore[misc]  # DrQCritic is no ContinuousCritic
    """TD3 policy with the DrQ-v2 architecture (see :mod:`sb3_integration.drq`).

    :param net_arch: hidden sizes of the actor and critic MLPs after the trunk (list, or dict with
        ``pi`` / ``qf``); default ``[1024, 1024]``.
    :param features_extractor_class: encoder class; default :class:`DrQEncoder`. A
        ``FlattenExtractor`` gives the same actor/critic design on state vectors.
    :param feature_dim: trunk output size (50 in DrQ-v2).
    :param normalize_images: must stay ``False``: the encoder scales pixels itself.
    Other parameters as :class:`stable_baselines3.td3.policies.TD3Policy`; all arguments after
    ``lr_schedule`` are keyword-only.
    """

    actor: DrQTD3Actor
    actor_target: DrQTD3Actor

    def make_actor(
        self, features_extractor: BaseFeaturesExtractor | None = None, encoder: BaseFeaturesExtractor | None = None
    ) -> DrQTD3Actor:
        """A :class:`DrQTD3Actor` on ``encoder``."""
        return DrQTD3Actor(**self._actor_kwargs(features_extractor, encoder)).to(self.device)

    def _build(self, lr_schedule: Schedule) -> None:
        """The shared build, then the actor target: a copy of the actor on the critic target's encoder."""
        super()._build(lr_schedule)
        self.actor_target = self.make_actor(encoder=self.critic_target.features_extractor)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.actor_target.set_training_mode(False)


class DrQSACPolicy(_DrQPolicyMixin, SACPolicy):  # type: ignore[misc]  # DrQCritic is no ContinuousCritic
    """SAC policy with the DrQ-v2 architecture (see :mod:`sb3_integration.drq`).

    Same extra parameters as :class:`DrQTD3Policy`; the others (keyword-only) as
    :class:`stable_baselines3.sac.policies.SACPolicy`.
    """

    actor: DrQSACActor

    def make_actor(
        self, features_extractor: BaseFeaturesExtractor | None = None, encoder: BaseFeaturesExtractor | None = None
    ) -> DrQSACActor:
        """A :class:`DrQSACActor` on ``encoder``."""
        return DrQSACActor(**self._actor_kwargs(features_extractor, encoder)).to(self.device)
