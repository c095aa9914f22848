"""Minari datasets <-> :class:`~ads_wrappers.demos.DemoSet` (observations only; the optional ``minari`` extra).

:func:`load_minari_demos` reads a dataset that is already on this machine (never downloads) and keeps each
episode's observations (``T + 1`` frames: the reset observation and one after every step); actions,
rewards and infos are ignored, as imitation from observation has none. :func:`save_minari_demos` writes
demos as a Minari dataset: Minari requires actions, rewards and termination flags, so the dataset is
*observation-only*: actions are NaN (an unbounded float ``Box``, or the given action space's shape),
rewards 0, terminations False and truncations True on each episode's last step.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec

from ads_wrappers.demo_checks import DemoValidationError, metadata_json

if TYPE_CHECKING:
    from ads_wrappers.demos import DemoSet

__all__ = ["MINARI_EXTRA_HINT", "load_minari_demos", "minari_datasets_root", "save_minari_demos"]

MINARI_EXTRA_HINT = 'pip install "ads-imitation[minari]" (Minari with its HDF5 storage: minari[hdf5])'
#: the dataset metadata key that keeps a DemoSet's own metadata (JSON) through a Minari round trip
DEMO_METADATA_KEY = "ads_demo_metadata"
OBSERVATION_ONLY = "no actions: observation-only (actions NaN, rewards 0), written by ads_wrappers DemoSet.to_minari"


def _import_minari() -> Any:
    try:
        import minari
    except ImportError as err:
        raise ImportError(f"Minari datasets need the optional 'minari' extra: {MINARI_EXTRA_HINT}.") from err
    return minari


def minari_datasets_root() -> Path:
    """Minari's local datasets root: ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets`` (Minari's own rule)."""
    root = os.environ.get("MINARI_DATASETS_PATH")
    return Path(root) if root is not None else Path.home() / ".minari" / "datasets"


def _data_path(dataset: str | os.PathLike[str]) -> Path:
    """The ``data`` directory of a local dataset given by path or id; never downloads."""
    path = Path(dataset).expanduser()
    for candidate in (path / "data", path):
        if (candidate / "metadata.json").is_file():
            return candidate
    root = minari_datasets_root()
    by_id = root / str(dataset) / "data"
    if (by_id / "metadata.json").is_file():
        return by_id
    raise FileNotFoundError(
        f"Minari dataset {str(dataset)!r} not found locally: no dataset directory at {path} and no id "
        f"{str(dataset)!r} under the Minari datasets root {root} (MINARI_DATASETS_PATH). DemoSet.from_minari never "
        "downloads: fetch it yourself (e.g. `minari download ID`), then pass the dataset directory (the one "
        "holding data/) or point MINARI_DATASETS_PATH at the root that holds it."
    )


def _box_space(space: gym.Space, obs_key: str | None, where: str) -> gym.spaces.Box:
    """The Box the demos come from: the observation space, or its ``obs_key`` entry for a Dict."""
    if isinstance(space, gym.spaces.Dict):
        if obs_key is None:
            raise TypeError(
                f"{where} has Dict observations (keys {sorted(space.spaces)}): pick the Box one to imitate "
                "with obs_key=..., e.g. obs_key='observation'."
            )
        if obs_key not in space.spaces:
            raise KeyError(f"obs_key={obs_key!r} is not a key of {where}'s Dict observations: {sorted(space.spaces)}.")
        return _box_space(space.spaces[obs_key], None, f"{where}[{obs_key!r}]")
    if obs_key is not None:
        raise TypeError(f"obs_key={obs_key!r} given but {where} has {type(space).__name__} observations, not Dict.")
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(
            f"{where} has {type(space).__name__} observations: DemoSet.from_minari supports Box observations "
            "(and one Box key of Dict observations, obs_key=...)."
        )
    return space


def _observations(episode: Any, obs_key: str | None) -> np.ndarray:
    obs = episode.observations
    return np.asarray(obs if obs_key is None else obs[obs_key])


def load_minari_demos(
    dataset: Any,
    *,
    obs_key: str | None = None,
    episodes: Sequence[int] | None = None,
    metadata: Mapping[str, Any] | None = None,
) -> DemoSet:
    """A :class:`DemoSet` of the observations of a local Minari dataset's episodes (actions ignored).

    :param dataset: a dataset id under the Minari datasets root (``MINARI_DATASETS_PATH``), a path to a
        dataset directory (the one holding ``data/``, or ``data/`` itself), or a ``minari.MinariDataset``
    :param obs_key: for Dict observations, the Box key to keep
    :param episodes: episode indices to keep (default: all, in order)
    :param metadata: extra metadata, merged over the dataset's (``source``, ``minari_dataset_id``, ...)
    :raises FileNotFoundError: when the dataset is not on this machine (nothing is downloaded)
    :raises TypeError: for observations that are neither Box nor Dict (or a Dict without ``obs_key``)
    :raises DemoValidationError: when the dataset has no episode, or the episodes are invalid demos
    """
    from ads_wrappers.demos import DemoSet

    minari = _import_minari()
    ds = dataset if isinstance(dataset, minari.MinariDataset) else minari.MinariDataset(_data_path(dataset))
    where = f"Minari dataset {ds.id!r}"
    _box_space(ds.observation_space, obs_key, where)
    indices = list(range(ds.total_episodes)) if episodes is None else [int(i) for i in episodes]
    if not indices:
        raise DemoValidationError(f"{where} has no episode (or episodes=[] was given): record some first.")
    observations = [_observations(ep, obs_key) for ep in ds.iterate_episodes(indices)]
    raw = ds.storage.metadata
    info: dict[str, Any] = json.loads(raw[DEMO_METADATA_KEY]) if DEMO_METADATA_KEY in raw else {}
    info.update(
        source="minari",
        minari_dataset_id=ds.id,
        minari_episodes=indices,
        obs_key=obs_key,
        env_id=info.get("env_id") if ds.env_spec is None else ds.env_spec.id,  # the demos' own, without env=
    )
    info.update(metadata or {})
    try:
        return DemoSet(observations, None, info)
    except DemoValidationError as err:
        raise DemoValidationError(f"{where}: {err}") from err


def _default_space(demos: DemoSet) -> gym.spaces.Box:
    dtype = np.dtype(demos.dtype)
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        return gym.spaces.Box(info.min, info.max, demos.obs_shape, dtype)
    return gym.spaces.Box(-np.inf, np.inf, demos.obs_shape, dtype)


def _episode_buffer(minari: Any, i: int, obs: np.ndarray, action_space: gym.spaces.Box) -> Any:
    steps = len(obs) - 1
    fill = np.nan if np.issubdtype(action_space.dtype, np.floating) else 0
    truncations = np.zeros(steps, dtype=bool)
    truncations[-1] = True
    return minari.data_collector.EpisodeBuffer(
        id=i,
        observations=obs,
        actions=np.full((steps, *action_space.shape), fill, dtype=action_space.dtype),
        rewards=np.zeros(steps, dtype=np.float64),
        terminations=np.zeros(steps, dtype=bool),
        truncations=truncations,
    )


def _env_action_space(env: str | EnvSpec | gym.Env | None) -> gym.spaces.Box | None:
    """The action space of ``env`` (an env, or an id / spec built once here) when it is a Box, else ``None``."""
    if env is None:
        return None
    space = getattr(env, "action_space", None)
    if space is None:
        made = gym.make(cast("str | EnvSpec", env))  # what has no action space is an id or a spec
        space = made.action_space
        made.close()
    return space if isinstance(space, gym.spaces.Box) else None


def save_minari_demos(
    demos: DemoSet,
    dataset_id: str,
    *,
    observation_space: gym.spaces.Box | None = None,
    action_space: gym.spaces.Box | None = None,
    env: str | EnvSpec | gym.Env | None = None,
    description: str | None = None,
    author: str | None = None,
    author_email: str | None = None,
    code_permalink: str | None = None,
    data_format: str = "hdf5",
) -> Any:
    """Write ``demos`` as the observation-only Minari dataset ``dataset_id`` under the Minari datasets root.

    Observations are stored losslessly (no JPEG encoding); cost views are not stored; the DemoSet's
    metadata is kept as JSON in the dataset's metadata (``ads_demo_metadata``) and restored by
    :func:`load_minari_demos`.

    :param demos: the demos
    :param dataset_id: Minari id, ``(namespace/)name-v<version>``; an existing id raises ``FileExistsError``
    :param observation_space: default a Box of the demos' shape and dtype (unbounded floats, full int range),
        or the env's when ``env`` is given
    :param action_space: a Box whose shape the NaN (float) / 0 (int) actions take; default the ``env``'s action
        space when ``env`` is given (and a Box), else ``Box(-inf, inf, (1,))``
    :param env: optional env id / spec / env recorded as the dataset's env (Minari builds it once)
    :param description: dataset description (default: says observation-only)
    :param author: dataset author(s), for Minari's metadata
    :param author_email: contact, for Minari's metadata
    :param code_permalink: link to the code that made the demos
    :param data_format: Minari storage, ``"hdf5"`` (h5py) or ``"arrow"`` (pyarrow)
    :return: the ``minari.MinariDataset`` written
    """
    minari = _import_minari()
    if action_space is None:
        action_space = _env_action_space(env) or gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    if not isinstance(action_space, gym.spaces.Box):
        raise TypeError(f"action_space must be a gymnasium Box (observation-only actions), got {action_space}.")
    if observation_space is None and env is None:
        observation_space = _default_space(demos)
    if observation_space is not None:
        demos.validate(observation_space)
    if (minari_datasets_root() / dataset_id).exists():
        raise FileExistsError(
            f"Minari dataset {dataset_id!r} already exists under {minari_datasets_root()}: pick another id or "
            f"version, or delete it first (minari.delete_dataset({dataset_id!r}))."
        )
    buffers = [_episode_buffer(minari, i, obs, action_space) for i, obs in enumerate(demos.observations)]
    dataset = minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=env,
        observation_space=observation_space,
        action_space=action_space,
        algorithm_name="expert demos (observation-only)",
        author=author,
        author_email=author_email,
        code_permalink=code_permalink,
        description=description or OBSERVATION_ONLY,
        data_format=data_format,
        jpeg_encoding=False,
    )
    dataset.storage.update_metadata({DEMO_METADATA_KEY: metadata_json(demos.metadata), "observation_only": True})
    return dataset
