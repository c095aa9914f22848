"""The checks that make a :class:`~ads_wrappers.demos.DemoSet` well formed, with messages naming the fix.

Frame arrays (time axis first, at least 2 frames, numeric, finite, one shape and dtype per set), the
match with an environment's ``Box`` observation space, and JSON-serialisable metadata.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from ads_wrappers.atomic import json_text


class DemoValidationError(ValueError):
    """Raised when demos are malformed or do not match the environment; the message names the fix."""


def metadata_json(metadata: Mapping[str, Any]) -> str:
    """``metadata`` as the JSON text a demo file stores: one line, sorted keys, the one JSON rule of
    :func:`~ads_wrappers.atomic.json_plain` (numpy values and paths converted, anything else refused)."""
    return json_text(metadata, indent=None, sort_keys=True)


def check_metadata(metadata: Mapping[str, Any]) -> None:
    """Check that ``metadata`` can be written by :func:`metadata_json`."""
    try:
        metadata_json(metadata)
    except (TypeError, ValueError) as e:
        raise DemoValidationError(
            f"metadata is not JSON-serialisable ({e}): keep only str/int/float/bool/None, lists and dicts "
            "(numpy scalars/arrays and paths are converted automatically)."
        ) from e


def check_sequences(arrays: list[np.ndarray], name: str) -> None:
    """Check frame arrays: at least 2-D, >= 2 frames, numeric, finite, one shape and dtype."""
    for i, arr in enumerate(arrays):
        _check_one(arr, f"{name}[{i}]")
    first = arrays[0]
    for i, arr in enumerate(arrays[1:], start=1):
        if arr.shape[1:] != first.shape[1:]:
            raise DemoValidationError(
                f"{name}[{i}] has frames of shape {arr.shape[1:]} but {name}[0] has {first.shape[1:]}: "
                "every demo must be recorded with the same observation pipeline (resolution, channels, "
                "frame stack)."
            )
        if arr.dtype != first.dtype:
            raise DemoValidationError(
                f"{name}[{i}] has dtype {arr.dtype} but {name}[0] has {first.dtype}: convert all demos "
                f"to one dtype, e.g. [d.astype(np.{first.dtype}) for d in demos]."
            )


def _check_one(arr: np.ndarray, name: str) -> None:
    if arr.ndim < 2:
        raise DemoValidationError(
            f"{name} has shape {arr.shape}; each demo must be an array (T, *obs_shape) with the time "
            "axis first. If you passed a single demo, wrap it in a list: [demo]."
        )
    if arr.shape[0] < 2:
        raise DemoValidationError(
            f"{name} has {arr.shape[0]} frame(s); a demo needs at least 2 frames (reset observation and one "
            "step): drop it or record a longer episode."
        )
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise DemoValidationError(
            f"{name} has non-numeric dtype {arr.dtype}: stack the frames into a numeric array "
            "(np.stack(frames)); dict observations must be flattened or reduced to one key first."
        )
    if np.issubdtype(arr.dtype, np.inexact) and not np.isfinite(arr).all():
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise DemoValidationError(
            f"{name} contains {bad} NaN/inf value(s): re-record the demo or clean it (e.g. np.nan_to_num)."
        )


def check_space(observations: list[np.ndarray], space: gym.spaces.Space) -> None:
    """Check that demo observations have the shape of ``space`` (a ``Box``) and a dtype that casts to its own."""
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(
            f"validate() needs a gymnasium.spaces.Box observation space, got {type(space).__name__}: "
            "pass the Box sub-space the demos correspond to (e.g. env.observation_space['pixels'])."
        )
    shape = observations[0].shape[1:]
    if shape != space.shape:
        hint = ""
        if sorted(shape) == sorted(space.shape):
            hint = " The axes look permuted: transpose the demos (np.moveaxis) to the env's channel order."
        raise DemoValidationError(
            f"demo observations have shape {shape} but the env's observation space has shape {space.shape}: "
            "record the demos through the same wrappers as the training env (resolution, channel order, "
            f"frame stack).{hint}"
        )
    src, dst = observations[0].dtype, np.dtype(space.dtype)
    if not _castable(observations, src, dst):
        raise DemoValidationError(
            f"demo dtype {src} cannot be cast safely to the observation space dtype {dst}: record the "
            f"demos in {dst} (for uint8 images in [0, 1]: np.clip(frames * 255, 0, 255).astype(np.uint8))."
        )


def _castable(observations: list[np.ndarray], src: np.dtype, dst: np.dtype) -> bool:
    """Safe cast, float -> float of any precision, or int -> int when all values fit."""
    if np.can_cast(src, dst, casting="safe"):
        return True
    if np.issubdtype(src, np.floating) and np.issubdtype(dst, np.floating):
        return True
    if np.issubdtype(src, np.integer) and np.issubdtype(dst, np.integer):
        info = np.iinfo(dst)
        return all(int(a.min()) >= info.min and int(a.max()) <= info.max for a in observations)
    return False
