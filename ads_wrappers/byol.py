"""BYOL (Grill et al., 2020): self-supervised fine-tuning of the cost encoder on demo frames.

The paper's appendix fine-tunes the ImageNet ResNet-50 on the expert demonstrations with BYOL
before computing OT costs with it. This module holds the reusable parts, in pure torch:

* :func:`augment`: BYOL's image augmentations on a batch of ``[0, 1]`` images, vectorised and driven
  by one ``torch.Generator`` (so a run is reproducible and resumable from the generator's state);
* :class:`BYOL`: online network (encoder, projector, predictor) and its EMA target (encoder,
  projector), with :meth:`BYOL.loss` and :meth:`BYOL.update_target`;
* :func:`byol_loss`, :func:`ema_update_`, :func:`target_decay`: the maths, one function each.

The training loop itself is ``examples/finetune_encoder.py``. The maths (one step):

.. code-block:: text

    x                  a batch of frames, B x 3 x H x W in [0, 1]
    v, v' = t(x), t'(x)                      two augmented views (t: blur always, t': blur 10 %, solarize 20 %)
    y  = f_theta(v)                          online encoder: ResNet-50 layer4, averaged over space (2048-d)
    z  = g_theta(y)                          online projector: MLP 2048 -> hidden -> 256
    p  = q_theta(z)                          predictor: MLP 256 -> hidden -> 256
    z'_xi = g_xi(f_xi(v'))                   target network (no gradient)
    l(p, z) = || p/|p| - z/|z| ||^2 = 2 - 2 cos(p, z)
    L = mean over the batch of  l(p(v), z_xi(v')) + l(p(v'), z_xi(v))     (symmetrised)
    theta <- optimiser step on dL/dtheta
    xi    <- tau_k xi + (1 - tau_k) theta,   tau_k = 1 - (1 - tau_base) (cos(pi k / K) + 1) / 2

BatchNorm buffers (running statistics) of the target are copied from the online network at each
update rather than averaged (they are not trained parameters).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable
from typing import TypedDict

import torch
import torch.nn.functional as F
from torch import nn

from ads_wrappers.encoders import IMAGENET_MEAN, IMAGENET_STD, RESNET50_FEATURE_CHANNELS

__all__ = [
    "BYOL",
    "VIEW1",
    "VIEW2",
    "View",
    "augment",
    "byol_loss",
    "ema_update_",
    "mlp_head",
    "target_decay",
]


class View(TypedDict):
    """The probabilities that tell one of BYOL's two views from the other (keyword arguments of :func:`augment`)."""

    blur_prob: float
    solarize_prob: float


#: BYOL's first view: blur always, never solarize.
VIEW1: View = {"blur_prob": 1.0, "solarize_prob": 0.0}
#: BYOL's second view: blur 10 %, solarize 20 %.
VIEW2: View = {"blur_prob": 0.1, "solarize_prob": 0.2}

_LUMA = (0.299, 0.587, 0.114)
_RGB_TO_YIQ = ((0.299, 0.587, 0.114), (0.596, -0.274, -0.322), (0.211, -0.523, 0.312))


