"""Meta-World environments set up like the ADS reference implementation.

The factory :func:`make_metaworld_env` returns a Gymnasium environment with

* a new random task variation (object / goal placement) at every reset, drawn from the
  environment's own seeded generator (so ``seed`` makes the sequence of variations reproducible);
* action repeat (2 by default; the reward is the sum over the repeated steps) and a time limit of
  ``ceil(episode_length / action_repeat)`` agent steps, ``episode_length`` being counted in
  environment steps like the reference code;
* ``info["success"]`` (OR over the repeated steps) and ``info["state"]`` (the 39-dim state vector,
  also on pixel environments, so that scripted experts can act on them);
* for ``obs_type="pixels"``: a channels-first stack of the last ``frame_stack`` RGB frames of the
  task's camera, turned the right way up;
* a *cost view* (:meth:`MetaWorldWrapper.cost_view`, or the picklable
  :func:`metaworld_cost_view`): a 224 x 224 RGB render of the same camera, for the cost encoder.

The task table and scripted experts are in :mod:`ads_wrappers.envs.metaworld_tasks`, the camera
renderer in :mod:`ads_wrappers.envs.mujoco_render`. ``MUJOCO_GL`` is set to ``"egl"`` when unset, before
MuJoCo is imported (headless rendering). When something imported ``mujoco`` earlier with ``MUJOCO_GL``
unset (so MuJoCo picked GLFW) and there is no display, the first render switches MuJoCo to EGL contexts
instead of failing.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, cast

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from metaworld.env_dict import ALL_V3_ENVIRONMENTS  # noqa: E402
from metaworld.sawyer_xyz_env import SawyerXYZEnv  # noqa: E402

from ads_wrappers.envs import _EXPORTS  # noqa: E402
from ads_wrappers.envs.metaworld_tasks import DEFAULT_CAMERA, DEFAULT_EPISODE_LENGTH, check_task, task_spec  # noqa: E402
from ads_wrappers.envs.mujoco_render import CameraRenderer, apply_fast_render, check_camera  # noqa: E402
from ads_wrappers.frames import frames_to_steps  # noqa: E402

__all__ = [name for name, module in _EXPORTS.items() if module == "metaworld"]  # from the one list

ObsType = Literal["state", "pixels"]
OBS_TYPES: tuple[str, ...] = ("state", "pixels")

STATE_DIM = 39
"""Size of Meta-World's (goal-observable) state vector."""


