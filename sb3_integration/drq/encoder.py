"""The DrQ-v2 convolutional encoder, its weight initialisation, and the trunk that follows it."""

from __future__ import annotations

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

DEFAULT_FEATURE_DIM = 50  # DrQ-v2 feature_dim: the trunk's output size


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
    """Output length of an unpadded convolution: ``(size - kernel) // stride + 1``."""
    return (size - kernel) // stride + 1


class DrQEncoder(BaseFeaturesExtractor):
    """DrQ-v2 convolutional encoder: ``obs / 255 - 0.5`` then ``n_layers`` 3x3 convs + ReLU.

    :param observation_space: channels-first image space ``(C, H, W)`` with pixel values in
        ``[0, 255]`` (uint8 or float).
    :param n_filters: channels of every conv layer (32 in DrQ-v2).
    :param n_layers: number of conv layers (4 in DrQ-v2); the first has stride 2, the rest 1.
    :param kernel_size: square kernel size (3 in DrQ-v2).
    :raises ValueError: if the space is not 3-D or the image is too small for the layers.

    ``features_dim`` is ``n_filters * H' * W'`` with ``H'``, ``W'`` the last layer's output size
    (``output_hw``); all weights are DrQ-v2-initialised (:func:`drq_weight_init`).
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
        self.channels_last = False
        self.apply(drq_weight_init)

    def to_channels_last(self) -> DrQEncoder:
        """Convolution weights in channels-last memory format, in place (the same values and Parameter
        objects): oneDNN's faster CPU kernels; :meth:`forward` then keeps every activation channels-last."""
        self.to(memory_format=th.channels_last)  # type: ignore[call-overload]  # torch's overloads omit it
        self.channels_last = True
        return self

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """Flattened features ``(N, features_dim)`` of pixel observations in ``[0, 255]``."""
        # The only place where pixels are scaled: [0, 255] -> [-0.5, 0.5].
        if not self.channels_last:
            x = observations.float() / 255.0 - 0.5
            return self.convnet(x).flatten(start_dim=1)
        # The same two roundings on the same values, one temporary fewer; then the last convolution's output
        # in (N, C, H, W) order before its ReLU, so that the flattening is a view and the gradient reaching
        # the ReLU has the layout of its output.
        x = th.div(observations.float().contiguous(memory_format=th.channels_last), 255.0).sub_(0.5)
        x = self.convnet[:-1](x).contiguous()
        return self.convnet[-1](x).flatten(start_dim=1)


def make_trunk(features_dim: int, feature_dim: int) -> nn.Sequential:
    """DrQ-v2 trunk: ``Linear(features_dim, feature_dim) -> LayerNorm -> Tanh``."""
    return nn.Sequential(nn.Linear(features_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())