# ---------------------------------------------------------------------- maths
def byol_loss(p: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Per-sample BYOL regression loss ``|| p/|p| - z/|z| ||^2 = 2 - 2 cos(p, z)``.

    :param p: ``(B, D)`` predictions of the online network.
    :param z: ``(B, D)`` target projections (treated as constants: detached here).
    :return: ``(B,)`` losses in ``[0, 4]``.
    """
    p = F.normalize(p, dim=-1)
    z = F.normalize(z.detach(), dim=-1)
    return 2.0 - 2.0 * (p * z).sum(dim=-1)


@torch.no_grad()
def ema_update_(target: nn.Module, online: nn.Module, tau: float) -> None:
    """In place: ``xi <- tau * xi + (1 - tau) * theta`` for every parameter; buffers are copied.

    :param target: the target network (same architecture as ``online``).
    :param online: the online network.
    :param tau: decay in ``[0, 1]`` (1: the target does not move; 0: it becomes a copy).
    """
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"tau must lie in [0, 1], got {tau}")
    for xi, theta in zip(target.parameters(), online.parameters(), strict=True):
        xi.mul_(tau).add_(theta.detach(), alpha=1.0 - tau)
    for b_target, b_online in zip(target.buffers(), online.buffers(), strict=True):
        b_target.copy_(b_online)


def target_decay(step: int, total_steps: int, base: float = 0.99) -> float:
    """BYOL's cosine schedule of the target decay: ``1 - (1 - base) (cos(pi k / K) + 1) / 2``.

    :param step: ``k``, the number of updates done so far (0-based).
    :param total_steps: ``K``; the decay reaches 1 at ``k = K``.
    :param base: ``tau_base``, the decay at step 0.
    """
    if total_steps < 1:
        raise ValueError(f"total_steps must be >= 1, got {total_steps}")
    k = min(max(step, 0), total_steps)
    return 1.0 - (1.0 - base) * (math.cos(math.pi * k / total_steps) + 1.0) / 2.0


def mlp_head(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    """BYOL's projector / predictor: ``Linear -> BatchNorm1d -> ReLU -> Linear``."""
    return nn.Sequential(
        nn.Linear(in_dim, hidden_dim), nn.BatchNorm1d(hidden_dim), nn.ReLU(inplace=True), nn.Linear(hidden_dim, out_dim)
    )


# ---------------------------------------------------------------------- augmentations
def _uniform(n: int, low: float, high: float, generator: torch.Generator, device: torch.device) -> torch.Tensor:
    return low + (high - low) * torch.rand(n, generator=generator, device=device)


def _bernoulli(n: int, prob: float, generator: torch.Generator, device: torch.device) -> torch.Tensor:
    return torch.rand(n, generator=generator, device=device) < prob


def _gray(x: torch.Tensor) -> torch.Tensor:
    weights = torch.tensor(_LUMA, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x * weights).sum(dim=1, keepdim=True)


def _random_resized_crop(
    x: torch.Tensor, generator: torch.Generator, scale: tuple[float, float], flip_prob: float
) -> torch.Tensor:
    """Crop a random area (fraction ``scale`` of the image, aspect 3/4..4/3), resize back, maybe flip."""
    n, device = x.shape[0], x.device
    area = _uniform(n, *scale, generator, device)
    log_ratio = _uniform(n, math.log(3 / 4), math.log(4 / 3), generator, device)
    ratio = torch.exp(log_ratio)
    width = torch.sqrt(area * ratio).clamp(max=1.0)  # fractions of the image side
    height = torch.sqrt(area / ratio).clamp(max=1.0)
    cx = (2 * torch.rand(n, generator=generator, device=device) - 1) * (1 - width)  # centre, in [-1, 1] coords
    cy = (2 * torch.rand(n, generator=generator, device=device) - 1) * (1 - height)
    flip = torch.where(_bernoulli(n, flip_prob, generator, device), -1.0, 1.0).to(x.dtype)
    theta = torch.zeros(n, 2, 3, dtype=x.dtype, device=device)
    theta[:, 0, 0], theta[:, 0, 2] = width * flip, cx
    theta[:, 1, 1], theta[:, 1, 2] = height, cy
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)


