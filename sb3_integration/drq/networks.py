"""The networks a DrQ policy builds: the twin-Q critic, which owns the encoder, and the TD3 / SAC actors.

The actors read the critic's encoder through an unregistered reference and always detach its
output, so neither the actor loss nor ``actor.parameters()`` (the actor optimiser, the actor
Polyak update, the actor's ``state_dict``) ever touches the encoder.
"""

from __future__ import annotations

from typing import Any, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN
from stable_baselines3.sac.policies import Actor as SB3SACActor
from stable_baselines3.td3.policies import Actor as SB3TD3Actor
from torch import nn

from sb3_integration.drq.encoder import DEFAULT_FEATURE_DIM, drq_weight_init, make_trunk


class _EncoderRef:
    """Holds a module without registering it as a submodule of its owner (a plain slot, not a Module)."""

    __slots__ = ("module",)

    def __init__(self, module: BaseFeaturesExtractor | None):
        self.module = module


class DrQCritic(BaseModel):
    """Twin Q critic: owns the encoder, a trunk and ``n_critics`` Q heads.

    ``forward(obs, actions)`` / ``q1_forward`` keep SB3's ``ContinuousCritic`` interface (and
    ``q1_forward`` does not backpropagate into the encoder, like SB3's); ``encode`` and
    ``forward_features`` / ``q1_forward_features`` let the DrQ train loops encode a batch once.
    """

    features_extractor: BaseFeaturesExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = False,
        n_critics: int = 2,
        feature_dim: int = DEFAULT_FEATURE_DIM,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
        )
        action_dim = get_action_dim(self.action_space)
        self.n_critics = n_critics
        self.feature_dim = feature_dim
        self.trunk = make_trunk(features_dim, feature_dim)
        self.trunk.apply(drq_weight_init)
        self.q_networks: list[nn.Module] = []
        for idx in range(n_critics):
            q_net = nn.Sequential(*create_mlp(feature_dim + action_dim, 1, net_arch, activation_fn))
            q_net.apply(drq_weight_init)
            self.add_module(f"qf{idx}", q_net)
            self.q_networks.append(q_net)

    def encode(self, obs: th.Tensor) -> th.Tensor:
        """Encoder output (with gradient) for raw observations (pixels in ``[0, 255]``).

        SB3's preprocessing runs with ``normalize_images=False``: it only casts to float (and
        one-hot encodes discrete spaces), the encoder does the pixel scaling.
        """
        return self.extract_features(obs, self.features_extractor)

    def forward_features(self, features: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """``Q_i(trunk(features), actions)`` for every head ``i``, each ``(N, 1)``."""
        qvalue_input = th.cat([self.trunk(features), actions], dim=1)
        return tuple(q_net(qvalue_input) for q_net in self.q_networks)

    def q1_forward_features(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The first head only, ``Q_1(trunk(features), actions)``."""
        return self.q_networks[0](th.cat([self.trunk(features), actions], dim=1))

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """All heads on raw observations (SB3's ``ContinuousCritic.forward``)."""
        return self.forward_features(self.encode(obs), actions)

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The first head on raw observations, encoder under ``no_grad`` (as SB3's ``q1_forward``)."""
        with th.no_grad():
            features = self.encode(obs)
        return self.q1_forward_features(features, actions)


class _DetachedEncoderMixin(BasePolicy):
    """Gives an actor read access to an encoder it neither owns nor trains, and its own trunk."""

    _encoder_ref: _EncoderRef

    def _attach_encoder_and_trunk(
        self, encoder: BaseFeaturesExtractor | None, features_dim: int, feature_dim: int
    ) -> None:
        """End of an actor's ``__init__``: keep an unregistered reference to ``encoder``, add the
        trunk (``features_dim`` encoder features -> ``feature_dim``) and DrQ-v2-initialise the actor.

        Orthogonal init on Linear layers only (gSDE's ``log_std`` parameter keeps its own init).
        """
        self._encoder_ref = _EncoderRef(encoder)
        self.encoder_features_dim = features_dim
        self.feature_dim = feature_dim
        self.trunk = make_trunk(features_dim, feature_dim)
        self.apply(drq_weight_init)

    @property
    def encoder(self) -> BaseFeaturesExtractor:
        """The critic's encoder this actor reads; ``RuntimeError`` if none was attached."""
        module = self._encoder_ref.module
        if module is None:
            raise RuntimeError("this actor has no encoder attached; build it through a DrQ policy")
        return module

    def encode_detached(self, obs: PyTorchObs) -> th.Tensor:
        """Encoder features of raw observations, computed under ``no_grad``."""
        with th.no_grad():
            return self.extract_features(obs, self.encoder)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        """SB3's, without the (unowned) encoder, with the encoder and trunk sizes."""
        data = super()._get_constructor_parameters()
        data.pop("features_extractor", None)
        data.update(features_dim=self.encoder_features_dim, feature_dim=self.feature_dim)
        return data


class DrQTD3Actor(_DetachedEncoderMixin, SB3TD3Actor):
    """Deterministic TD3 actor on detached encoder features: trunk + SB3's ``mu`` MLP (tanh)."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = False,
        feature_dim: int = DEFAULT_FEATURE_DIM,
        encoder: BaseFeaturesExtractor | None = None,
    ):
        # SB3's actor builds ``mu`` on ``features_dim`` inputs: here that is the trunk output.
        super().__init__(
            observation_space,
            action_space,
            net_arch=net_arch,
            features_extractor=None,  # type: ignore[arg-type]  # SB3 types it nn.Module, accepts None
            features_dim=feature_dim,
            activation_fn=activation_fn,
            normalize_images=normalize_images,
        )
        self._attach_encoder_and_trunk(encoder, features_dim, feature_dim)

    def forward_features(self, features: th.Tensor) -> th.Tensor:
        """Action in ``[-1, 1]`` from encoder features; the features are detached first."""
        return self.mu(self.trunk(features.detach()))

    def forward(self, obs: th.Tensor) -> th.Tensor:
        """``mu(trunk(encoder(obs)))`` with the encoder output detached."""
        return self.forward_features(self.encode_detached(obs))


class DrQSACActor(_DetachedEncoderMixin, SB3SACActor):
    """Squashed-Gaussian SAC actor on detached encoder features: trunk + SB3's heads."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        use_sde: bool = False,
        log_std_init: float = -3,
        full_std: bool = True,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        normalize_images: bool = False,
        feature_dim: int = DEFAULT_FEATURE_DIM,
        encoder: BaseFeaturesExtractor | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            net_arch=net_arch,
            features_extractor=None,  # type: ignore[arg-type]  # SB3 types it nn.Module, accepts None
            features_dim=feature_dim,
            activation_fn=activation_fn,
            use_sde=use_sde,
            log_std_init=log_std_init,
            full_std=full_std,
            use_expln=use_expln,
            clip_mean=clip_mean,
            normalize_images=normalize_images,
        )
        self._attach_encoder_and_trunk(encoder, features_dim, feature_dim)

    def get_action_dist_params_features(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        """Mean, log-std and gSDE keywords from encoder features (detached first), as SB3's
        ``get_action_dist_params``: without gSDE the log-std is clamped to ``[LOG_STD_MIN, LOG_STD_MAX]``.
        """
        latent_pi = self.latent_pi(self.trunk(features.detach()))
        mean_actions = self.mu(latent_pi)
        if self.use_sde:
            return mean_actions, self.log_std, dict(latent_sde=latent_pi)
        log_std_net = cast(nn.Linear, self.log_std)  # a Linear without gSDE (SB3 types it as gSDE's Parameter)
        log_std = th.clamp(log_std_net(latent_pi), LOG_STD_MIN, LOG_STD_MAX)
        return mean_actions, log_std, {}

    def get_action_dist_params(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        """:meth:`get_action_dist_params_features` on raw observations (the acting path)."""
        return self.get_action_dist_params_features(self.encode_detached(obs))

    def action_log_prob_features(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """A reparameterised squashed action and its log-probability ``(N,)`` from encoder features."""
        mean_actions, log_std, kwargs = self.get_action_dist_params_features(features)
        return self.action_dist.log_prob_from_params(mean_actions, log_std, **kwargs)
