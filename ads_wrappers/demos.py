"""Expert demonstrations (observations only) for imitation from observation.

A :class:`DemoSet` holds N demos, each an array of ``T_i`` observations (lengths may differ),
optionally a second view of the same frames for the cost encoder (e.g. 224 px renders), and
JSON-serialisable metadata. It can be built from arrays, video files, policy rollouts or a local
Minari dataset (and written as one), checked against an environment's observation space, and saved
to / loaded from ``.npz``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from ads_wrappers.atomic import atomic_write
from ads_wrappers.demo_checks import DemoValidationError, check_metadata, check_sequences, check_space, metadata_json
from ads_wrappers.video_io import read_video

FORMAT_VERSION = 1
"""Version of the ``.npz`` layout written by :meth:`DemoSet.save`."""

_OBS_KEY = "obs_{}"
_VIEW_KEY = "view_{}"


class DemoCollectionError(RuntimeError):
    """Raised when :meth:`DemoSet.from_policy` cannot collect the requested demos."""


class AttemptsExhaustedError(DemoCollectionError):
    """:meth:`DemoSet.from_policy` ran out of attempts: ``kept`` of ``wanted`` demos after ``attempts`` episodes,
    ``successes`` of them successful (command lines name their own flags from these)."""

    def __init__(self, kept: int, wanted: int, attempts: int, successes: int) -> None:
        self.kept, self.wanted, self.attempts, self.successes = kept, wanted, attempts, successes
        super().__init__(_attempts_message(kept, wanted, attempts, successes))


@dataclass(eq=False, repr=False)
class DemoSet:
    """A set of expert demonstrations made of observations only.

    The constructor converts every entry to a numpy array and validates the set
    (see :meth:`validate`), so an instance is always well formed.

    :param observations: one array per demo, each of shape ``(T_i, *obs_shape)`` with ``T_i >= 2``;
        lengths may differ between demos, shapes and dtypes may not.
    :param cost_views: optional second view of every demo (e.g. ``(T_i, 224, 224, 3)`` uint8 renders
        fed to the cost encoder), one per demo, with the same ``T_i`` as ``observations``.
    :param metadata: JSON-serialisable description (task, obs_type, camera, frame_skip, source, ...).
    """

    observations: list[np.ndarray]
    cost_views: list[np.ndarray] | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.observations = [np.asarray(demo) for demo in self.observations]
        if self.cost_views is not None:
            self.cost_views = [np.asarray(view) for view in self.cost_views]
        self.metadata = dict(self.metadata or {})
        self.validate()

    # ------------------------------------------------------------------ container protocol
    def __len__(self) -> int:
        return len(self.observations)

    def __getitem__(self, index: int) -> np.ndarray:
        return self.observations[index]

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self.observations)

    def __repr__(self) -> str:
        views = "" if self.cost_views is None else f", cost_view_shape={self.cost_views[0].shape[1:]}"
        return (
            f"DemoSet(num_demos={len(self)}, lengths={self.lengths}, obs_shape={self.obs_shape}, "
            f"dtype={self.dtype}{views}, metadata={self.metadata})"
        )

    @property
    def lengths(self) -> list[int]:
        """Number of frames of each demo."""
        return [int(demo.shape[0]) for demo in self.observations]

    @property
    def obs_shape(self) -> tuple[int, ...]:
        """Shape of a single observation (without the time axis)."""
        return tuple(self.observations[0].shape[1:])

    @property
    def dtype(self) -> np.dtype:
        """Dtype shared by all demos."""
        return self.observations[0].dtype

    # ------------------------------------------------------------------ validation
    def validate(self, observation_space: gym.spaces.Box | None = None) -> None:
        """Check the set is usable, and optionally that it matches an environment.

        :param observation_space: the training env's observation space; when given, the demos'
            observation shape must equal it and their dtype must cast safely to it.
        :raises DemoValidationError: with a message naming the problem and how to fix it.
        """
        if len(self.observations) == 0:
            raise DemoValidationError(
                "DemoSet is empty: pass at least one demo, e.g. DemoSet.from_arrays([demo]) with demo of "
                "shape (T, *obs_shape)."
            )
        check_sequences(self.observations, "observations")
        if self.cost_views is not None:
            self._validate_cost_views()
        check_metadata(self.metadata)
        if observation_space is not None:
            check_space(self.observations, observation_space)

    def _validate_cost_views(self) -> None:
        assert self.cost_views is not None
        if len(self.cost_views) != len(self.observations):
            raise DemoValidationError(
                f"{len(self.cost_views)} cost views for {len(self.observations)} demos: give exactly one "
                "cost view per demo (or cost_views=None)."
            )
        check_sequences(self.cost_views, "cost_views")
        for i, (obs, view) in enumerate(zip(self.observations, self.cost_views)):
            if len(view) != len(obs):
                raise DemoValidationError(
                    f"cost_views[{i}] has {len(view)} frames but observations[{i}] has {len(obs)}: record "
                    "the cost view at the same steps as the observations (after reset and after every step)."
                )

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike[str], *, compressed: bool = False) -> Path:
        """Write the set to an ``.npz`` file atomically.

        Written by :func:`ads_wrappers.atomic.atomic_write`: the data go to an unnamed file in the
        destination directory (Linux ``O_TMPFILE``), which is flushed, fsynced, and only then named
        and moved over ``path`` with :func:`os.replace`; a crash or kill never leaves a partial file at
        ``path`` (a previous file there stays intact) nor a stray temporary file. Where unnamed files
        are unsupported, a killed save can leave a ``.NAME.*.tmp`` beside ``path``; the next save of
        ``path`` removes it.

        :param path: destination; ``.npz`` is appended when missing; parent directories are created.
        :param compressed: write with :func:`numpy.savez_compressed` (smaller, slower) instead of
            :func:`numpy.savez`.
        :return: the path written.
        """
        self.validate()
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        payload: dict[str, Any] = self._to_payload()  # array names, never np.savez's own keywords
        writer = np.savez_compressed if compressed else np.savez
        return atomic_write(path, lambda f: writer(f, **payload))

    def _to_payload(self) -> dict[str, np.ndarray]:
        payload = {_OBS_KEY.format(i): demo for i, demo in enumerate(self.observations)}
        for i, view in enumerate(self.cost_views or []):
            payload[_VIEW_KEY.format(i)] = view
        payload["metadata"] = np.array(metadata_json(self.metadata))
        payload["format_version"] = np.array(FORMAT_VERSION, dtype=np.int64)
        payload["num_demos"] = np.array(len(self), dtype=np.int64)
        payload["has_cost_views"] = np.array(self.cost_views is not None)
        return payload

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> DemoSet:
        """Read a set written by :meth:`save` (``allow_pickle=False``) and validate it.

        :param path: an ``.npz`` file written by :meth:`save`.
        :raises FileNotFoundError: when ``path`` does not exist.
        :raises DemoValidationError: when the file is not a demo file, is corrupted, or holds invalid demos.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(
                f"demo file not found: {path}. Create one with DemoSet.save() (e.g. via examples/generate_demos)."
            )
        with open(path, "rb") as f:
            magic = f.read(6)
        if not magic.startswith((b"PK", b"\x93NUMPY")):  # neither a zip archive (.npz) nor an .npy array
            raise DemoValidationError(
                f"{path} is not a demo .npz file (DemoSet.load reads the zip archives DemoSet.save writes; this "
                "file is no zip archive): the file is corrupted or not a DemoSet file; regenerate it with "
                "DemoSet.save() (e.g. python -m examples.generate_demos --out FILE.npz)."
            )
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as e:
            raise DemoValidationError(
                f"{path} cannot be read as an .npz file ({type(e).__name__}: {e}): the file is corrupted or "
                "not a DemoSet file; regenerate it with DemoSet.save()."
            ) from e
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise DemoValidationError(
                f"{path} holds a single array, not a DemoSet archive: wrap it with "
                "DemoSet.from_arrays(...) and save it with DemoSet.save()."
            )
        with data:
            fields = _read_payload(data, path)
        try:
            return cls(*fields)
        except DemoValidationError as e:
            raise DemoValidationError(f"{path}: {e}") from e

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_arrays(
        cls,
        arrays: Sequence[np.ndarray] | np.ndarray,
        cost_views: Sequence[np.ndarray] | np.ndarray | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> DemoSet:
        """Build a set from in-memory arrays (not copied when already numpy arrays).

        :param arrays: one ``(T_i, *obs_shape)`` array per demo, or one stacked ``(N, T, *obs_shape)`` array.
        :param cost_views: optional per-demo second view with the same lengths.
        :param metadata: JSON-serialisable description.
        """
        views = None if cost_views is None else list(cost_views)
        return cls(list(arrays), views, dict(metadata or {}))

    @classmethod
    def from_videos(
        cls,
        paths: Sequence[str | os.PathLike[str]] | str | os.PathLike[str],
        size: tuple[int, int] | None = None,
        channels_first: bool = False,
        metadata: Mapping[str, Any] | None = None,
    ) -> DemoSet:
        """Build a set with one demo per video file (any format :class:`cv2.VideoCapture` reads).

        Frames are converted from OpenCV's BGR to RGB ``uint8``.

        :param paths: video files, one demo each (a single path is accepted too).
        :param size: optional ``(height, width)`` to resize every frame to, with ``cv2.INTER_AREA``.
        :param channels_first: store frames as ``(T, 3, H, W)`` instead of ``(T, H, W, 3)``.
        :param metadata: extra metadata, merged over ``source``, ``videos`` and ``fps``.
        """
        if isinstance(paths, str | os.PathLike):
            paths = [paths]
        videos, fps = [], []
        for path in paths:
            frames, rate = read_video(Path(path), size)
            videos.append(frames.transpose(0, 3, 1, 2) if channels_first else frames)
            fps.append(rate)
        info: dict[str, Any] = {
            "source": "video",
            "videos": [str(p) for p in paths],
            "fps": fps,
            "channels_first": channels_first,
        }
        info.update(metadata or {})
        return cls(videos, None, info)

    @classmethod
    def from_minari(
        cls,
        dataset: Any,
        *,
        obs_key: str | None = None,
        episodes: Sequence[int] | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> DemoSet:
        """Build a set from a *local* Minari dataset: one demo per episode, its observations only.

        Needs the optional ``minari`` extra; nothing is downloaded. See
        :func:`ads_wrappers.minari_io.load_minari_demos` for the parameters and errors.

        :param dataset: a dataset id under the Minari datasets root (``MINARI_DATASETS_PATH``), a dataset
            directory, or a ``minari.MinariDataset``
        :param obs_key: for Dict observations, the Box key to keep
        :param episodes: episode indices to keep (default all)
        :param metadata: extra metadata, merged over ``source``, ``minari_dataset_id``, ...
        """
        from ads_wrappers.minari_io import load_minari_demos

        return load_minari_demos(dataset, obs_key=obs_key, episodes=episodes, metadata=metadata)

    def to_minari(self, dataset_id: str, **kwargs: Any) -> Any:
        """Write the set as an observation-only Minari dataset (actions NaN, rewards 0; needs the ``minari`` extra).

        See :func:`ads_wrappers.minari_io.save_minari_demos` for the keyword arguments
        (``observation_space``, ``action_space``, ``env``, ``description``, ``author``, ...).

        :param dataset_id: Minari id ``(namespace/)name-v<version>`` under the Minari datasets root
        :return: the ``minari.MinariDataset`` written
        """
        from ads_wrappers.minari_io import save_minari_demos

        return save_minari_demos(self, dataset_id, **kwargs)

    @classmethod
    def from_policy(
        cls,
        env: gym.Env,
        policy: Callable[[Any], Any],
        num_demos: int,
        *,
        max_attempts: int | None = None,
        require_success: bool = True,
        success_key: str = "success",
        policy_obs_key: str | None = None,
        cost_view: Callable[[gym.Env], np.ndarray] | None = None,
        seed: int | None = None,
        progress: bool = True,
        max_episode_steps: int | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> DemoSet:
        """Roll out ``policy`` in ``env`` until ``num_demos`` episodes are kept.

        Each demo stores the reset observation and the observation after every step (T + 1 frames).

        :param env: any Gymnasium env (it should end episodes itself, e.g. through a ``TimeLimit``).
        :param policy: ``policy(obs) -> action``; a scripted expert or a trained agent.
        :param num_demos: number of episodes to keep.
        :param max_attempts: episodes to try at most (default ``5 * num_demos``).
        :param require_success: keep only episodes where ``info[success_key]`` is truthy on some step.
        :param success_key: info key of the env's success flag; with ``require_success`` the first
            episode's step infos must contain it.
        :param policy_obs_key: when given, the policy receives ``info[policy_obs_key]`` (from reset and step
            infos) instead of the observation, e.g. the state vector for a pixel env's scripted expert.
        :param cost_view: optional ``cost_view(env) -> array`` called after reset and after every step
            (e.g. a 224 px render for the cost encoder); stored in ``cost_views``.
        :param seed: when given, attempt ``a`` resets with ``seed=seed + a``.
        :param progress: show a tqdm progress bar.
        :param max_episode_steps: optional cap on an episode's steps (truncates it), for envs without
            a time limit.
        :param metadata: extra metadata, merged over the collection statistics.
        :raises DemoCollectionError: when the env never reports ``success_key``, ``policy_obs_key`` is missing
            from an info, or ``max_attempts`` is exhausted.
        """
        if num_demos < 1:
            raise ValueError(f"num_demos must be >= 1, got {num_demos}")
        max_attempts = 5 * num_demos if max_attempts is None else max_attempts
        roll = _Rollout(env, policy, success_key, policy_obs_key, cost_view, max_episode_steps)
        kept_obs: list[np.ndarray] = []
        kept_views: list[np.ndarray] = []
        kept_returns: list[float] = []
        attempts = successes = 0
        ever_reported = False
        with tqdm(total=num_demos, desc="demos", disable=not progress) as bar:
            while len(kept_obs) < num_demos:
                if attempts >= max_attempts:
                    raise AttemptsExhaustedError(len(kept_obs), num_demos, attempts, successes)
                obs, views, success, reported = roll.episode(None if seed is None else seed + attempts)
                episode_return = roll.last_return
                attempts += 1
                successes += int(success)
                ever_reported = ever_reported or reported
                if require_success and not ever_reported:
                    raise DemoCollectionError(
                        f"the env never reported info[{success_key!r}] during a whole episode: pass the "
                        "right success_key, or require_success=False to keep every episode."
                    )
                if success or not require_success:
                    kept_obs.append(obs)
                    kept_returns.append(episode_return)
                    if views is not None:
                        kept_views.append(views)
                    bar.update(1)
                shown = {"success_rate": f"{successes / attempts:.0%}"} if ever_reported else {}
                if kept_returns:  # the env's own return of the demos kept so far
                    shown["return"] = f"{np.mean(kept_returns):.4g}"
                bar.set_postfix(attempts=attempts, **shown)
        info: dict[str, Any] = {
            "source": "policy",
            "env_id": env.spec.id if env.spec is not None else None,
            "attempts": attempts,
            # "unknown" when the env never reported its success flag: nothing was measured
            "success_rate": successes / attempts if ever_reported else "unknown",
            "returns": [float(r) for r in kept_returns],  # each kept demo's env return
            "require_success": require_success,
            "success_key": success_key,
            "seed": seed,
        }
        info.update(metadata or {})
        demos = cls(kept_obs, kept_views if cost_view is not None else None, info)
        if isinstance(env.observation_space, gym.spaces.Box):
            demos.validate(env.observation_space)
        return demos


# ---------------------------------------------------------------------- rollouts
class _Rollout:
    """Runs single episodes for :meth:`DemoSet.from_policy`."""

    def __init__(
        self,
        env: gym.Env,
        policy: Callable[[Any], Any],
        success_key: str,
        policy_obs_key: str | None,
        cost_view: Callable[[gym.Env], np.ndarray] | None,
        max_episode_steps: int | None,
    ) -> None:
        self.env = env
        self.policy = policy
        self.success_key = success_key
        self.policy_obs_key = policy_obs_key
        self.cost_view = cost_view
        self.max_episode_steps = max_episode_steps
        self.last_return = 0.0  # the env's return of the last episode

    def _policy_input(self, obs: Any, info: dict[str, Any]) -> Any:
        if self.policy_obs_key is None:
            return obs
        if self.policy_obs_key not in info:
            raise DemoCollectionError(
                f"policy_obs_key={self.policy_obs_key!r} is not in the env's info (keys: {sorted(info)}): "
                "add a wrapper that puts the policy's input there, or pass policy_obs_key=None."
            )
        return info[self.policy_obs_key]

    def episode(self, seed: int | None) -> tuple[np.ndarray, np.ndarray | None, bool, bool]:
        """Run one episode.

        :param seed: reset seed, or None.
        :return: stacked observations, stacked cost views (or None), success flag, whether the
            success key appeared in any step info.
        """
        obs, info = self.env.reset(seed=seed)
        frames = [np.array(obs, copy=True)]
        views = [] if self.cost_view is None else [np.array(self.cost_view(self.env), copy=True)]
        success = reported = False
        steps, self.last_return = 0, 0.0
        while True:
            action = self.policy(self._policy_input(obs, info))
            obs, reward, terminated, truncated, info = self.env.step(action)
            steps += 1
            self.last_return += float(reward)
            frames.append(np.array(obs, copy=True))
            if self.cost_view is not None:
                views.append(np.array(self.cost_view(self.env), copy=True))
            reported = reported or self.success_key in info
            success = success or bool(info.get(self.success_key, False))
            capped = self.max_episode_steps is not None and steps >= self.max_episode_steps
            if terminated or truncated or capped:
                break
        return np.stack(frames), (np.stack(views) if self.cost_view is not None else None), success, reported


def _attempts_message(kept: int, wanted: int, attempts: int, successes: int) -> str:
    rate = successes / attempts if attempts else 0.0
    return (
        f"kept only {kept}/{wanted} demos after max_attempts={attempts} episodes (success rate {rate:.1%}): "
        "raise max_attempts, check the policy (and success_key), or pass require_success=False."
    )


# ---------------------------------------------------------------------- npz helpers
def _read_payload(
    data: np.lib.npyio.NpzFile, path: Path
) -> tuple[list[np.ndarray], list[np.ndarray] | None, dict[str, Any]]:
    """Extract (observations, cost_views, metadata) from an open archive written by ``save``."""
    if "format_version" not in data.files:
        raise DemoValidationError(
            f"{path} is an .npz archive but not a DemoSet file (no 'format_version' entry): build one with "
            "DemoSet.from_arrays(...) and save it with DemoSet.save()."
        )
    try:
        version = int(data["format_version"])
        if version > FORMAT_VERSION:
            raise DemoValidationError(
                f"{path} uses DemoSet format {version}, newer than this library's {FORMAT_VERSION}: upgrade "
                "ads_wrappers."
            )
        num = int(data["num_demos"])
        observations = [data[_OBS_KEY.format(i)] for i in range(num)]
        views = [data[_VIEW_KEY.format(i)] for i in range(num)] if bool(data["has_cost_views"]) else None
        metadata = json.loads(str(data["metadata"]))
    except DemoValidationError:
        raise
    except Exception as e:
        raise DemoValidationError(
            f"{path} is corrupted or incomplete ({type(e).__name__}: {e}); regenerate it with DemoSet.save()."
        ) from e
    return observations, views, metadata
