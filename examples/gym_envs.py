"""Any registered Gymnasium env for ``ads-train --env`` / ``ads-demos --env``: making it, its success flag,
and the expert a user already has (an SB3 model zip or a ``module:function`` policy).

Meta-World stays a first-class ``--task`` (scripted experts, cameras, action repeat 2); ``--env ENV_ID``
takes any env whose observation space is a ``Box`` of state vectors, with ``--env-kwargs`` passed to
``gymnasium.make``; ``--obs pixels`` replaces the observation by the env's own render
(:class:`PixelObservation`: the last frames, resized, channel-first, as the Meta-World pixel envs).
Success is read from ``info["success"]``, or ``info["is_success"]`` (SB3's key), copied to
``info["success"]`` by :class:`SuccessFlag`; an env that reports neither has no success rate, and its
evaluations report the env's return.

Example::

    >>> env = make_gym_env("Pendulum-v1", seed=0)
    >>> env.observation_space.shape
    (3,)
    >>> parse_env_kwargs('{"g": 9.81}')
    {'g': 9.81}
"""

from __future__ import annotations

import importlib
import json
import os
import sys
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, SupportsFloat

import cv2
import gymnasium as gym
import numpy as np

__all__ = [
    "ActionRepeat",
    "PixelObservation",
    "SuccessFlag",
    "UserFunction",
    "load_features",
    "load_policy",
    "make_gym_env",
    "parse_env_kwargs",
    "reacher_expert",
    "reacher_goal_features",
]


class SuccessFlag(gym.Wrapper):
    """Copies ``info["is_success"]`` (SB3's key) to ``info["success"]`` (the key ADS reads) if only it is set."""

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "success" not in info and "is_success" in info:
            info = {**info, "success": info["is_success"]}
        return obs, reward, terminated, truncated, info


class ActionRepeat(gym.Wrapper):
    """Repeat each action ``repeat`` times, summing the rewards (``--action-repeat``; 1 leaves the env as it is)."""

    def __init__(self, env: gym.Env, repeat: int) -> None:
        super().__init__(env)
        self.repeat = int(repeat)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        total = 0.0
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, info


