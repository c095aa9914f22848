"""DrQ-v2-style pixel learners for Stable-Baselines3: encoder, random-shift augmentation, TD3/SAC.

What DrQ-v2 (Yarats et al., 2021) does, and where each piece lives here:

* :class:`DrQEncoder` -- 4 conv layers (32 channels, 3x3, strides 2,1,1,1, ReLU after each) on
  ``obs / 255 - 0.5``; 84x84 input gives ``32 * 35 * 35 = 39200`` features. Orthogonal init
  (ReLU gain for convolutions) as in DrQ-v2.
* :func:`random_shift` / :class:`RandomShift` -- pad 4 (replicate), then an independent random
  integer shift per sample, resampled bilinearly with ``grid_sample(align_corners=False)``;
  identical to a random crop of the padded image.
* Actor and critic each have their own trunk ``Linear -> LayerNorm -> Tanh`` (``feature_dim`` 50)
  and MLP heads (``net_arch``, ``[1024, 1024]`` by default); twin Q heads.
* The convolutional encoder belongs to the critic (``policy.critic.features_extractor``) and is
  trained by the critic loss only. The actor holds an *unregistered* reference to the same
  encoder and always sees ``features.detach()``: the actor loss never reaches the encoder, and
  ``actor.parameters()`` (hence the actor optimiser and the actor Polyak update) never contains
  encoder weights.
* The critic target is a full copy (encoder + trunk + Q heads), Polyak-averaged with ``tau`` as
  SB3 does; for TD3 the actor target (trunk + MLP) reads the critic target's encoder.

Why algorithm subclasses are needed (:class:`DrQTD3`, :class:`DrQSAC`): SB3's ``TD3.train`` /
``SAC.train`` pass the raw replay observations to ``actor``, ``actor_target``, ``critic`` and
``critic_target`` separately, so a policy alone can neither apply one augmentation per batch
shared by the critic and actor updates (it would be re-drawn at every call), nor augment the
target computation (target networks are always in eval mode), nor encode the batch only once.
The subclasses override ``train()`` only: they augment ``observations`` and
``next_observations`` of each sampled batch (independent draws, as DrQ-v2), encode once, and
otherwise follow SB3's update line by line (same losses, logging keys, policy delay, Polyak
updates, n-step ``discounts`` read from every batch, ``self.gamma`` read at every step).
Acting (``predict``, ``collect_rollouts``) never augments.

The policies also run under plain ``TD3`` / ``SAC`` (correct detaching, no augmentation), which is
useful for ablations; use ``DrQTD3`` / ``DrQSAC`` for DrQ.

Observations are expected channels-first, pixel values in ``[0, 255]`` (normally ``uint8``,
e.g. ``(9, 84, 84)`` for 3 stacked RGB frames). The replay buffer keeps ``uint8``; batches are
converted to float on the fly. SB3's own ``/255`` (``normalize_images``) is switched off so that
the scaling happens exactly once, inside the encoder.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.common.type_aliases import ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.sac import SAC
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN, SACPolicy
from stable_baselines3.sac.policies import Actor as SB3SACActor
from stable_baselines3.td3 import TD3
from stable_baselines3.td3.policies import Actor as SB3TD3Actor
from stable_baselines3.td3.policies import TD3Policy
from torch import nn
from torch.nn import functional as F

__all__ = [
    "DrQEncoder",
    "RandomShift",
    "random_shift",
    "drq_weight_init",
    "DrQCritic",
    "DrQTD3Actor",
    "DrQSACActor",
    "DrQTD3Policy",
    "DrQSACPolicy",
    "DrQTD3",
    "DrQSAC",
]

DEFAULT_NET_ARCH = [1024, 1024]  # DrQ-v2 hidden_dim 1024, two hidden layers; paper Table 1
DEFAULT_FEATURE_DIM = 50  # DrQ-v2 feature_dim


# --------------------------------------------------------------------------------------------
# Augmentation
# --------------------------------------------------------------------------------------------
def random_shift(
    x: th.Tensor,
    pad: int = 4,
    generator: th.Generator | None = None,
    shifts: th.Tensor | None = None,
) -> th.Tensor:
    """Random-shift augmentation of a batch of images ``(N, C, H, W)``.

    The batch is padded by ``pad`` pixels on every side with replicate padding, then every sample
    is translated by its own integer offset in ``[0, 2 * pad]`` (x and y drawn independently) and
    resampled with bilinear ``grid_sample`` (``align_corners=False``). The sampling points fall
    exactly on pixel centres of the padded image, so the result equals the ``H x W`` crop of the
    padded image whose top-left corner is ``(shift_y, shift_x)`` (up to float rounding).

    :param x: images, any dtype (converted to float32 if not floating); pixel scale is kept.
    :param pad: padding / maximum shift in pixels; ``0`` returns ``x`` as float unchanged.
    :param generator: optional ``torch.Generator`` for reproducible shifts.
    :param shifts: optional explicit integer shifts ``(N, 2)`` as ``(shift_x, shift_y)`` in
        ``[0, 2 * pad]``; when given, nothing random is drawn.
    :return: float tensor of the same shape as ``x``.
    """
    if x.dim() != 4:
        raise ValueError(f"random_shift expects (N, C, H, W) images, got shape {tuple(x.shape)}")
    if not th.is_floating_point(x):
        x = x.float()
    if pad < 0:
        raise ValueError(f"pad must be >= 0, got {pad}")
    if pad == 0:
        return x
    n, _, h, w = x.shape
    if shifts is None:
        gen_device = generator.device if generator is not None else x.device
        shifts = th.randint(0, 2 * pad + 1, (n, 2), generator=generator, device=gen_device)
    shifts = shifts.to(device=x.device, dtype=x.dtype)
    if shifts.shape != (n, 2):
        raise ValueError(f"shifts must have shape ({n}, 2), got {tuple(shifts.shape)}")

    padded = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    padded_h, padded_w = h + 2 * pad, w + 2 * pad
    # With align_corners=False, pixel i of a size-P axis has its centre at (2 i + 1) / P - 1.
    # Output pixel j of sample b reads padded pixel j + shift_b.
    cols = th.arange(w, device=x.device, dtype=x.dtype)
    rows = th.arange(h, device=x.device, dtype=x.dtype)
    grid_x = (2.0 * (cols[None, :] + shifts[:, 0:1]) + 1.0) / padded_w - 1.0  # (N, W)
    grid_y = (2.0 * (rows[None, :] + shifts[:, 1:2]) + 1.0) / padded_h - 1.0  # (N, H)
    grid_x, grid_y = th.broadcast_tensors(grid_x[:, None, :], grid_y[:, :, None])  # (N, H, W) each
    grid = th.stack((grid_x, grid_y), dim=-1)  # (N, H, W, 2), last dim = (x, y)
    return F.grid_sample(padded, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class RandomShift(nn.Module):
    """``nn.Module`` wrapper of :func:`random_shift` (so hooks can observe it).

    Non-image inputs (anything that is not 4-D) pass through unchanged, so the same algorithm
    class also runs on flat state observations.
    """

    def __init__(self, pad: int = 4):
        super().__init__()
        if pad < 0:
            raise ValueError(f"pad must be >= 0, got {pad}")
        self.pad = int(pad)

    def forward(self, x: th.Tensor) -> th.Tensor:
        if x.dim() != 4 or self.pad == 0:
            return x if th.is_floating_point(x) else x.float()
        return random_shift(x, self.pad)

    def extra_repr(self) -> str:
        return f"pad={self.pad}"


# --------------------------------------------------------------------------------------------
# Networks
# --------------------------------------------------------------------------------------------
def drq_weight_init(module: nn.Module) -> None:
    """DrQ-v2 initialisation: orthogonal weights, zero biases; ReLU gain for convolutions."""
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, (nn.Conv2d, nn.ConvTranspose2d)):
        nn.init.orthogonal_(module.weight, gain=nn.init.calculate_gain("relu"))
        if module.bias is not None:
            nn.init.zeros_(module.bias)


def _conv_out(size: int, kernel: int, stride: int) -> int:
    return (size - kernel) // stride + 1


class DrQEncoder(BaseFeaturesExtractor):
    """DrQ-v2 convolutional encoder: ``obs / 255 - 0.5`` then ``n_layers`` 3x3 convs + ReLU.

    :param observation_space: channels-first image space ``(C, H, W)`` with pixel values in
        ``[0, 255]`` (uint8 or float).
    :param n_filters: channels of every conv layer (32 in DrQ-v2).
    :param n_layers: number of conv layers (4 in DrQ-v2); the first has stride 2, the rest 1.
    :param kernel_size: square kernel size (3 in DrQ-v2).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        n_filters: int = 32,
        n_layers: int = 4,
        kernel_size: int = 3,
    ):
        shape = observation_space.shape
        if shape is None or len(shape) != 3:
            raise ValueError(f"DrQEncoder needs a channels-first (C, H, W) image space, got shape {shape}")
        if n_layers < 1:
            raise ValueError("n_layers must be >= 1")
        channels, height, width = (int(s) for s in shape)
        out_h, out_w = height, width
        for i in range(n_layers):
            stride = 2 if i == 0 else 1
            out_h, out_w = _conv_out(out_h, kernel_size, stride), _conv_out(out_w, kernel_size, stride)
        if out_h < 1 or out_w < 1:
            raise ValueError(f"image {height}x{width} is too small for {n_layers} conv layers")
        super().__init__(observation_space, features_dim=n_filters * out_h * out_w)

        layers: list[nn.Module] = []
        in_channels = channels
        for i in range(n_layers):
            layers.append(nn.Conv2d(in_channels, n_filters, kernel_size, stride=2 if i == 0 else 1))
            layers.append(nn.ReLU())
            in_channels = n_filters
        self.convnet = nn.Sequential(*layers)
        self.output_hw = (out_h, out_w)
        self.apply(drq_weight_init)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        # The only place where pixels are scaled: [0, 255] -> [-0.5, 0.5].
        x = observations.float() / 255.0 - 0.5
        return self.convnet(x).flatten(start_dim=1)


