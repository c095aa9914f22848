"""The Meta-World v3 task table: tasks, their reference episode lengths and cameras, scripted experts.

Episode lengths and cameras of the paper's tasks are those of the ADS reference implementation;
:func:`task_spec` gives every other task with a scripted expert a default. ``MUJOCO_GL`` is set to
``"egl"`` when unset, before Meta-World imports MuJoCo (see :mod:`ads_wrappers.envs.metaworld`).
"""

from __future__ import annotations

import difflib
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from metaworld.env_dict import ALL_V3_ENVIRONMENTS  # noqa: E402
from metaworld.policies import ENV_POLICY_MAP  # noqa: E402
from metaworld.policies.policy import Policy  # noqa: E402

from ads_wrappers.envs import _EXPORTS  # noqa: E402

__all__ = [name for name, module in _EXPORTS.items() if module == "metaworld_tasks"]  # from the one list


@dataclass(frozen=True)
class TaskSpec:
    """Per-task settings of the reference implementation.

    :param episode_length: episode length in environment steps (before action repeat)
    :param camera: name of the MuJoCo camera used for pixel observations and cost views
    """

    episode_length: int
    camera: str


DEFAULT_EPISODE_LENGTH = 125
"""Episode length (environment steps) of tasks the reference code does not list.

Meta-World v3 gives every task ``max_path_length = 500``, far longer than its scripted experts need;
125 is the length of most paper tasks in the reference code. Tasks whose scripted expert needs longer
are listed in ``_EXTRA_TASK_SPECS``."""

DEFAULT_CAMERA = "corner"

PAPER_TASKS: tuple[str, ...] = (
    "assembly-v3",
    "hammer-v3",
    "basketball-v3",
    "door-unlock-v3",
    "lever-pull-v3",
    "stick-push-v3",
    "door-lock-v3",
    "pick-place-wall-v3",
    "door-open-v3",
    "button-press-v3",
)
"""The nine tasks of the paper's main figure, plus button-press (appendix)."""

_PAPER_TASK_SPECS: dict[str, TaskSpec] = {
    "assembly-v3": TaskSpec(175, "corner"),
    "basketball-v3": TaskSpec(175, "corner"),
    "pick-place-wall-v3": TaskSpec(175, "corner3"),
    "hammer-v3": TaskSpec(125, "corner3"),
    "door-open-v3": TaskSpec(125, "corner3"),
    "lever-pull-v3": TaskSpec(125, "corner4"),
    "door-unlock-v3": TaskSpec(125, "corner"),
    "stick-push-v3": TaskSpec(125, "corner"),
    "door-lock-v3": TaskSpec(125, "corner"),
    "button-press-v3": TaskSpec(125, "corner"),
}

_EXTRA_LENGTHS: dict[str, int] = {
    "box-close-v3": 175,
    "dial-turn-v3": 175,
    "handle-pull-side-v3": 175,
    "handle-pull-v3": 175,
    "soccer-v3": 175,
    "sweep-v3": 175,
    "disassemble-v3": 250,
    "peg-insert-side-v3": 250,
    "bin-picking-v3": 300,
    "peg-unplug-side-v3": 300,
    "pick-out-of-hole-v3": 300,
    "push-back-v3": 300,
    "shelf-place-v3": 300,
    "stick-pull-v3": 300,
}
_EXTRA_TASK_SPECS: dict[str, TaskSpec] = {
    name: TaskSpec(length, DEFAULT_CAMERA) for name, length in _EXTRA_LENGTHS.items()
}
"""Non-paper tasks whose scripted expert needs longer than ``DEFAULT_EPISODE_LENGTH``.

Measured with action repeat 2 over 10 scripted episodes per task: the length is the smallest of
125 / 175 / 250 / 300 environment steps whose agent horizon ``ceil(length / 2)`` is at least 1.25 times
the latest first-success step seen."""


def list_tasks() -> list[str]:
    """All Meta-World v3 tasks that have a scripted expert policy, sorted by name.

    :return: task names such as ``"basketball-v3"``
    """
    return sorted(name for name in ALL_V3_ENVIRONMENTS if name in ENV_POLICY_MAP)


def check_task(task: str) -> str:
    """Return ``task`` if it is known, raise a ``ValueError`` naming close matches otherwise."""
    tasks = list_tasks()
    if task in tasks:
        return task
    close = difflib.get_close_matches(str(task), tasks, n=5, cutoff=0.5)
    hint = f" Did you mean one of {close}?" if close else f" Known tasks: {tasks}."
    raise ValueError(f"Unknown Meta-World task {task!r}.{hint}")


def task_spec(task: str) -> TaskSpec:
    """Episode length and camera of ``task`` (reference values for the paper tasks).

    :param task: Meta-World v3 task name, e.g. ``"basketball-v3"``
    :return: the task's :class:`TaskSpec`
    :raises ValueError: for an unknown task
    """
    task = check_task(task)
    if task in _PAPER_TASK_SPECS:
        return _PAPER_TASK_SPECS[task]
    return _EXTRA_TASK_SPECS.get(task, TaskSpec(DEFAULT_EPISODE_LENGTH, DEFAULT_CAMERA))


# --------------------------------------------------------------------------------------------
# Scripted experts
# --------------------------------------------------------------------------------------------


class ExpertPolicy:
    """Picklable wrapper of a Meta-World scripted policy: ``state -> action``.

    :param task: Meta-World v3 task name
    """

    def __init__(self, task: str) -> None:
        self.task = check_task(task)
        policy: Callable[[], Policy] = ENV_POLICY_MAP[self.task]  # each entry a concrete subclass
        self._policy = policy()

    def __call__(self, state: np.ndarray) -> np.ndarray:
        """Action of the scripted expert, clipped to the action space ``[-1, 1]^4``.

        :param state: the 39-dim state vector (e.g. ``info["state"]``)
        :return: float32 action of shape ``(4,)``
        """
        with warnings.catch_warnings():
            # "Constant(s) may be too high": harmless, the action is clipped below.
            warnings.simplefilter("ignore", UserWarning)
            action = self._policy.get_action(np.asarray(state, dtype=np.float64))
        return np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)

    def __repr__(self) -> str:
        return f"ExpertPolicy({self.task!r})"


def expert_policy(task: str) -> ExpertPolicy:
    """Scripted expert of ``task`` from ``metaworld.policies.ENV_POLICY_MAP``.

    :param task: Meta-World v3 task name
    :return: a picklable callable mapping a state vector to a clipped action
    :raises ValueError: for an unknown task
    """
    return ExpertPolicy(task)
