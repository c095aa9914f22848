"""Feature encoders for the OT cost: identity (state observations), a frozen ResNet-50, and R3M.

:class:`ResNet50Trunk` is a pure-PyTorch ResNet-50 trunk (torchvision v1.5 layout) whose parameter
and buffer names equal those of ``torchvision.models.resnet50().state_dict()``, so torchvision
checkpoints load with strict key matching (``fc.*`` ignored) and torchvision itself is only needed to
download the ImageNet weights. :class:`ResNet50Encoder` is that trunk frozen, with the cost's
preprocessing (ImageNet weights, a local file, e.g. one written by ``examples.finetune_encoder``);
:class:`R3MEncoder` loads R3M's published ResNet-50 from its ``model.pt``.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
IMAGENET_V1_FILENAME = "resnet50-0676ba61.pth"
"""File name of torchvision's ``ResNet50_Weights.IMAGENET1K_V1`` checkpoint in the torch hub cache."""

RESNET50_FEATURE_CHANNELS = 2048
RESNET50_WIDTH = 64
"""Channels of ResNet-50's ``conv1`` (its layers have 1, 2, 4, 8 times as many, ``layer4`` outputs 32 times)."""
_LAYERS = (3, 4, 6, 3)
_STRIDE = 32

ArrayLike = np.ndarray | torch.Tensor


class WeightsUnavailableError(RuntimeError):
    """Raised when the ImageNet weights can be neither found locally nor downloaded."""


def _to_numpy(batch: Any) -> np.ndarray:
    if isinstance(batch, torch.Tensor):
        return batch.detach().cpu().numpy()
    return np.asarray(batch)


class IdentityEncoder:
    """Flattens each observation of a batch: ``(B, *shape) -> float32 (B, prod(shape))``.

    The cost encoder for state observations (Euclidean cost on the raw state). With
    ``last_channels=3`` it keeps only the newest RGB frame of a channels-first frame stack
    (``(B, 9, 84, 84) -> (B, 3 * 84 * 84)``): raw pixels of the agent's own view, with no extra render.

    :param last_channels: keep only the last ``last_channels`` channels (axis 1) before flattening
        (``None``: all)
    """

    def __init__(self, last_channels: int | None = None) -> None:
        if last_channels is not None and int(last_channels) < 1:
            raise ValueError(f"last_channels must be >= 1 or None, got {last_channels!r}.")
        self.last_channels = None if last_channels is None else int(last_channels)

    def __call__(self, batch: ArrayLike) -> np.ndarray:
        """Flatten a batch.

        :param batch: numpy array or tensor of shape ``(B, *shape)``.
        :return: float32 array ``(B, prod(shape))`` (of the kept channels).
        """
        arr = _to_numpy(batch)
        if arr.ndim < 1:
            raise ValueError(f"IdentityEncoder expects a batch (B, *shape), got a scalar of shape {arr.shape}")
        if self.last_channels is not None:
            if arr.ndim < 3 or arr.shape[1] < self.last_channels:
                raise ValueError(
                    f"IdentityEncoder(last_channels={self.last_channels}) expects channels-first frame stacks "
                    f"(B, C, H, W) with C >= {self.last_channels}, got shape {arr.shape}."
                )
            arr = arr[:, -self.last_channels :]
        return arr.reshape(arr.shape[0], int(np.prod(arr.shape[1:], dtype=np.int64))).astype(np.float32, copy=False)

    def encode(self, batch: ArrayLike, batch_size: int = 32) -> np.ndarray:
        """Same as calling the encoder (``batch_size`` is accepted for API parity and ignored)."""
        del batch_size
        return self(batch)

    def output_dim(self, obs_shape: tuple[int, ...]) -> int:
        """Feature size for one observation.

        :param obs_shape: shape of one observation.
        :return: ``prod(obs_shape)`` (with the channel axis cut to ``last_channels``).
        """
        shape = tuple(obs_shape)
        if self.last_channels is not None and shape:
            shape = (min(self.last_channels, shape[0]),) + shape[1:]
        return int(np.prod(shape, dtype=np.int64))


