"""Random-shift augmentation (DrQ-v2): replicate padding, then a per-sample integer shift.

Two implementations of the same augmentation, drawing the same shifts from the same random numbers:
:func:`random_shift` resamples with bilinear ``grid_sample`` (DrQ-v2's code; its interpolation weights at
the pixel centres are off by float rounding, up to ``2**-9`` of a pixel value at 84 px), :func:`crop_shift`
copies the crop itself (exact, about 3x faster on a CPU, and laid out channels-last for the encoder).
"""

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
    _, _, h, w = x.shape
    shifts = _draw_shifts(x, pad, generator, shifts).to(dtype=x.dtype)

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


def _draw_shifts(x: th.Tensor, pad: int, generator: th.Generator | None, shifts: th.Tensor | None) -> th.Tensor:
    """``(N, 2)`` integer shifts ``(shift_x, shift_y)`` in ``[0, 2 * pad]``: ``shifts`` checked, else drawn."""
    n = x.shape[0]
    if shifts is None:
        gen_device = generator.device if generator is not None else x.device
        shifts = th.randint(0, 2 * pad + 1, (n, 2), generator=generator, device=gen_device)
    if shifts.shape != (n, 2):
        raise ValueError(f"shifts must have shape ({n}, 2), got {tuple(shifts.shape)}")
    return shifts.to(device=x.device, dtype=th.long)


def crop_shift(
    x: th.Tensor,
    pad: int = 4,
    generator: th.Generator | None = None,
    shifts: th.Tensor | None = None,
) -> th.Tensor:
    """:func:`random_shift` as an exact crop: the ``H x W`` window at ``(shift_y, shift_x)`` of the
    replicate-padded image (padding = clamping the indices), float32, in channels-last memory format.

    The same shifts as :func:`random_shift` from the same random numbers; the values are the input's
    exactly (``random_shift``'s bilinear weights differ from 0 and 1 by float rounding).
    """
    if x.dim() != 4:
        raise ValueError(f"crop_shift expects (N, C, H, W) images, got shape {tuple(x.shape)}")
    if pad < 0:
        raise ValueError(f"pad must be >= 0, got {pad}")
    if pad == 0:
        return x if th.is_floating_point(x) else x.float()
    n, _, h, w = x.shape
    shifts = _draw_shifts(x, pad, generator, shifts)
    rows = (th.arange(h, device=x.device)[None, :] + shifts[:, 1:2] - pad).clamp_(0, h - 1)  # (N, H)
    cols = (th.arange(w, device=x.device)[None, :] + shifts[:, 0:1] - pad).clamp_(0, w - 1)  # (N, W)
    batch = th.arange(n, device=x.device)[:, None, None]
    # Advanced indices around a slice put the channels last: (N, H, W, C), i.e. channels-last (N, C, H, W).
    cropped = x[batch, :, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)
    return cropped if cropped.dtype == th.float32 else cropped.float()


class RandomShift(nn.Module):
    """``nn.Module`` wrapper of :func:`crop_shift` (``exact=True``) or :func:`random_shift` (so hooks
    can observe it).

    Non-image inputs (anything that is not 4-D) pass through unchanged, so the same algorithm
    class also runs on flat state observations.
    """

    def __init__(self, pad: int = 4, exact: bool = True):
        super().__init__()
        if pad < 0:
            raise ValueError(f"pad must be >= 0, got {pad}")
        self.pad = int(pad)
        self.exact = bool(exact)

    def forward(self, x: th.Tensor) -> th.Tensor:
        """A fresh random shift of every image of ``x``; ``x`` as float if not 4-D or ``pad == 0``."""
        if x.dim() != 4 or self.pad == 0:
            return x if th.is_floating_point(x) else x.float()
        return crop_shift(x, self.pad) if self.exact else random_shift(x, self.pad)

    def extra_repr(self) -> str:
        return f"pad={self.pad}, exact={self.exact}"