class PixelObservation(gym.Wrapper):
    """The env's own render (``render_mode="rgb_array"``) as the observation: the last ``frame_stack`` RGB
    frames, resized to ``size`` x ``size`` (area interpolation), channel-first ``uint8 (3 * frame_stack,
    size, size)``, oldest first; a reset fills the stack with its first frame. The state observation is
    kept in ``info["state"]`` (for an expert that reads states, ``DemoSet.from_policy(policy_obs_key=...)``).
    """

    def __init__(self, env: gym.Env, size: int = 84, frame_stack: int = 3) -> None:
        super().__init__(env)
        if env.render_mode != "rgb_array":
            raise ValueError(f"PixelObservation needs render_mode='rgb_array', the env has {env.render_mode!r}")
        self.size, self.frame_stack = int(size), int(frame_stack)
        self.observation_space = gym.spaces.Box(0, 255, (3 * self.frame_stack, self.size, self.size), np.uint8)
        self._frames: deque[np.ndarray] = deque(maxlen=self.frame_stack)

    def _frame(self) -> np.ndarray:
        image = np.asarray(self.env.render())
        if image.shape[:2] != (self.size, self.size):
            image = cv2.resize(image, (self.size, self.size), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(image[..., :3].transpose(2, 0, 1), dtype=np.uint8)

    def _observation(self) -> np.ndarray:
        return np.concatenate(self._frames, axis=0)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        state, info = self.env.reset(**kwargs)
        frame = self._frame()
        self._frames.extend([frame] * self.frame_stack)
        return self._observation(), {**info, "state": state}

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        state, reward, terminated, truncated, info = self.env.step(action)
        self._frames.append(self._frame())
        return self._observation(), reward, terminated, truncated, {**info, "state": state}


def parse_env_kwargs(text: str | None) -> dict[str, Any]:
    """``--env-kwargs``: a JSON object (``'{"reward_control_weight": 0.1}'``), else a ``ValueError`` saying so."""
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"--env-kwargs must be a JSON object, e.g. '{{\"key\": 1}}' ({err})") from None
    if not isinstance(value, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, got {type(value).__name__}")
    return value


def make_gym_env(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    seed: int | None = None,
    action_repeat: int = 1,
    max_episode_steps: int | None = None,
    pixels: tuple[int, int] | None = None,
) -> gym.Env:
    """``gymnasium.make(env_id, **env_kwargs)`` with :class:`SuccessFlag` (and :class:`ActionRepeat`), seeded.

    :param pixels: ``(size, frame_stack)``: observe the env's render through :class:`PixelObservation`
        (MuJoCo envs render through EGL on a Linux machine without a display when ``MUJOCO_GL`` is unset)
    :raises ValueError: for an unknown id, bad kwargs, or an observation space that is not a ``Box``
    """
    kwargs = dict(env_kwargs or {})
    if pixels is not None:
        if sys.platform == "linux" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            os.environ.setdefault("MUJOCO_GL", "egl")  # headless Linux: before gymnasium imports MuJoCo
        kwargs.setdefault("render_mode", "rgb_array")
    try:
        env = gym.make(env_id, max_episode_steps=max_episode_steps, **kwargs)
    except gym.error.Error as err:  # unknown id, missing dependency, ...
        raise ValueError(f"--env {env_id}: {err}") from None
    except TypeError as err:
        raise ValueError(f"--env {env_id}: {err} (check --env-kwargs)") from None
    if not isinstance(env.observation_space, gym.spaces.Box):
        env.close()
        raise ValueError(
            f"--env {env_id}: its observation space is {env.observation_space}, not a Box of state vectors; "
            "ADS compares observations frame by frame (flatten Dict observations with gymnasium's "
            "FlattenObservation in your own code)."
        )
    if not isinstance(env.action_space, gym.spaces.Box):
        env.close()
        raise ValueError(
            f"--env {env_id}: its action space is {env.action_space}, not a Box of continuous actions; the "
            "learners here (TD3, SAC, DrQ-v2, BCO) need one: choose an env with continuous actions."
        )
    env = SuccessFlag(env)
    if action_repeat > 1:
        env = ActionRepeat(env, action_repeat)
    if pixels is not None:
        env = PixelObservation(env, *pixels)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


def load_policy(spec: str, env: gym.Env) -> Callable[[Any], Any]:
    """``policy(obs) -> action`` from an SB3 model zip (``path.zip[:ALGO]``, ALGO default from the zip's
    class name tried over SB3's algorithms) or a ``module:function`` taking the observation.

    An SB3 zip is unpickled: pass only a file whose author you trust.

    :raises ValueError: naming what could not be loaded
    """
    path, _, algo = spec.partition(".zip")
    if spec.endswith(".zip") or algo.startswith(":"):
        return _sb3_policy(Path(path + ".zip"), algo.lstrip(":") or None)
    return _import_function(spec, "--policy", "an SB3 model zip (model.zip[:td3]) or module:function")


def load_features(spec: str) -> Callable[[np.ndarray], np.ndarray]:
    """The cost features of ``--cost-features module:function``: a function mapping a batch of observations
    ``(n, obs_dim)`` to features ``(n, d)``, applied to the demos and the agent alike (the OT cost and the
    progress recognizer compare these instead of the raw states).

    :raises ValueError: naming what could not be loaded
    """
    return _import_function(spec, "--cost-features", "module:function (e.g. examples.gym_envs:reacher_goal_features)")


def _import_function(spec: str, flag: str, expected: str) -> Callable[..., Any]:
    module_name, sep, function = spec.partition(":")
    if not sep or not module_name or not function:
        raise ValueError(f"{flag} {spec!r}: give {expected}")
    try:
        module = _import_module(module_name)
    except ImportError as err:
        raise ValueError(f"{flag} {spec!r}: cannot import {module_name} ({err})") from None
    fn = getattr(module, function, None)
    if not callable(fn):
        raise ValueError(f"{flag} {spec!r}: {module_name} has no function {function}")
    return UserFunction(fn, f"{flag} {spec}")


def _import_module(name: str) -> Any:
    """``importlib.import_module``; ``examples.X`` (a checkout's name) falls back to ``ads_examples.X``, the name
    the installed commands (``ads-train``, ``ads-demos``) see the same scripts under. Only a missing ``examples.X``
    (or a package above it) falls back; an import that fails inside the module names what it lacks."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as err:
        top, _, rest = name.partition(".")
        if top != "examples" or not _is_on_path(err.name, name):
            raise
        alt = "ads_examples" + ("." + rest if rest else "")
        try:
            return importlib.import_module(alt)
        except ModuleNotFoundError as alt_err:
            if not _is_on_path(alt_err.name, alt):
                raise  # the installed module exists and lacks a dependency: name it
            raise ModuleNotFoundError(f"{err} (nor {alt})", name=err.name) from None


def _is_on_path(missing: str | None, name: str) -> bool:
    """Whether ``missing`` is ``name`` or a package above it (``a`` or ``a.b`` for ``a.b.c``)."""
    return missing is not None and (missing == name or name.startswith(missing + "."))


class UserFunction:
    """A function a command line names, whose wrong signature (a ``TypeError`` from its call) is a
    ``ValueError`` naming the flag (a one-line error, not a traceback from inside it)."""

    def __init__(self, fn: Callable[..., Any], label: str) -> None:
        self.fn, self.label = fn, label

    def __call__(self, *args: Any) -> Any:
        try:
            return self.fn(*args)
        except TypeError as err:
            raise ValueError(
                f"{self.label}: calling it failed (TypeError: {' '.join(str(err).split())[:160]}); name a "
                "function taking the observations (an array) and returning an array."
            ) from None


def _sb3_policy(path: Path, algo: str | None) -> Callable[[Any], Any]:
    import stable_baselines3 as sb3

    if not path.is_file():
        raise ValueError(f"--policy: {path} does not exist")
    names = [algo.upper()] if algo else ["TD3", "SAC", "DDPG", "PPO", "A2C"]
    errors = []
    for name in names:
        cls = getattr(sb3, name, None)
        if cls is None:
            raise ValueError(f"--policy {path}:{algo}: Stable-Baselines3 has no algorithm {algo}")
        try:
            model = cls.load(path, device="cpu")
        except Exception as err:  # SB3 raises many kinds for a zip of another algorithm or a damaged file
            errors.append(f"{name}: {type(err).__name__}")
            continue
        return lambda obs: model.predict(obs, deterministic=True)[0]
    raise ValueError(f"--policy {path}: not an SB3 model zip of {', '.join(names)} ({'; '.join(errors)})")


def reacher_goal_features(observations: np.ndarray) -> np.ndarray:
    """``Reacher-v5``'s fingertip-to-target vector (the last two entries of each observation): goal-relative
    cost features for ``--cost-features``. Demos that reach different targets agree in them where the raw
    states (arm angles, the target's position) do not.

    >>> reacher_goal_features(np.arange(20.0).reshape(2, 10))
    array([[ 8.,  9.],
           [18., 19.]], dtype=float32)
    """
    return np.asarray(observations, dtype=np.float32)[..., 8:10]


def reacher_expert(obs: np.ndarray) -> np.ndarray:
    """A scripted expert for Gymnasium's ``Reacher-v5``: joint torques along the Jacobian transpose of the
    fingertip-to-target vector (obs: cos q, sin q, target xy, q velocities, fingertip - target).

    >>> a = reacher_expert(np.array([1, 1, 0, 0, 0.1, 0.1, 0, 0, 0.1, 0.0, 0.0]))
    >>> a.shape, bool(np.all(np.abs(a) <= 1))
    ((2,), True)
    """
    cos_q, sin_q = obs[0:2], obs[2:4]
    q1, q2 = np.arctan2(sin_q[0], cos_q[0]), np.arctan2(sin_q[1], cos_q[1])
    error = -np.asarray(obs[8:10], dtype=np.float64)  # target - fingertip
    l1, l2 = 0.1, 0.11
    jac = np.array(
        [
            [-l1 * np.sin(q1) - l2 * np.sin(q1 + q2), -l2 * np.sin(q1 + q2)],
            [l1 * np.cos(q1) + l2 * np.cos(q1 + q2), l2 * np.cos(q1 + q2)],
        ]
    )
    torque = 100.0 * jac.T @ error - 0.2 * np.asarray(obs[6:8], dtype=np.float64)  # ends 0.025 from the target (mean)
    return np.clip(torque, -1.0, 1.0).astype(np.float32)