def _color_jitter(
    x: torch.Tensor, generator: torch.Generator, strength: tuple[float, float, float, float]
) -> torch.Tensor:
    """Brightness, contrast, saturation (multiplicative factors) and hue (rotation in YIQ), clamped."""
    n, device = x.shape[0], x.device
    brightness, contrast, saturation, hue = strength
    b = _uniform(n, 1 - brightness, 1 + brightness, generator, device).view(n, 1, 1, 1)
    c = _uniform(n, 1 - contrast, 1 + contrast, generator, device).view(n, 1, 1, 1)
    s = _uniform(n, 1 - saturation, 1 + saturation, generator, device).view(n, 1, 1, 1)
    h = _uniform(n, -hue, hue, generator, device)
    x = (x * b).clamp(0, 1)
    mean = _gray(x).mean(dim=(2, 3), keepdim=True)
    x = ((x - mean) * c + mean).clamp(0, 1)
    gray = _gray(x)
    x = ((x - gray) * s + gray).clamp(0, 1)
    to_yiq = torch.tensor(_RGB_TO_YIQ, dtype=x.dtype, device=device)
    angle = 2 * math.pi * h
    cos, sin = torch.cos(angle), torch.sin(angle)
    rot = torch.zeros(n, 3, 3, dtype=x.dtype, device=device)
    rot[:, 0, 0] = 1
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = cos, -sin, sin, cos
    transform = torch.linalg.inv(to_yiq) @ rot @ to_yiq  # (n, 3, 3): RGB -> YIQ, rotate I/Q, back
    x = torch.einsum("nij,njhw->nihw", transform, x)
    return x.clamp(0, 1)


