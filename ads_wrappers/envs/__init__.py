"""Environment factories (Meta-World needs the optional ``metaworld`` extra).

Names are imported lazily, so ``import ads_wrappers.envs`` works without Meta-World installed.
"""

from __future__ import annotations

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


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
