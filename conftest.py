"""pytest settings of the whole checkout: doctest collection of the package modules (see pyproject.toml)."""

from __future__ import annotations

import importlib.util

collect_ignore: list[str] = []
if importlib.util.find_spec("metaworld") is None or importlib.util.find_spec("mujoco") is None:
    # These modules import MuJoCo and Meta-World (the optional "metaworld" extra) when imported, so without
    # them their doctests cannot even be collected; the tests in tests/ skip their Meta-World cases likewise.
    for module in ("metaworld", "metaworld_tasks", "mujoco_render"):
        collect_ignore.append(f"ads_wrappers/envs/{module}.py")
if importlib.util.find_spec("rl_zoo3") is None:
    # Importing it patches the Zoo's Optuna samplers (the optional "zoo" extra).
    collect_ignore.append("sb3_integration/zoo_tune.py")
