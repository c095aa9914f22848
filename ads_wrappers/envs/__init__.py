"""Environment factories (Meta-World needs the optional ``metaworld`` extra).

Names are imported lazily, so ``import ads_wrappers.envs`` works without Meta-World installed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ads_wrappers.lazy import lazy_exports

#: The public names, each with the module (under ``ads_wrappers.envs``) that defines it: the one listing,
#: from which this package's and those modules' ``__all__``, ``__getattr__`` and ``__dir__`` are derived.
_EXPORTS: dict[str, str] = {
    "DEFAULT_CAMERA": "metaworld_tasks",
    "DEFAULT_EPISODE_LENGTH": "metaworld_tasks",
    "PAPER_TASKS": "metaworld_tasks",
    "ExpertPolicy": "metaworld_tasks",
    "TaskSpec": "metaworld_tasks",
    "expert_policy": "metaworld_tasks",
    "list_tasks": "metaworld_tasks",
    "task_spec": "metaworld_tasks",
    "UPSIDE_DOWN_CAMERAS": "mujoco_render",
    "METAWORLD_CAMERAS": "mujoco_render",
    "OBS_TYPES": "metaworld",
    "MetaWorldSettings": "metaworld",
    "MetaWorldWrapper": "metaworld",
    "find_metaworld_wrapper": "metaworld",
    "make_metaworld_env": "metaworld",
    "metaworld_cost_view": "metaworld",
    "metaworld_env_fn": "metaworld",
    "metaworld_state_view": "metaworld",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:  # the table's names, eagerly, for type checkers (test_structure keeps the two equal)
    from .metaworld import OBS_TYPES as OBS_TYPES
    from .metaworld import MetaWorldSettings as MetaWorldSettings
    from .metaworld import MetaWorldWrapper as MetaWorldWrapper
    from .metaworld import find_metaworld_wrapper as find_metaworld_wrapper
    from .metaworld import make_metaworld_env as make_metaworld_env
    from .metaworld import metaworld_cost_view as metaworld_cost_view
    from .metaworld import metaworld_env_fn as metaworld_env_fn
    from .metaworld import metaworld_state_view as metaworld_state_view
    from .metaworld_tasks import DEFAULT_CAMERA as DEFAULT_CAMERA
    from .metaworld_tasks import DEFAULT_EPISODE_LENGTH as DEFAULT_EPISODE_LENGTH
    from .metaworld_tasks import PAPER_TASKS as PAPER_TASKS
    from .metaworld_tasks import ExpertPolicy as ExpertPolicy
    from .metaworld_tasks import TaskSpec as TaskSpec
    from .metaworld_tasks import expert_policy as expert_policy
    from .metaworld_tasks import list_tasks as list_tasks
    from .metaworld_tasks import task_spec as task_spec
    from .mujoco_render import METAWORLD_CAMERAS as METAWORLD_CAMERAS
    from .mujoco_render import UPSIDE_DOWN_CAMERAS as UPSIDE_DOWN_CAMERAS


if not TYPE_CHECKING:  # a type checker sees the names above, so a misspelt one is an error
    __getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