@dataclass(frozen=True)
class MetaWorldSettings:
    """Environment settings that agent and demos must share (stored as demo metadata by :meth:`as_dict`).

    ``episode_length`` and ``camera`` may be ``None``: the task's (see :meth:`for_task`). Derive variants
    with :func:`dataclasses.replace`.

    :param action_repeat: environment steps per agent step
    :param episode_length: episode length in environment steps (``None``: the task's)
    :param camera: MuJoCo camera of pixel observations and cost views (``None``: the task's)
    :param img_size: side of the agent's frames (pixels)
    :param frame_stack: number of stacked frames (pixels)
    :param cost_view_size: side of the cost view
    :param fast_render: render without shadows, reflections and multisample anti-aliasing
    :raises ValueError: for a size or count below 1

    >>> settings = MetaWorldSettings(action_repeat=4)
    >>> dataclasses.replace(settings, img_size=64).for_task("door-unlock-v3").as_dict()["camera"]
    'corner'
    """

    action_repeat: int = 2
    episode_length: int | None = None
    camera: str | None = None
    img_size: int = 84
    frame_stack: int = 3
    cost_view_size: int = 224
    fast_render: bool = False

    def __post_init__(self) -> None:
        _validate_positive(
            action_repeat=self.action_repeat,
            img_size=self.img_size,
            frame_stack=self.frame_stack,
            cost_view_size=self.cost_view_size,
            **({} if self.episode_length is None else {"episode_length": self.episode_length}),
        )

    def for_task(self, task: str) -> MetaWorldSettings:
        """These settings with the task's episode length and camera where they are ``None``.

        :raises ValueError: for an unknown task
        """
        spec = task_spec(task)
        return dataclasses.replace(
            self,
            episode_length=spec.episode_length if self.episode_length is None else self.episode_length,
            camera=spec.camera if self.camera is None else self.camera,
        )

    def as_dict(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict (the demo metadata keys)."""
        return dataclasses.asdict(self)


def _check_obs_type(obs_type: str) -> ObsType:
    """Return ``obs_type`` if it is ``"state"`` or ``"pixels"``, raise a ``ValueError`` otherwise."""
    if obs_type not in OBS_TYPES:
        raise ValueError(f"Unknown obs_type {obs_type!r}; expected one of {list(OBS_TYPES)}.")
    return cast(ObsType, obs_type)  # one of OBS_TYPES


# --------------------------------------------------------------------------------------------
# The wrapper
# --------------------------------------------------------------------------------------------


class MetaWorldWrapper(gym.Wrapper):
    """Action repeat, time limit, success / state info, pixel frame stack and cost view.

    Wraps a goal-observable Meta-World v3 environment (see :func:`make_metaworld_env`, which
    prepares it). The reward of an agent step is the **sum** of the environment rewards over the
    repeated steps (DrQ-v2 / ROT convention); ``info["success"]`` is ``True`` when the success flag
    was on in **any** of them. The other ``info`` keys are those of the last repeated step. The last
    agent step of an episode repeats the action only for the environment steps that remain, so an
    episode always lasts exactly ``episode_length`` environment steps and
    ``ceil(episode_length / action_repeat)`` agent steps, the last one returning ``truncated=True``.

    :param env: the Meta-World environment (its ``max_path_length`` is raised if needed)
    :param obs_type: ``"state"`` (float32 ``(39,)``) or ``"pixels"`` (uint8 ``(3 * frame_stack, img_size,
        img_size)``, oldest frame first)
    :param settings: the :class:`MetaWorldSettings` (``None`` entries: :data:`DEFAULT_EPISODE_LENGTH`,
        :data:`DEFAULT_CAMERA`)
    :param render_cost_view: whether :meth:`cost_view` is available
    :param overrides: fields of :class:`MetaWorldSettings` to replace (``episode_length=8``, ...)
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        env: gym.Env,
        obs_type: ObsType = "state",
        settings: MetaWorldSettings | None = None,
        *,
        render_cost_view: bool = True,
        **overrides: Any,
    ) -> None:
        super().__init__(env)
        settings = dataclasses.replace(settings or MetaWorldSettings(), **overrides)
        episode_length = DEFAULT_EPISODE_LENGTH if settings.episode_length is None else settings.episode_length
        camera = DEFAULT_CAMERA if settings.camera is None else settings.camera
        settings = dataclasses.replace(settings, episode_length=episode_length, camera=camera)
        self.settings = settings
        self.obs_type = _check_obs_type(obs_type)
        self.camera = camera
        self.episode_length = int(episode_length)
        self.action_repeat = int(settings.action_repeat)
        self.max_agent_steps = frames_to_steps(self.episode_length, self.action_repeat)
        self.img_size = int(settings.img_size)
        self.frame_stack = int(settings.frame_stack)
        self.cost_view_size = int(settings.cost_view_size)
        self.fast_render = settings.fast_render
        self.render_cost_view = render_cost_view

        base = self.base_env
        base.max_path_length = max(int(base.max_path_length), self.episode_length)
        if self.fast_render:
            apply_fast_render(base.model)
        self._agent_renderer = CameraRenderer(base.model, self.camera, self.img_size, self.fast_render)
        self._cost_renderer = CameraRenderer(base.model, self.camera, self.cost_view_size, self.fast_render)
        self._frames: deque[np.ndarray] = deque(maxlen=self.frame_stack)
        self._cost_view: np.ndarray | None = None
        self._state: np.ndarray | None = None  # the simulator's state after the last reset / step
        self._env_steps = 0
        self._agent_steps = 0
        self._needs_reset = True
        self.observation_space = self._make_observation_space()
        fps = 1.0 / (float(getattr(base, "dt", 0.0125)) * self.action_repeat)
        self.metadata = {**self.metadata, "render_fps": int(round(fps))}

    @property
    def base_env(self) -> SawyerXYZEnv:
        """The Meta-World env this wrapper is built around (``make_metaworld_env``'s)."""
        return cast(SawyerXYZEnv, self.env.unwrapped)

    # -- spaces and observations -------------------------------------------------------------

    def _make_observation_space(self) -> gym.spaces.Box:
        if self.obs_type == "pixels":
            shape = (3 * self.frame_stack, self.img_size, self.img_size)
            return gym.spaces.Box(0, 255, shape=shape, dtype=np.uint8)
        inner = cast(gym.spaces.Box, self.env.observation_space)  # Meta-World's states
        low = np.asarray(inner.low, dtype=np.float32)
        high = np.asarray(inner.high, dtype=np.float32)
        return gym.spaces.Box(low, high, dtype=np.float32)

    def _observe(self, state: np.ndarray, reset: bool) -> np.ndarray:
        """Agent observation after a reset or a step (renders a frame for pixel observations)."""
        if self.obs_type == "state":
            return state.copy()
        frame = self._agent_renderer.render(self.base_env.data).transpose(2, 0, 1)
        if reset:
            self._frames.extend([frame] * self.frame_stack)
        else:
            self._frames.append(frame)
        return np.concatenate(list(self._frames), axis=0)

    # -- Gymnasium API -------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode with a new random task variation.

        :param seed: when given, reseed the generator of task variations (and the action space)
        :param options: unused
        :return: ``(observation, info)``, info holding ``success`` (False) and ``state``
        """
        if seed is not None:
            self.base_env.seed(int(seed))
        raw_obs, info = self.env.reset(options=options)
        self._env_steps = 0
        self._agent_steps = 0
        self._needs_reset = False
        self._cost_view = None
        state = np.asarray(raw_obs, dtype=np.float32)
        self._state = state.copy()
        info = dict(info)
        info["success"] = False
        info["state"] = state.copy()
        return self._observe(state, reset=True), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Repeat ``action`` for ``action_repeat`` environment steps (fewer at the episode's end).

        :param action: action of shape ``(4,)``
        :return: ``(observation, summed reward, terminated, truncated, info)``
        """
        if self._needs_reset:
            raise RuntimeError("Call reset() before step() (the episode is over or never started).")
        n_repeats = min(self.action_repeat, self.episode_length - self._env_steps)
        total_reward, success, terminated = 0.0, False, False
        raw_obs: Any = None
        info: dict[str, Any] = {}
        for _ in range(n_repeats):
            raw_obs, reward, terminated, _, info = self.env.step(action)
            self._env_steps += 1
            total_reward += float(reward)
            success = success or bool(info.get("success", False))
            if terminated:
                break
        self._agent_steps += 1
        truncated = self._env_steps >= self.episode_length and not terminated
        self._needs_reset = bool(terminated or truncated)
        self._cost_view = None
        state = np.asarray(raw_obs, dtype=np.float32)
        self._state = state.copy()
        info = dict(info)
        info["success"] = success
        info["state"] = state.copy()
        return self._observe(state, reset=False), total_reward, bool(terminated), truncated, info

    # -- rendering -----------------------------------------------------------------------------

    def cost_view(self) -> np.ndarray:
        """Latest ``cost_view_size x cost_view_size x 3`` uint8 render of the task's camera.

        It shows the state after the last ``reset()`` / ``step()``. It is rendered at most once per
        step: on the first call after the step, then cached (repeated calls do not re-render, and
        environments whose cost view is never asked for never render it).

        :return: the image (a read-only view; copy it to modify)
        :raises RuntimeError: before the first reset, or when built with ``render_cost_view=False``
        """
        if not self.render_cost_view:
            raise RuntimeError("This environment was made with render_cost_view=False.")
        if self._cost_view is None:
            if self._needs_reset and self._agent_steps == 0:
                raise RuntimeError("Call reset() before cost_view().")
            image = self._cost_renderer.render(self.base_env.data)
            image.flags.writeable = False
            self._cost_view = image
        return self._cost_view

    def state_view(self) -> np.ndarray:
        """The simulator's float32 ``(39,)`` state after the last ``reset()`` / ``step()``, whatever the agent
        observes: the cost input of ``--cost-encoder state`` (a pixel policy, an OT cost on states).

        :raises RuntimeError: before the first reset
        """
        if self._state is None:
            raise RuntimeError("Call reset() before state_view().")
        return self._state.copy()

    @property
    def render_mode(self) -> str | None:  # type: ignore[override]  # gym.Wrapper's is an attribute
        """Always ``"rgb_array"``: :meth:`render` returns the cost view."""
        return "rgb_array"

    def render(self) -> np.ndarray:
        """The cost view (see :meth:`cost_view`), e.g. for video recording."""
        return np.array(self.cost_view())

    @property
    def env_steps(self) -> int:
        """Environment steps taken in the current episode."""
        return self._env_steps

    @property
    def agent_steps(self) -> int:
        """Agent steps taken in the current episode."""
        return self._agent_steps

    def close(self) -> None:
        """Free the render contexts and close the environment."""
        self._agent_renderer.close()
        self._cost_renderer.close()
        super().close()