def _gaussian_blur(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian blur with one ``sigma`` (pixels) per image; kernel side ~10 % of the image."""
    n, channels, height, width = x.shape
    size = max(3, int(0.1 * min(height, width)) // 2 * 2 + 1)
    radius = size // 2
    offsets = torch.arange(-radius, radius + 1, dtype=x.dtype, device=x.device)
    kernel = torch.exp(-(offsets.view(1, -1) ** 2) / (2 * sigma.view(-1, 1) ** 2))
    kernel = kernel / kernel.sum(dim=1, keepdim=True)  # (n, size)
    kernel = kernel.repeat_interleave(channels, dim=0)  # one per (image, channel)
    flat = x.reshape(1, n * channels, height, width)
    flat = F.pad(flat, (radius, radius, 0, 0), mode="reflect" if width > radius else "replicate")
    flat = F.conv2d(flat, kernel.view(n * channels, 1, 1, size), groups=n * channels)
    flat = F.pad(flat, (0, 0, radius, radius), mode="reflect" if height > radius else "replicate")
    flat = F.conv2d(flat, kernel.view(n * channels, 1, size, 1), groups=n * channels)
    return flat.view(n, channels, height, width)


def augment(
    x: torch.Tensor,
    generator: torch.Generator,
    *,
    blur_prob: float,
    solarize_prob: float,
    crop_scale: tuple[float, float] = (0.08, 1.0),
    flip_prob: float = 0.5,
    jitter_prob: float = 0.8,
    jitter: tuple[float, float, float, float] = (0.4, 0.4, 0.2, 0.1),
    gray_prob: float = 0.2,
    blur_sigma: tuple[float, float] = (0.1, 2.0),
) -> torch.Tensor:
    """BYOL's augmentation of a batch: crop + resize, flip, colour jitter, grayscale, blur, solarize.

    Every random draw comes from ``generator`` (on ``x``'s device), each image gets its own draws.
    ``blur_sigma`` is given for 224 px images (BYOL's 0.1..2.0) and scaled with the image side.

    :param x: ``(B, 3, H, W)`` float images in ``[0, 1]``.
    :param generator: source of randomness.
    :param blur_prob: probability of the Gaussian blur (:data:`VIEW1` / :data:`VIEW2`).
    :param solarize_prob: probability of solarisation (``x -> 1 - x`` where ``x >= 0.5``).
    :return: ``(B, 3, H, W)`` float images in ``[0, 1]``.
    """
    if x.ndim != 4 or x.shape[1] != 3 or not x.dtype.is_floating_point:
        raise ValueError(f"augment expects float images (B, 3, H, W), got {x.dtype} {tuple(x.shape)}")
    n, device = x.shape[0], x.device
    x = _random_resized_crop(x, generator, crop_scale, flip_prob)
    jittered = _color_jitter(x, generator, jitter)
    x = torch.where(_bernoulli(n, jitter_prob, generator, device).view(n, 1, 1, 1), jittered, x)
    x = torch.where(_bernoulli(n, gray_prob, generator, device).view(n, 1, 1, 1), _gray(x).expand_as(x), x)
    scale = min(x.shape[2:]) / 224.0
    sigma = _uniform(n, blur_sigma[0] * scale, blur_sigma[1] * scale, generator, device).clamp(min=1e-3)
    x = torch.where(_bernoulli(n, blur_prob, generator, device).view(n, 1, 1, 1), _gaussian_blur(x, sigma), x)
    solarize = _bernoulli(n, solarize_prob, generator, device).view(n, 1, 1, 1)
    x = torch.where(solarize & (x >= 0.5), 1.0 - x, x)
    return x.clamp(0, 1)


# ---------------------------------------------------------------------- networks
class BYOL(nn.Module):
    """Online network (encoder, projector, predictor) and its EMA target (encoder, projector).

    :param encoder: the network to fine-tune, ImageNet-normalised ``(B, 3, H, W) -> (B, C, h, w)``
        (e.g. :class:`~ads_wrappers.encoders.ResNet50Trunk`); its feature map is averaged over space.
        The target starts as a deep copy of it.
    :param feature_dim: ``C``, channels of the encoder's output.
    :param hidden_dim: hidden width of the projector and predictor (BYOL: 4096).
    :param projection_dim: output size of the projector and predictor (BYOL: 256).
    """

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(
        self,
        encoder: nn.Module,
        feature_dim: int = RESNET50_FEATURE_CHANNELS,
        hidden_dim: int = 4096,
        projection_dim: int = 256,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.projector = mlp_head(feature_dim, hidden_dim, projection_dim)
        self.predictor = mlp_head(projection_dim, hidden_dim, projection_dim)
        self.target_encoder = copy.deepcopy(encoder)
        self.target_projector = copy.deepcopy(self.projector)
        for module in (self.target_encoder, self.target_projector):
            module.requires_grad_(False)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def online_parameters(self) -> Iterable[nn.Parameter]:
        """Parameters the optimiser updates (encoder, projector, predictor)."""
        for module in (self.encoder, self.projector, self.predictor):
            yield from module.parameters()

    def representation(self, x: torch.Tensor, target: bool = False) -> torch.Tensor:
        """``f(x)``: the encoder's feature map of ``[0, 1]`` images, averaged over space: ``(B, C)``."""
        encoder = self.target_encoder if target else self.encoder
        return encoder((x - self.mean) / self.std).mean(dim=(2, 3))

    def loss(self, view1: torch.Tensor, view2: torch.Tensor) -> torch.Tensor:
        """Symmetrised BYOL loss of two augmented views of the same batch (mean over the batch).

        :param view1: ``(B, 3, H, W)`` first views in ``[0, 1]``.
        :param view2: ``(B, 3, H, W)`` second views in ``[0, 1]``.
        :return: scalar ``mean(l(p1, z2') + l(p2, z1'))``, in ``[0, 8]``.
        """
        both = torch.cat([view1, view2])  # one pass: BatchNorm sees both views, as in BYOL
        p1, p2 = self.predictor(self.projector(self.representation(both))).chunk(2)
        with torch.no_grad():
            z1, z2 = self.target_projector(self.representation(both, target=True)).chunk(2)
        return (byol_loss(p1, z2) + byol_loss(p2, z1)).mean()

    def update_target(self, tau: float) -> None:
        """EMA step of the target encoder and projector towards the online ones (:func:`ema_update_`)."""
        ema_update_(self.target_encoder, self.encoder, tau)
        ema_update_(self.target_projector, self.projector, tau)
