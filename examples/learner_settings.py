"""A run's learner settings as data: resolved once when the run starts, recorded in ``config.json``, rebuilt from it.

The algorithm's keyword arguments (the preset with the command-line overrides, :func:`run_setup.hyperparams
<examples.run_setup.hyperparams>`) hold two kinds of objects besides JSON values: the replay buffer's class
and the action noise. :func:`record` writes them as data (``{"class": "module:Name"}``, ``{"noise":
"normal", "mean": [...], "sigma": [...]}``), so ``config.json``'s ``"hyperparameters"`` is JSON with no
``repr`` strings, marked ``"hyperparameters_format": 2``; :func:`rebuild` turns such a record back into the
keyword arguments, building only the classes of :data:`CLASSES` (a run directory is data: nothing it names is
imported). :func:`learner_settings` is what a run trains with: today's resolution for a new run, the
recorded settings for a resumed one (the preset may have changed since), and for a run recorded before
format 2 (``repr`` strings) today's resolution only when it renders as the record does, else a
:class:`~examples.run_spec.TrainError` naming the settings that differ.

>>> from sb3_integration.buffers import ADSReplayBuffer
>>> params = {"learning_rate": 3e-4, "replay_buffer_class": ADSReplayBuffer, "policy_kwargs": {"net_arch": [64]}}
>>> recorded = record(params)
>>> recorded["replay_buffer_class"]
{'class': 'sb3_integration.buffers:ADSReplayBuffer'}
>>> rebuild(recorded) == params
True
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.noise import NormalActionNoise

from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.frame_buffer import ADSFrameReplayBuffer

from .run_spec import RunSpec, TrainError

__all__ = [
    "CLASSES",
    "SETTINGS_FORMAT",
    "SettingsError",
    "as_written_before_format_2",
    "learner_settings",
    "rebuild",
    "record",
]

#: ``config.json``'s ``"hyperparameters_format"`` of settings recorded as data (absent before: ``repr`` strings)
SETTINGS_FORMAT = 2

#: the classes a recorded setting may name (by ``module:qualified name``)
CLASSES: dict[str, type] = {f"{c.__module__}:{c.__qualname__}": c for c in (ADSReplayBuffer, ADSFrameReplayBuffer)}

#: settings that follow a flag that may change on resume (``--frames``): the larger of the record and today's
_GROWS_WITH_FRAMES = ("buffer_size",)


def as_written_before_format_2(params: Mapping[str, Any]) -> Any:
    """``params`` as versions before format 2 wrote them into ``config.json`` and read back: arrays as lists,
    paths as strings, any other object as its ``repr``. Only to compare such a record with today's settings;
    nothing is written this way any more (:func:`~ads_wrappers.atomic.atomic_write_json` refuses objects)."""

    def old_default(value: Any) -> Any:
        if hasattr(value, "tolist"):
            return value.tolist()
        return str(value) if isinstance(value, os.PathLike) else repr(value)

    return json.loads(json.dumps(params, default=old_default))


class SettingsError(ValueError):
    """A learner setting that cannot be recorded as data, or a record this version cannot build (names which)."""


def record(params: Mapping[str, Any], where: str = "") -> dict[str, Any]:
    """The algorithm's keyword arguments as JSON data (see the module docstring).

    :raises SettingsError: for a value that is neither JSON nor a known class nor a normal action noise
    """
    return {key: _record(value, f"{where}{key}") for key, value in params.items()}


def _record(value: Any, where: str) -> Any:
    if isinstance(value, type):
        name = f"{value.__module__}:{value.__qualname__}"
        if name not in CLASSES:
            raise SettingsError(f"{where}: the class {name} cannot be recorded (known: {', '.join(CLASSES)}).")
        return {"class": name}
    if isinstance(value, NormalActionNoise):
        return {"noise": "normal", "mean": value._mu.tolist(), "sigma": value._sigma.tolist()}
    if isinstance(value, Mapping):
        return record(value, f"{where}.")
    if isinstance(value, list | tuple):
        return [_record(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, bool | int | str) or (isinstance(value, float) and math.isfinite(value)):
        return value
    raise SettingsError(f"{where}: {type(value).__name__} {value!r} cannot be recorded in config.json.")


def rebuild(recorded: object, where: str = "") -> dict[str, Any]:
    """The keyword arguments a :func:`record` describes.

    :raises SettingsError: for a class this version does not know, or a malformed entry (naming it)
    """
    if not isinstance(recorded, Mapping):
        raise SettingsError(f"{where or 'hyperparameters'}: expected a JSON object, got {type(recorded).__name__}.")
    return {key: _rebuild(value, f"{where}{key}") for key, value in recorded.items()}


def _rebuild(value: Any, where: str) -> Any:
    if isinstance(value, Mapping) and set(value) == {"class"}:
        if value["class"] not in CLASSES:
            raise SettingsError(f"{where}: the recorded class {value['class']!r} is not one this version builds.")
        return CLASSES[value["class"]]
    if isinstance(value, Mapping) and value.get("noise") == "normal" and set(value) == {"noise", "mean", "sigma"}:
        try:
            return NormalActionNoise(np.asarray(value["mean"], dtype=np.float64), np.asarray(value["sigma"], float))
        except (TypeError, ValueError) as err:
            raise SettingsError(f"{where}: a malformed action noise ({err}).") from None
    if isinstance(value, Mapping):
        return rebuild(value, f"{where}.")
    if isinstance(value, list):
        return [_rebuild(v, f"{where}[{i}]") for i, v in enumerate(value)]
    return value


def _differences(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    keys = sorted(set(old) | set(new))
    return [f"{k}: recorded {old.get(k)!r}, today {new.get(k)!r}" for k in keys if old.get(k) != new.get(k)]


def learner_settings(spec: RunSpec, today: dict[str, Any], saved_config: Mapping[str, Any] | None) -> dict[str, Any]:
    """The keyword arguments the run trains with (see the module docstring).

    :param spec: the run
    :param today: the settings today's code resolves for ``spec`` (preset, overrides, the method's)
    :param saved_config: the run's ``config.json`` when it resumes, else ``None``
    :raises TrainError: a record this version cannot build, or an older record today's settings differ from
    """
    if saved_config is None:
        return today
    recorded = saved_config.get("hyperparameters")
    if saved_config.get("hyperparameters_format") == SETTINGS_FORMAT:
        try:
            params = rebuild(recorded)
        except SettingsError as err:
            raise TrainError(
                f"--resume: config.json records learner settings this version cannot build ({err}); resume the "
                "run with the version that started it, or start it again with --overwrite."
            ) from None
        for key in _GROWS_WITH_FRAMES:
            if key in params and key in today:
                params[key] = max(int(params[key]), int(today[key]))
        return params
    rendered = as_written_before_format_2(today)
    old, new = dict(recorded or {}), {k: v for k, v in rendered.items() if k not in _GROWS_WITH_FRAMES}
    diffs = _differences({k: v for k, v in old.items() if k not in _GROWS_WITH_FRAMES}, new)
    if diffs:
        raise TrainError(
            f"--resume: this run was started with other learner settings than --preset {spec.preset} gives today "
            f"({'; '.join(diffs)[:400]}), and its config.json predates settings recorded as data, so they cannot "
            "be rebuilt: resume it with the version of the library that started it, or start it again with "
            "--overwrite."
        )
    return today