def _validate_positive(**values: int) -> None:
    """Raise a ``ValueError`` for any value below 1."""
    for name, value in values.items():
        if int(value) < 1:
            raise ValueError(f"{name} must be >= 1, got {value!r}.")


# --------------------------------------------------------------------------------------------
# Factory
# --------------------------------------------------------------------------------------------


def _make_base_env(task: str, seed: int | None) -> SawyerXYZEnv:
    """Goal-observable Meta-World env that draws a new seeded task variation at every reset."""
    env = ALL_V3_ENVIRONMENTS[task]()
    env._partially_observable = False  # goal position in the state (the experts need it)
    env.__dict__.pop("sawyer_observation_space", None)  # recompute the cached space
    env.observation_space = env.sawyer_observation_space
    env._freeze_rand_vec = False  # new variation at every reset ...
    env.seeded_rand_vec = True  # ... drawn from env.np_random, not the global generator
    env._set_task_called = True
    if seed is not None:
        env.seed(int(seed))
    return env


def make_metaworld_env(
    task: str,
    obs_type: ObsType = "state",
    *,
    seed: int | None = None,
    settings: MetaWorldSettings | None = None,
    render_cost_view: bool = True,
    **overrides: Any,
) -> MetaWorldWrapper:
    """Meta-World v3 task set up like the ADS reference implementation.

    :param task: Meta-World v3 task name, e.g. ``"basketball-v3"`` (see :func:`list_tasks`)
    :param obs_type: ``"state"`` (float32 ``(39,)``) or ``"pixels"`` (uint8 ``(3 * frame_stack, img_size,
        img_size)``)
    :param seed: seed of the task variations drawn at each reset (``None``: random)
    :param settings: action repeat, episode length (environment steps; the agent sees
        ``ceil(episode_length / action_repeat)`` steps), camera (one of ``topview``, ``corner``,
        ``corner2``, ``corner3``, ``corner4``, ``behindGripper``, ``gripperPOV``), frame sizes, frame
        stack and fast rendering (without shadows, reflections and multisample anti-aliasing: several
        times faster in software rendering; images differ slightly, so use the same setting for demos
        and agent) -- see :class:`MetaWorldSettings`; ``None`` entries are the task's (:func:`task_spec`)
    :param render_cost_view: whether :meth:`MetaWorldWrapper.cost_view` is available
    :param overrides: fields of :class:`MetaWorldSettings` to replace, e.g. ``action_repeat=4``
        (the keyword arguments of earlier versions)
    :return: the wrapped environment
    :raises ValueError: for an unknown task, obs_type or camera, or a size below 1
    """
    task = check_task(task)
    obs_type = _check_obs_type(obs_type)
    settings = dataclasses.replace(settings or MetaWorldSettings(), **overrides).for_task(task)
    base = _make_base_env(task, seed)
    check_camera(base.model, settings.camera)
    return MetaWorldWrapper(base, obs_type, settings, render_cost_view=render_cost_view)