# ---------------------------------------------------------------------- ResNet-50 building blocks
class Bottleneck(nn.Module):
    """ResNet v1.5 bottleneck block (stride on the 3x3 conv), torchvision parameter names.

    :param inplanes: input channels.
    :param planes: bottleneck width; the block outputs ``4 * planes`` channels.
    :param stride: stride of the 3x3 convolution.
    """

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        out = planes * self.expansion
        self.conv1 = nn.Conv2d(inplanes, planes, kernel_size=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, kernel_size=3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, out, kernel_size=1, bias=False)
        self.bn3 = nn.BatchNorm2d(out)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module | None = None
        if stride != 1 or inplanes != out:
            self.downsample = nn.Sequential(
                nn.Conv2d(inplanes, out, kernel_size=1, stride=stride, bias=False), nn.BatchNorm2d(out)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return self.relu(y + identity)


def _make_layer(inplanes: int, planes: int, blocks: int, stride: int) -> nn.Sequential:
    layers = [Bottleneck(inplanes, planes, stride)]
    layers += [Bottleneck(planes * Bottleneck.expansion, planes) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


def _init_weights(module: nn.Module) -> None:
    """torchvision's default initialisation (Kaiming-normal convs, unit/zero BN affine)."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


# ---------------------------------------------------------------------- weights
def _unavailable_message(reason: str) -> str:
    hub = Path(torch.hub.get_dir()) / "checkpoints"
    return (
        f"ImageNet ResNet-50 weights are unavailable: {reason}. Do one of: (1) `pip install torchvision` "
        f"(with internet access, the weights are downloaded once); (2) put the file {IMAGENET_V1_FILENAME} "
        f"(https://download.pytorch.org/models/{IMAGENET_V1_FILENAME}) in {hub}/ "
        "(torch.hub.get_dir(), set by $TORCH_HOME); (3) pass a local checkpoint: "
        'ResNet50Encoder(weights="/path/to/resnet50.pth"), or --resnet-weights /path/to/resnet50.pth with '
        "examples.train / ads-train."
    )


def imagenet_state_dict(progress: bool = True) -> Mapping[str, torch.Tensor]:
    """Return torchvision's ``ResNet50_Weights.IMAGENET1K_V1`` state_dict.

    A copy already in the torch hub cache is loaded directly (torchvision not needed); otherwise
    torchvision's weights API downloads it into the cache.

    :param progress: show the download progress bar.
    :raises WeightsUnavailableError: when torchvision is missing or the download fails.
    """
    cached = Path(torch.hub.get_dir()) / "checkpoints" / IMAGENET_V1_FILENAME
    if cached.is_file():
        return _load_file(cached)
    try:
        from torchvision.models import ResNet50_Weights
    except ImportError as e:
        raise WeightsUnavailableError(_unavailable_message(f"torchvision is not importable ({e})")) from e
    try:
        return ResNet50_Weights.IMAGENET1K_V1.get_state_dict(progress=progress)
    except Exception as e:  # URLError, HTTPError, OSError, ... depending on how the network fails
        raise WeightsUnavailableError(_unavailable_message(f"the download failed ({type(e).__name__}: {e})")) from e


def resnet50_state_dict(weights: str | os.PathLike[str], progress: bool = True) -> Mapping[str, torch.Tensor]:
    """The torchvision-style state_dict that ``weights`` names.

    :param weights: ``"imagenet"`` (see :func:`imagenet_state_dict`) or the path of a state_dict file
        (or of a checkpoint dict with a ``"state_dict"`` key).
    :param progress: show the download progress bar for ``"imagenet"``.
    :raises WeightsUnavailableError: for ``"imagenet"`` when the weights can be neither found nor downloaded.
    :raises FileNotFoundError: when the file is missing.
    :raises RuntimeError: when the file cannot be read or holds no state_dict.
    """
    if isinstance(weights, str) and weights.lower() == "imagenet":
        return imagenet_state_dict(progress=progress)
    return _load_file(Path(weights))


def _load_file(path: Path) -> Mapping[str, torch.Tensor]:
    if not path.is_file():
        raise FileNotFoundError(
            f"ResNet-50 weights file not found: {path}. Pass an existing torchvision-style state_dict "
            '(.pth), or weights="imagenet" (examples.train / ads-train: --resnet-weights PATH|imagenet).'
        )
    checkpoint = _safe_load(
        path,
        "a torchvision-style ResNet-50 state_dict (.pth) saved with torch.save(model.state_dict(), path), "
        "e.g. by examples.finetune_encoder",
    )
    if isinstance(checkpoint, Mapping) and isinstance(checkpoint.get("state_dict"), Mapping):
        checkpoint = checkpoint["state_dict"]
    if not isinstance(checkpoint, Mapping):
        raise RuntimeError(
            f"{path} holds a {type(checkpoint).__name__}, not a state_dict: save model.state_dict() "
            'or a dict with a "state_dict" key.'
        )
    return checkpoint


def _safe_load(path: Path, expected: str) -> Any:
    """``torch.load(path, weights_only=True)``: tensors and plain containers only, never arbitrary pickled code.

    :param expected: what the file should be (named in the error)
    :raises RuntimeError: naming the file, why torch refused it (its first line; torch's advice to load
        the file unsafely is left out) and the file expected
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        reason = next((line.strip() for line in str(e).splitlines() if line.strip()), "")
        if not reason or "weights only" in reason.lower().replace("_", " "):  # never torch's unsafe-load advice
            reason = "no tensors or containers of tensors in the format torch.save writes"
        raise RuntimeError(
            f"{path} is not a weights file torch can read safely ({type(e).__name__}: {reason}); expected {expected}."
        ) from e


def resnet50_width(state_dict: Mapping[str, Any]) -> int:
    """The width (``conv1``'s output channels) of a ResNet-50 state_dict: 64 for torchvision's, and for a
    state_dict without ``conv1.weight`` (whose keys :meth:`ResNet50Trunk.load_torchvision_state_dict` then
    rejects)."""
    conv1 = _trunk_keys(state_dict).get("conv1.weight")
    return int(conv1.shape[0]) if isinstance(conv1, torch.Tensor) and conv1.dim() == 4 else RESNET50_WIDTH


def _trunk_keys(state_dict: Mapping[str, Any]) -> dict[str, Any]:
    """Drop ``fc.*`` and a DataParallel ``module.`` prefix."""
    out = {}
    for key, value in state_dict.items():
        key = key.removeprefix("module.")
        if not key.startswith("fc."):
            out[key] = value
    return out


R3M_PREFIX = "module.convnet."
"""Prefix of the ResNet-50 keys in the ``"r3m"`` state_dict of R3M's ``model.pt``."""


def r3m_state_dict(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """The ResNet-50 of R3M's published ``model.pt`` as a torchvision-style state_dict.

    R3M's file holds a dict whose ``"r3m"`` entry is the (DataParallel) state_dict of the whole model:
    ``module.convnet.*`` (a torchvision ResNet-50 whose ``fc`` is the identity) plus language and
    reward heads, which are dropped here. The file is read with ``weights_only=True``.

    :param path: R3M's ``model.pt`` (e.g. from the ``r3m_50`` release).
    :raises FileNotFoundError: when the file is missing (the message names ``--resnet-weights``).
    :raises RuntimeError: when the file is unreadable or holds no R3M ResNet-50.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"R3M weights file not found: {path}. Download R3M's ResNet-50 model.pt (the r3m_50 release) "
            'and pass its path: R3MEncoder(weights="/path/to/model.pt"), or with examples.train / ads-train '
            "--cost-encoder r3m --resnet-weights /path/to/model.pt."
        )
    checkpoint = _safe_load(path, "R3M's ResNet-50 model.pt (the r3m_50 release)")
    state = checkpoint.get("r3m") if isinstance(checkpoint, Mapping) else None
    if not isinstance(state, Mapping):
        found = sorted(checkpoint)[:5] if isinstance(checkpoint, Mapping) else type(checkpoint).__name__
        raise RuntimeError(f"{path} is not R3M's model.pt: expected a dict with an 'r3m' state_dict, found {found}.")
    trunk = {}
    for key, value in state.items():
        for prefix in (R3M_PREFIX, R3M_PREFIX.removeprefix("module.")):
            if key.startswith(prefix):
                trunk[key.removeprefix(prefix)] = value
    if not trunk:
        raise RuntimeError(
            f"{path}: the 'r3m' state_dict holds no {R3M_PREFIX}* (ResNet-50) keys; is it a ResNet-18/34 R3M "
            "or another model?"
        )
    return trunk


# ---------------------------------------------------------------------- trunk
class ResNet50Trunk(nn.Module):
    """Trainable ResNet-50 conv1 ... layer4 (no pooling, no ``fc``) with torchvision's parameter names.

    Input: ImageNet-normalised ``(B, 3, H, W)`` float images; output: ``(B, 2048, ceil(H/32), ceil(W/32))``.
    Initialised as torchvision does (Kaiming-normal convolutions, unit/zero BatchNorm affine). It is
    the network that :mod:`ads_wrappers.byol` fine-tunes; its ``state_dict()`` loads into
    :class:`ResNet50Encoder` and into ``torchvision.models.resnet50`` (``strict=False`` for ``fc``).

    :param width: ``conv1``'s channels, 64 (ResNet-50); the layers scale with it (``layer4`` outputs
        ``32 * width`` channels, :attr:`feature_channels`). The same keys at a smaller width make weights
        files of a few hundred kilobytes, for tests of the loading code.
    """

    layer1: nn.Sequential
    layer2: nn.Sequential
    layer3: nn.Sequential
    layer4: nn.Sequential

    def __init__(self, width: int = RESNET50_WIDTH) -> None:
        super().__init__()
        if int(width) < 1:
            raise ValueError(f"width must be >= 1, got {width}")
        self.width = int(width)
        self.feature_channels = self.width * 8 * Bottleneck.expansion
        self.conv1 = nn.Conv2d(3, self.width, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(self.width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        inplanes = self.width
        for i, blocks in enumerate(_LAYERS, start=1):
            planes = self.width * 2 ** (i - 1)
            setattr(self, f"layer{i}", _make_layer(inplanes, planes, blocks, stride=1 if i == 1 else 2))
            inplanes = planes * Bottleneck.expansion
        _init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """conv1 ... layer4 on normalised ``(B, 3, H, W)`` input: ``(B, 2048, H/32, W/32)``."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def load_torchvision_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Load a torchvision ``resnet50`` state_dict with strict key matching.

        ``fc.*`` entries and a DataParallel ``module.`` prefix are ignored; missing BatchNorm
        ``num_batches_tracked`` counters (absent from the original ImageNet checkpoint) are allowed.

        :param state_dict: e.g. ``torchvision.models.resnet50(...).state_dict()`` (of this trunk's width).
        :raises RuntimeError: when keys or shapes do not match a ResNet-50 of this width.
        """
        trunk = _trunk_keys(state_dict)
        own = self.state_dict()
        for key in own:  # checkpoints older than PyTorch 0.4.1 (resnet50-0676ba61.pth) lack this counter
            if key.endswith("num_batches_tracked"):
                trunk.setdefault(key, own[key])
        missing = sorted(set(own) - set(trunk))
        unexpected = sorted(set(trunk) - set(own))
        if missing or unexpected:
            raise RuntimeError(
                f"not a torchvision ResNet-50 state_dict: {len(missing)} missing keys {missing[:3]}, "
                f"{len(unexpected)} unexpected keys {unexpected[:3]}."
            )
        self.load_state_dict(trunk, strict=True)


# ---------------------------------------------------------------------- encoder
class ResNet50Encoder(ResNet50Trunk):
    """Frozen ResNet-50 trunk (conv1 ... layer4) applied to the last RGB frame of a stack.

    Input: a batch of frame stacks, ``(B, 3 * k, H, W)`` (channels first) or ``(B, H, W, 3 * k)``
    (channels last), numpy or torch. Only the last 3 channels (the newest RGB frame) are encoded.
    Integer input (uint8) is divided by 255; float input must already lie in ``[0, 1]``. The frame is
    then normalised with the ImageNet mean/std. Output: flattened ``layer4`` features,
    ``2048 * ceil(H / 32) * ceil(W / 32)`` values (100352 for 224 px), or with ``pool=True`` their
    spatial average (2048 values, the representation R3M and BYOL use).

    The module stays in eval mode (frozen BatchNorm statistics) and its parameters never need gradients.

    :param weights: ``"imagenet"`` (torchvision's IMAGENET1K_V1, as the reference implementation's
        ``pretrained=True``), a path to a torchvision-style state_dict file (or a checkpoint dict with
        a ``"state_dict"`` key; e.g. the output of ``examples.finetune_encoder``), or None for random
        initialisation (tests and baselines; warns).
    :param channels_last: layout of the input; None auto-detects per batch: of axes 1 and 3, those
        whose size is a multiple of 3 are candidates, and the smaller candidate is the channel axis
        (e.g. ``(B, 9, 84, 84)`` is channels first, ``(B, 84, 84, 9)`` channels last); an ambiguous
        shape (no candidate, or both of equal size) raises ``ValueError``.
    :param device: device to put the module on.
    :param progress: show the download progress bar for ``weights="imagenet"``.
    :param pool: average the ``layer4`` map over space (``(B, 2048)`` output) instead of flattening it.
    :param width: the trunk's width for ``weights=None`` (default 64: ResNet-50); a weights file brings its
        own (:func:`resnet50_width`: torchvision's and R3M's are 64), and an explicit width it does not have
        is refused as a shape mismatch.
    """

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(
        self,
        weights: str | os.PathLike[str] | None = "imagenet",
        channels_last: bool | None = None,
        device: torch.device | str = "cpu",
        progress: bool = True,
        pool: bool = False,
        width: int | None = None,
    ) -> None:
        state = self._read_weights(weights, progress)
        if width is None:
            width = RESNET50_WIDTH if state is None else resnet50_width(state)
        super().__init__(width)
        self.channels_last = channels_last
        self.pool = bool(pool)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        if state is not None:
            self.load_torchvision_state_dict(state)
        self.requires_grad_(False)
        self.to(device)
        self.eval()

    def _read_weights(self, weights: str | os.PathLike[str] | None, progress: bool) -> Mapping[str, Any] | None:
        """The state_dict ``weights`` names (called before the modules exist); ``None`` (warns): random."""
        if weights is None:
            warnings.warn(
                "ResNet50Encoder(weights=None) is randomly initialised: use it for tests only; pass "
                'weights="imagenet" or a checkpoint path for meaningful OT costs.',
                stacklevel=3,
            )
            return None
        return resnet50_state_dict(weights, progress=progress)

    def train(self, mode: bool = True) -> ResNet50Encoder:
        """Kept for nn.Module compatibility: the encoder always stays in eval mode."""
        del mode
        return super().train(False)

    @property
    def device(self) -> torch.device:
        """Device of the module's parameters."""
        return self.conv1.weight.device

    def output_dim(self, obs_shape: tuple[int, ...]) -> int:
        """Feature size for one frame stack.

        :param obs_shape: ``(3k, H, W)`` or ``(H, W, 3k)``.
        :return: ``C * ceil(H / 32) * ceil(W / 32)`` (``C`` with ``pool=True``), ``C`` =
            :attr:`feature_channels` (2048 for ResNet-50).
        """
        _, height, width = self._chw(tuple(obs_shape))
        if self.pool:
            return self.feature_channels
        return self.feature_channels * -(-height // _STRIDE) * -(-width // _STRIDE)

    def _is_channels_last(self, shape: tuple[int, ...]) -> bool:
        """Channel layout of a ``(B, ...)`` batch shape, following the rule in the class docstring."""
        if self.channels_last is not None:
            return self.channels_last
        first, last = shape[1], shape[3]
        candidates = [size for size in (first, last) if size % 3 == 0]
        if not candidates or (len(candidates) == 2 and first == last):
            raise ValueError(
                f"cannot tell the channel axis of a batch of shape {shape}: pass channels_last=True for "
                "(B, H, W, 3k) or channels_last=False for (B, 3k, H, W)."
            )
        if len(candidates) == 1:
            return candidates[0] == last and first % 3 != 0
        return last < first

    def _chw(self, obs_shape: tuple[int, ...]) -> tuple[int, int, int]:
        if len(obs_shape) != 3:
            raise ValueError(f"expected a frame stack of 3 dims (C, H, W) or (H, W, C), got {obs_shape}")
        if self._is_channels_last((1, *obs_shape)):
            height, width, channels = obs_shape
        else:
            channels, height, width = obs_shape
        if channels < 3 or channels % 3:
            raise ValueError(f"the channel axis must hold 3 * k RGB channels, got {channels} in {obs_shape}")
        return channels, height, width

    def preprocess(self, batch: ArrayLike) -> torch.Tensor:
        """Last RGB frame of each stack, scaled and ImageNet-normalised: ``(B, 3, H, W)`` float32 on device.

        :param batch: ``(B, 3k, H, W)`` or ``(B, H, W, 3k)``, integer (0..255) or float (0..1).
        """
        shape = tuple(batch.shape)
        if len(shape) != 4:
            raise ValueError(f"expected a batch of frame stacks with 4 dims, got shape {shape}")
        self._chw(shape[1:])
        last = batch[..., -3:] if self._is_channels_last(shape) else batch[:, -3:]
        if isinstance(last, np.ndarray):
            last = torch.from_numpy(np.ascontiguousarray(last))
        x = last.to(self.device)
        if self._is_channels_last(shape):
            x = x.permute(0, 3, 1, 2).contiguous()  # same memory layout, hence same results, for both
        if x.dtype.is_floating_point:
            if x.numel() and float(x.max()) > 1.0 + 1e-6:
                raise ValueError("float input must be scaled to [0, 1]; pass uint8 frames (0..255) or divide by 255.")
            x = x.float()
        else:
            x = x.float() / 255.0
        return (x - self.mean) / self.std

    def trunk(self, x: torch.Tensor) -> torch.Tensor:
        """ResNet-50 conv1 ... layer4 on normalised ``(B, 3, H, W)`` input: ``(B, 2048, H/32, W/32)``."""
        return ResNet50Trunk.forward(self, x)

    def forward(self, batch: ArrayLike) -> torch.Tensor:
        """Encode a batch (no chunking; use :meth:`encode` for large batches).

        :param batch: frame stacks (see :meth:`preprocess`).
        :return: ``(B, D)`` float32 features on the module's device.
        """
        features = self.trunk(self.preprocess(batch))
        return features.mean(dim=(2, 3)) if self.pool else features.flatten(1)

    def encode(self, batch: ArrayLike, batch_size: int = 32) -> np.ndarray:
        """Encode a batch in chunks without gradients.

        :param batch: ``(B, 3k, H, W)`` or ``(B, H, W, 3k)`` frame stacks, numpy or torch.
        :param batch_size: frames per forward pass.
        :return: ``(B, D)`` float32 numpy features.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if len(batch) == 0:
            return np.zeros((0, self.output_dim(tuple(batch.shape[1:]))), dtype=np.float32)
        with torch.no_grad():
            chunks = [self(batch[i : i + batch_size]).cpu().numpy() for i in range(0, len(batch), batch_size)]
        return np.concatenate(chunks).astype(np.float32, copy=False)


class R3MEncoder(ResNet50Encoder):
    """R3M's ResNet-50 (Nair et al., 2022) from its published ``model.pt``, as a frozen cost encoder.

    As R3M itself: the newest RGB frame scaled to ``[0, 1]`` (uint8 input divided by 255), ImageNet
    mean/std normalisation, the 2048-d average-pooled ``layer4`` output. R3M resizes frames that are
    not 224 px (resize 256, centre crop 224); this encoder takes the cost view as it is (224 px by
    default, R3M's own input size). Inputs, layouts and :meth:`encode` are those of
    :class:`ResNet50Encoder`.

    :param weights: path of R3M's ``model.pt`` (see :func:`r3m_state_dict`); required.
    :param channels_last: see :class:`ResNet50Encoder`.
    :param device: device to put the module on.
    :param progress: unused (nothing is downloaded); accepted for API parity.
    :param pool: keep ``True`` (R3M's representation); ``False`` gives the flattened ``layer4`` map.
    """

    def __init__(
        self,
        weights: str | os.PathLike[str] | None = None,
        channels_last: bool | None = None,
        device: torch.device | str = "cpu",
        progress: bool = True,
        pool: bool = True,
    ) -> None:
        super().__init__(weights, channels_last=channels_last, device=device, progress=progress, pool=pool)

    def _read_weights(self, weights: str | os.PathLike[str] | None, progress: bool) -> Mapping[str, Any] | None:
        del progress
        if weights is None or (isinstance(weights, str) and weights.lower() == "imagenet"):
            raise ValueError(
                f"R3MEncoder needs the path of R3M's model.pt, got weights={weights!r} (examples.train / "
                "ads-train: --cost-encoder r3m --resnet-weights /path/to/model.pt)."
            )
        return r3m_state_dict(weights)


_ENCODERS = {"identity": IdentityEncoder, "resnet50": ResNet50Encoder, "r3m": R3MEncoder}


def make_encoder(name: str, **kwargs: Any) -> IdentityEncoder | ResNet50Encoder:
    """Build a cost encoder by name.

    :param name: ``"identity"``, ``"resnet50"`` or ``"r3m"`` (case-insensitive).
    :param kwargs: passed to the encoder's constructor (e.g. ``weights``, ``device``; ``r3m`` needs
        ``weights="/path/to/model.pt"``).
    """
    key = name.lower()
    if key not in _ENCODERS:
        raise ValueError(f"unknown encoder {name!r}; choose one of {sorted(_ENCODERS)}")
    return _ENCODERS[key](**kwargs)
