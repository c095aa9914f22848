"""Random-shift augmentation (DrQ-v2): replicate padding, then a per-sample integer shift."""

from __future__ import annotations

import torch as th
from torch import nn
from torch.nn import functional as F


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
        """A fresh random shift of every image of ``x``; ``x`` as float if not 4-D or ``pad == 0``."""
        if x.dim() != 4 or self.pad == 0:
            return x if th.is_floating_point(x) else x.float()
        return random_shift(x, self.pad)

    def extra_repr(self) -> str:
        return f"pad={self.pad}"