def metaworld_env_fn(task: str, obs_type: ObsType = "state", **kwargs: Any) -> Callable[[], MetaWorldWrapper]:
    """Picklable environment constructor, e.g. for SB3's ``SubprocVecEnv``.

    :param task: Meta-World v3 task name (checked now, not in the subprocess)
    :param obs_type: ``"state"`` or ``"pixels"``
    :param kwargs: other keyword arguments of :func:`make_metaworld_env`
    :return: ``functools.partial(make_metaworld_env, task, obs_type, **kwargs)``
    """
    check_task(task)
    _check_obs_type(obs_type)
    return functools.partial(make_metaworld_env, task, obs_type, **kwargs)


def metaworld_cost_view(env: gym.Env) -> np.ndarray:
    """Cost view of a (possibly further wrapped) :class:`MetaWorldWrapper` environment.

    A module-level function, so it pickles; pass it as ``cost_view=`` to the reward wrapper or to
    ``DemoSet.from_policy``.

    :param env: an environment made by :func:`make_metaworld_env`, wrapped or not
    :return: the latest ``(224, 224, 3)`` uint8 render (see :meth:`MetaWorldWrapper.cost_view`)
    :raises AttributeError: when no wrapper in the chain is a :class:`MetaWorldWrapper`
    """
    return find_metaworld_wrapper(env).cost_view()


def metaworld_state_view(env: gym.Env) -> np.ndarray:
    """The simulator's state of a (possibly further wrapped) :class:`MetaWorldWrapper` environment, as a cost
    view (``cost_view=`` of the reward wrapper or ``DemoSet.from_policy``): the OT cost and the recognizer then
    compare states while the policy sees pixels. A module-level function, so it pickles.

    :raises AttributeError: when no wrapper in the chain is a :class:`MetaWorldWrapper`
    """
    return find_metaworld_wrapper(env).state_view()


def find_metaworld_wrapper(env: gym.Env) -> MetaWorldWrapper:
    """The :class:`MetaWorldWrapper` in the wrapper chain of ``env`` (outermost first).

    Looks the wrapper up by type, not by attribute name, so that outer wrappers holding a
    ``cost_view`` attribute of their own (e.g. a reward wrapper) do not shadow it.

    :param env: an environment made by :func:`make_metaworld_env`, wrapped or not
    :return: the wrapper
    :raises AttributeError: when there is none
    """
    current: Any = env
    while current is not None:
        if isinstance(current, MetaWorldWrapper):
            return current
        current = getattr(current, "env", None)
    raise AttributeError(f"{env!r} wraps no MetaWorldWrapper (make it with make_metaworld_env).")