def make_trunk(features_dim: int, feature_dim: int) -> nn.Sequential:
    """DrQ-v2 trunk: ``Linear(features_dim, feature_dim) -> LayerNorm -> Tanh``."""
    return nn.Sequential(nn.Linear(features_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())


class _EncoderRef:
    """Holds a module without registering it as a submodule of its owner."""

    __slots__ = ("module",)

    def __init__(self, module: nn.Module | None):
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
        action_space: spaces.Box,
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
        qvalue_input = th.cat([self.trunk(features), actions], dim=1)
        return tuple(q_net(qvalue_input) for q_net in self.q_networks)

    def q1_forward_features(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return self.q_networks[0](th.cat([self.trunk(features), actions], dim=1))

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        return self.forward_features(self.encode(obs), actions)

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        with th.no_grad():
            features = self.encode(obs)
        return self.q1_forward_features(features, actions)


class _DetachedEncoderMixin:
    """Gives an actor read access to an encoder it neither owns nor trains, and its own trunk."""

    _encoder_ref: _EncoderRef

    def _attach_encoder_and_trunk(self, encoder: nn.Module | None, features_dim: int, feature_dim: int) -> None:
        """End of an actor's ``__init__``: keep an unregistered reference to ``encoder``, add the
        trunk (``features_dim`` encoder features -> ``feature_dim``) and DrQ-v2-initialise the actor.

        Orthogonal init on Linear layers only (gSDE's ``log_std`` parameter keeps its own init).
        """
        self._encoder_ref = _EncoderRef(encoder)
        self.encoder_features_dim = features_dim
        self.feature_dim = feature_dim
        self.trunk = make_trunk(features_dim, feature_dim)
        self.apply(drq_weight_init)  # type: ignore[attr-defined]

    @property
    def encoder(self) -> nn.Module:
        module = self._encoder_ref.module
        if module is None:
            raise RuntimeError("this actor has no encoder attached; build it through a DrQ policy")
        return module

    def encode_detached(self, obs: th.Tensor) -> th.Tensor:
        with th.no_grad():
            return self.extract_features(obs, self.encoder)  # type: ignore[attr-defined]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()  # type: ignore[misc]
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
        encoder: nn.Module | None = None,
    ):
        # SB3's actor builds ``mu`` on ``features_dim`` inputs: here that is the trunk output.
        super().__init__(
            observation_space,
            action_space,
            net_arch=net_arch,
            features_extractor=None,  # type: ignore[arg-type]
            features_dim=feature_dim,
            activation_fn=activation_fn,
            normalize_images=normalize_images,
        )
        self._attach_encoder_and_trunk(encoder, features_dim, feature_dim)

    def forward_features(self, features: th.Tensor) -> th.Tensor:
        """Action in ``[-1, 1]`` from encoder features; the features are detached first."""
        return self.mu(self.trunk(features.detach()))

    def forward(self, obs: th.Tensor) -> th.Tensor:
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
        encoder: nn.Module | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            net_arch=net_arch,
            features_extractor=None,  # type: ignore[arg-type]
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
        latent_pi = self.latent_pi(self.trunk(features.detach()))
        mean_actions = self.mu(latent_pi)
        if self.use_sde:
            return mean_actions, self.log_std, dict(latent_sde=latent_pi)
        log_std = th.clamp(self.log_std(latent_pi), LOG_STD_MIN, LOG_STD_MAX)  # type: ignore[operator]
        return mean_actions, log_std, {}

    def get_action_dist_params(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        return self.get_action_dist_params_features(self.encode_detached(obs))

    def action_log_prob_features(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        mean_actions, log_std, kwargs = self.get_action_dist_params_features(features)
        return self.action_dist.log_prob_from_params(mean_actions, log_std, **kwargs)


# --------------------------------------------------------------------------------------------
# Policies
# --------------------------------------------------------------------------------------------
def _check_normalize_images(normalize_images: bool) -> None:
    if normalize_images:
        raise ValueError(
            "DrQ policies scale pixels inside DrQEncoder (obs / 255 - 0.5); pass normalize_images=False "
            "(the default) so that SB3 does not divide by 255 a second time."
        )


class _DrQPolicyMixin:
    """What :class:`DrQTD3Policy` and :class:`DrQSACPolicy` share (put before SB3's policy class).

    Constructor defaults (``net_arch``, no SB3 image scaling, separate feature extractors), the
    critic, the actor on the critic's encoder, the critic target and the two optimisers.
    ``_actor_class`` is the actor built by :meth:`make_actor`; ``_extra_actor_kwargs`` adds the
    algorithm-specific actor arguments.
    """

    _actor_class: ClassVar[type[DrQTD3Actor] | type[DrQSACActor]]
    feature_dim: int

    def __init__(
        self,
        *args: Any,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        normalize_images: bool = False,
        feature_dim: int = DEFAULT_FEATURE_DIM,
        **kwargs: Any,
    ):
        _check_normalize_images(normalize_images)
        # Read by _build(), which the SB3 policy's __init__ calls.
        self.feature_dim = int(feature_dim)
        super().__init__(  # type: ignore[call-arg]
            *args,
            net_arch=list(DEFAULT_NET_ARCH) if net_arch is None else net_arch,
            normalize_images=False,
            share_features_extractor=False,
            **kwargs,
        )

    def _make_optimizer(self, module: nn.Module, lr_schedule: Schedule) -> th.optim.Optimizer:
        return self.optimizer_class(  # type: ignore[attr-defined]
            module.parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **self.optimizer_kwargs,  # type: ignore[attr-defined]
        )

    def _build(self, lr_schedule: Schedule) -> None:
        self.critic = self.make_critic()
        self.critic_target = self.make_critic()
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.actor = self.make_actor(encoder=self.critic.features_extractor)

        # The actor's parameters exclude the encoder, which only the critic optimiser updates.
        self.actor.optimizer = self._make_optimizer(self.actor, lr_schedule)
        self.critic.optimizer = self._make_optimizer(self.critic, lr_schedule)
        self.critic_target.set_training_mode(False)

    def _extra_actor_kwargs(self) -> dict[str, Any]:
        return {}

    def make_actor(
        self, features_extractor: BaseFeaturesExtractor | None = None, encoder: nn.Module | None = None
    ) -> DrQTD3Actor | DrQSACActor:
        encoder = encoder if encoder is not None else features_extractor
        if encoder is None:
            raise ValueError("a DrQ actor needs the critic's encoder")
        return self._actor_class(
            observation_space=self.observation_space,  # type: ignore[attr-defined]
            action_space=self.action_space,  # type: ignore[attr-defined]
            net_arch=self.actor_kwargs["net_arch"],  # type: ignore[attr-defined]
            features_dim=int(encoder.features_dim),  # type: ignore[arg-type]
            activation_fn=self.activation_fn,  # type: ignore[attr-defined]
            normalize_images=False,
            feature_dim=self.feature_dim,
            encoder=encoder,
            **self._extra_actor_kwargs(),
        ).to(self.device)  # type: ignore[attr-defined]

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> DrQCritic:
        if features_extractor is None:
            features_extractor = self.make_features_extractor()  # type: ignore[attr-defined]
        return DrQCritic(
            observation_space=self.observation_space,  # type: ignore[attr-defined]
            action_space=self.action_space,  # type: ignore[attr-defined]
            net_arch=self.critic_kwargs["net_arch"],  # type: ignore[attr-defined]
            features_extractor=features_extractor,
            features_dim=features_extractor.features_dim,
            activation_fn=self.activation_fn,  # type: ignore[attr-defined]
            normalize_images=False,
            n_critics=self.critic_kwargs["n_critics"],  # type: ignore[attr-defined]
            feature_dim=self.feature_dim,
        ).to(self.device)  # type: ignore[attr-defined]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()  # type: ignore[misc]
        data.pop("share_features_extractor", None)
        data["feature_dim"] = self.feature_dim
        return data


class DrQTD3Policy(_DrQPolicyMixin, TD3Policy):
    """TD3 policy with the DrQ-v2 architecture (see module docstring).

    :param net_arch: hidden sizes of the actor and critic MLPs after the trunk (list, or dict with
        ``pi`` / ``qf``); default ``[1024, 1024]``.
    :param features_extractor_class: encoder class; default :class:`DrQEncoder`. A
        ``FlattenExtractor`` gives the same actor/critic design on state vectors.
    :param feature_dim: trunk output size (50 in DrQ-v2).
    :param normalize_images: must stay ``False``: the encoder scales pixels itself.
    Other parameters as :class:`stable_baselines3.td3.policies.TD3Policy`.
    """

    _actor_class = DrQTD3Actor
    actor: DrQTD3Actor  # type: ignore[assignment]
    actor_target: DrQTD3Actor  # type: ignore[assignment]
    critic: DrQCritic  # type: ignore[assignment]
    critic_target: DrQCritic  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = DrQEncoder,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = False,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        feature_dim: int = DEFAULT_FEATURE_DIM,
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            n_critics=n_critics,
            feature_dim=feature_dim,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        # The actor target reads the critic target's encoder.
        self.actor_target = self.make_actor(encoder=self.critic_target.features_extractor)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.actor_target.set_training_mode(False)


class DrQSACPolicy(_DrQPolicyMixin, SACPolicy):
    """SAC policy with the DrQ-v2 architecture (see module docstring).

    Same extra parameters as :class:`DrQTD3Policy`; the others as
    :class:`stable_baselines3.sac.policies.SACPolicy`.
    """

    _actor_class = DrQSACActor
    actor: DrQSACActor  # type: ignore[assignment]
    critic: DrQCritic  # type: ignore[assignment]
    critic_target: DrQCritic  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        use_sde: bool = False,
        log_std_init: float = -3,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        features_extractor_class: type[BaseFeaturesExtractor] = DrQEncoder,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = False,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        feature_dim: int = DEFAULT_FEATURE_DIM,
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            use_sde=use_sde,
            log_std_init=log_std_init,
            use_expln=use_expln,
            clip_mean=clip_mean,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            n_critics=n_critics,
            feature_dim=feature_dim,
        )

    def _extra_actor_kwargs(self) -> dict[str, Any]:
        return {key: self.actor_kwargs[key] for key in ("use_sde", "log_std_init", "use_expln", "clip_mean")}


# --------------------------------------------------------------------------------------------
# Algorithms
# --------------------------------------------------------------------------------------------
def _discounts(replay_data: ReplayBufferSamples, gamma: float) -> th.Tensor | float:
    # n-step buffers return per-sample discounts (gamma ** steps, computed at sampling time from
    # the buffer's current gamma); otherwise the algorithm's current gamma. Never cached.
    return replay_data.discounts if replay_data.discounts is not None else gamma


def _min_q(q_values: tuple[th.Tensor, ...]) -> th.Tensor:
    """Element-wise minimum over the Q heads, shape ``(N, 1)``."""
    return th.min(th.cat(q_values, dim=1), dim=1, keepdim=True)[0]


def _optimizer_step(optimizer: th.optim.Optimizer, loss: th.Tensor) -> float:
    """One gradient step on ``loss``; returns its value for logging."""
    value = loss.item()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return value


class _DrQAlgorithmMixin:
    """What :class:`DrQTD3` and :class:`DrQSAC` share (put before SB3's algorithm class).

    The ``image_pad`` option and the :class:`RandomShift` module (not saved), the policy type
    check, and the pieces of the train step that do not depend on the algorithm: augmenting a
    batch, the TD target with the current discount, the twin-Q regression loss.
    """

    _drq_name: ClassVar[str]
    _drq_policy_class: ClassVar[type[DrQTD3Policy] | type[DrQSACPolicy]]
    critic: DrQCritic

    def __init__(
        self,
        policy: str | type[DrQTD3Policy] | type[DrQSACPolicy],
        env: Any,
        *args: Any,
        image_pad: int = 4,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        super().__init__(policy, env, *args, _init_setup_model=False, **kwargs)  # type: ignore[call-arg]
        self.image_pad = int(image_pad)
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()  # type: ignore[misc]
        policy = self.policy  # type: ignore[attr-defined]
        if not isinstance(policy, self._drq_policy_class):
            raise TypeError(f"{self._drq_name} needs a {self._drq_policy_class.__name__}, got {type(policy).__name__}")
        self.augmentation = RandomShift(getattr(self, "image_pad", 4))

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "augmentation"]  # type: ignore[misc]

    def _augment(self, obs: th.Tensor) -> th.Tensor:
        return self.augmentation(obs)

    def _augment_batch(self, replay_data: ReplayBufferSamples) -> tuple[th.Tensor, th.Tensor]:
        """Independent random shifts for obs and next_obs (DrQ-v2); uint8 -> float here."""
        return self._augment(replay_data.observations), self._augment(replay_data.next_observations)

    def _td_target(self, replay_data: ReplayBufferSamples, next_q_values: th.Tensor) -> th.Tensor:
        """``r + (1 - done) * discount * next_q``; reads the discount (``self.gamma``) now."""
        discounts = _discounts(replay_data, self.gamma)  # type: ignore[attr-defined]
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values

    def _critic_loss(self, features: th.Tensor, actions: th.Tensor, target_q_values: th.Tensor) -> th.Tensor:
        current_q_values = self.critic.forward_features(features, actions)
        loss = sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
        assert isinstance(loss, th.Tensor)
        return loss


class DrQTD3(_DrQAlgorithmMixin, TD3):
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
    Other parameters as :class:`stable_baselines3.TD3`.
    """

    _drq_name = "DrQTD3"
    _drq_policy_class = DrQTD3Policy
    policy_aliases: ClassVar[dict[str, type[TD3Policy]]] = {  # type: ignore[assignment]
        "DrQPolicy": DrQTD3Policy,
        "CnnPolicy": DrQTD3Policy,
    }
    policy: DrQTD3Policy
    actor: DrQTD3Actor  # type: ignore[assignment]
    actor_target: DrQTD3Actor  # type: ignore[assignment]
    critic: DrQCritic  # type: ignore[assignment]
    critic_target: DrQCritic  # type: ignore[assignment]

    def __init__(
        self,
        policy: str | type[DrQTD3Policy],
        env: Any,
        *args: Any,
        image_pad: int = 4,
        drqv2_update: bool = False,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        super().__init__(policy, env, *args, image_pad=image_pad, _init_setup_model=False, **kwargs)
        self.drqv2_update = bool(drqv2_update)
        if _init_setup_model:
            self._setup_model()

    def _target_noise(self, actions: th.Tensor) -> th.Tensor:
        noise = th.randn_like(actions) * self.target_policy_noise
        return noise.clamp(-self.target_noise_clip, self.target_noise_clip)

    def _target_q(self, replay_data: ReplayBufferSamples, next_obs: th.Tensor) -> th.Tensor:
        """TD target from (already augmented) next observations; reads the discount now."""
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
        """Actor loss on detached features: no gradient ever reaches the encoder."""
        features = features.detach()
        actions_pi = self.actor.forward_features(features)
        if self.drqv2_update:
            actions_pi = (actions_pi + self._target_noise(actions_pi)).clamp(-1, 1)
            return -_min_q(self.critic.forward_features(features, actions_pi)).mean()
        return -self.critic.q1_forward_features(features, actions_pi).mean()

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])

        actor_losses, critic_losses = [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            obs, next_obs = self._augment_batch(replay_data)

            target_q_values = self._target_q(replay_data, next_obs)

            features = self.critic.encode(obs)  # encoded once, with gradient for the critic
            critic_loss = self._critic_loss(features, replay_data.actions, target_q_values)
            critic_losses.append(_optimizer_step(self.critic.optimizer, critic_loss))

            if self._n_updates % self.policy_delay == 0:
                actor_losses.append(_optimizer_step(self.actor.optimizer, self._actor_loss(features)))

                # critic -> critic_target covers encoder + trunk + heads; the actor's parameters
                # exclude the (shared) encoder, so nothing is averaged twice.
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if len(actor_losses) > 0:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))


class DrQSAC(_DrQAlgorithmMixin, SAC):
    """SAC with DrQ augmentation and encoder handling; everything else is SB3's ``SAC``.

    The next action and its log-probability come from the online actor on the online encoder's
    (detached) features of the augmented next observations; the target Q from the full critic
    target (encoder included), as SB3's SAC does with its own networks.

    :param policy: ``DrQSACPolicy`` (alias ``"DrQPolicy"``) or a subclass.
    :param image_pad: random-shift padding in pixels (4); ``0`` disables augmentation.
    Other parameters as :class:`stable_baselines3.SAC`.
    """

    _drq_name = "DrQSAC"
    _drq_policy_class = DrQSACPolicy
    policy_aliases: ClassVar[dict[str, type[SACPolicy]]] = {  # type: ignore[assignment]
        "DrQPolicy": DrQSACPolicy,
        "CnnPolicy": DrQSACPolicy,
    }
    policy: DrQSACPolicy
    actor: DrQSACActor  # type: ignore[assignment]
    critic: DrQCritic  # type: ignore[assignment]
    critic_target: DrQCritic  # type: ignore[assignment]

    def __init__(
        self,
        policy: str | type[DrQSACPolicy],
        env: Any,
        *args: Any,
        image_pad: int = 4,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        super().__init__(policy, env, *args, image_pad=image_pad, _init_setup_model=_init_setup_model, **kwargs)

    def _policy_sample(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Reparameterised action and log-prob from detached features."""
        actions_pi, log_prob = self.actor.action_log_prob_features(features.detach())
        return actions_pi, log_prob.reshape(-1, 1)

    def _target_q(self, replay_data: ReplayBufferSamples, next_obs: th.Tensor, ent_coef: th.Tensor) -> th.Tensor:
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob_features(self.critic.encode(next_obs))
            next_q_values = _min_q(self.critic_target(next_obs, next_actions))
            next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
            return self._td_target(replay_data, next_q_values)

    def _critic_loss(self, features: th.Tensor, actions: th.Tensor, target_q_values: th.Tensor) -> th.Tensor:
        return 0.5 * super()._critic_loss(features, actions, target_q_values)

    def _actor_loss(
        self, features: th.Tensor, actions_pi: th.Tensor, log_prob: th.Tensor, ent_coef: th.Tensor
    ) -> th.Tensor:
        """Actor loss on detached features: no gradient ever reaches the encoder."""
        min_qf_pi = _min_q(self.critic.forward_features(features.detach(), actions_pi))
        return (ent_coef * log_prob - min_qf_pi).mean()

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)

        ent_coef_losses, ent_coefs = [], []
        actor_losses, critic_losses = [], []

        for gradient_step in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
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

            actor_loss = self._actor_loss(features, actions_pi, log_prob, ent_coef)
            actor_losses.append(_optimizer_step(self.actor.optimizer, actor_loss))

            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(ent_coefs))
        self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        if len(ent_coef_losses) > 0:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))
