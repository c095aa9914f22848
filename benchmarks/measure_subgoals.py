"""How often a random policy and the scripted expert turn on the Meta-World sub-goals of the table.

For each task of :data:`ads_wrappers.envs.metaworld_subgoals.METAWORLD_SUBGOALS`, with the library's own
env factory (state observations, the task's episode length, action repeat 2) it runs

* a uniform random policy (``env.action_space.sample()``, the action space seeded with the episode's
  seed) for ``--episodes`` episodes reset with seeds ``0 .. episodes - 1``;
* the scripted expert (:func:`ads_wrappers.envs.expert_policy` on ``info["state"]``) for as many
  episodes, reset with the same seeds;

and records, per episode, whether each sub-goal of the table was on at some agent step (the rule of
:class:`ads_wrappers.subgoals.SubGoal`), whether each legacy flag (``near_object``, ``grasp_success``) was
ever truthy (the rule the library counts them by: :func:`ads_wrappers.subgoals.as_subgoal`) or ever
``>= 0.5`` (the rule of the table's stages on 0/1 flags), whether it was already on at the first step, success, and
the minimum and maximum of every numeric info key over the episode. It prints the rates and writes
them (and the per-episode extremes) to ``--out`` atomically.

Usage::

    python -m benchmarks.measure_subgoals [--tasks assembly-v3 ...] [--episodes 10]
        [--out benchmarks/results/subgoals.json]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ads_wrappers.atomic import atomic_write_json
from ads_wrappers.envs import expert_policy, make_metaworld_env
from ads_wrappers.envs.metaworld_subgoals import METAWORLD_SUBGOALS, subgoals_for
from benchmarks.common import machine_info, print_table, recorded_settings

DEFAULT_OUT = Path("benchmarks/results/subgoals.json")
LEGACY: tuple[str, ...] = ("near_object", "grasp_success")
POLICIES: tuple[str, ...] = ("random", "expert")


def rollout(env: Any, act: Callable[[dict[str, Any]], np.ndarray], task: str, seed: int) -> dict[str, Any]:
    """One episode reset with ``seed``; what each sub-goal, legacy flag and info key did in it.

    :param env: a :func:`~ads_wrappers.envs.make_metaworld_env` environment
    :param act: the policy, from the last ``info`` (``info["state"]`` is the state vector) to an action
    :param task: the task (its sub-goals are :func:`subgoals_for` it)
    :param seed: the reset seed
    """
    goals = subgoals_for(task)
    _, info = env.reset(seed=seed)
    first_on: dict[str, int | None] = dict.fromkeys((g.name for g in goals), None)
    truthy = dict.fromkeys(LEGACY, False)
    half = dict.fromkeys(LEGACY, False)
    first: dict[str, bool] = {}
    extremes: dict[str, list[float]] = {}
    first_success: int | None = None
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, info = env.step(act(info))
        done, steps = bool(terminated or truncated), steps + 1
        if first_success is None and info["success"]:
            first_success = steps
        for goal in goals:
            if first_on[goal.name] is None and goal.reached(info):
                first_on[goal.name] = steps
        for key in LEGACY:
            truthy[key] = truthy[key] or bool(info[key])
            half[key] = half[key] or float(info[key]) >= 0.5
            if steps == 1:
                first[key] = bool(info[key])
        for key, value in info.items():
            if key != "state":
                low, high = extremes.get(key, [float("inf"), float("-inf")])
                extremes[key] = [min(low, float(value)), max(high, float(value))]
    return {
        "seed": seed,
        "steps": steps,
        "success": first_success is not None,
        "first_success": first_success,
        "reached": {name: step is not None for name, step in first_on.items()},
        "first_on": first_on,
        "legacy_truthy": truthy,
        "legacy_half": half,
        "legacy_first_step": first,
        "extremes": extremes,
    }


def measure_task(task: str, episodes: int) -> dict[str, Any]:
    """Random-policy and expert episodes of ``task`` (see the module docstring), with their rates."""
    env = make_metaworld_env(task, "state", seed=0, render_cost_view=False)
    expert = expert_policy(task)

    def random_action(_: dict[str, Any]) -> np.ndarray:
        return env.action_space.sample()

    out: dict[str, Any] = {"episode_length": env.episode_length, "action_repeat": env.action_repeat}
    try:
        for policy in POLICIES:
            runs = []
            for seed in range(episodes):
                env.action_space.seed(seed)
                act = random_action if policy == "random" else (lambda info: expert(info["state"]))
                runs.append(rollout(env, act, task, seed))
            out[policy] = {"rates": _rates(runs), "episodes": runs}
    finally:
        env.close()
    return out


def _rates(runs: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Fraction of ``runs`` in which each sub-goal / legacy flag was on, and the success rate."""
    n = len(runs)
    rates = {"success": sum(r["success"] for r in runs) / n}
    for name in runs[0]["reached"]:
        rates[name] = sum(r["reached"][name] for r in runs) / n
    for kind in ("legacy_truthy", "legacy_half", "legacy_first_step"):
        for key in LEGACY:
            rates[f"{key}:{kind.removeprefix('legacy_')}"] = sum(r[kind][key] for r in runs) / n
    return rates


def key_ranges(runs: Sequence[dict[str, Any]]) -> dict[str, tuple[float, float, float, float]]:
    """Per info key: the smallest per-episode minimum, the median per-episode minimum and maximum, the
    largest per-episode maximum."""
    out = {}
    for key in runs[0]["extremes"]:
        lows = [r["extremes"][key][0] for r in runs]
        highs = [r["extremes"][key][1] for r in runs]
        out[key] = (min(lows), float(np.median(lows)), float(np.median(highs)), max(highs))
    return out


def _columns(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """``runs`` as columns (one list per field, one entry per episode; info extremes to 4 digits), for the JSON."""
    out: dict[str, Any] = {field: [r[field] for r in runs] for field in ("seed", "steps", "success", "first_success")}
    for field in ("first_on", "legacy_truthy", "legacy_half", "legacy_first_step"):
        out[field] = {name: [r[field][name] for r in runs] for name in runs[0][field]}
    for i, bound in enumerate(("min", "max")):
        out[bound] = {key: [float(f"{r['extremes'][key][i]:.4g}") for r in runs] for key in runs[0]["extremes"]}
    return out


def _median_step(records: Sequence[dict[str, Any]], key: str) -> str:
    """Median (over the records where it is not ``None``) of ``record[key]``, an agent step; ``-`` if none."""
    steps = [r[key] for r in records if r[key] is not None]
    return f"{np.median(steps):g}" if steps else "-"


def print_tables(results: dict[str, Any]) -> None:
    """The sub-goal rates (and the expert's median first agent step with the sub-goal on, and with success),
    the legacy flags' rates and the info keys' ranges, as Markdown tables."""
    rows = []
    for task, res in results.items():
        success_step = _median_step(res["expert"]["episodes"], "first_success")
        for goal in subgoals_for(task):
            r, e = res["random"]["rates"][goal.name], res["expert"]["rates"][goal.name]
            step = _median_step([ep["first_on"] for ep in res["expert"]["episodes"]], goal.name)
            check = "" if r <= 0.5 and e >= 0.5 else "FAILS"
            rows.append([task, goal.name, goal.describe(), r, e, step, success_step, check])
    heads = ["task", "stage", "predicate", "random", "expert", "expert step on", "expert step success", "check"]
    print_table(heads, rows)
    print()
    rows = []
    for task, res in results.items():
        rr, er = res["random"]["rates"], res["expert"]["rates"]
        row = [task, rr["success"], er["success"]]
        for key in LEGACY:
            row += [f"{rr[key + ':truthy']:g} / {rr[key + ':half']:g} / {rr[key + ':first_step']:g}"]
            row += [f"{er[key + ':truthy']:g} / {er[key + ':half']:g}"]
        rows.append(row)
    heads = ["task", "random success", "expert success"]
    heads += ["near_object random (truthy / >=0.5 / step 1)", "near_object expert (truthy / >=0.5)"]
    heads += ["grasp_success random (truthy / >=0.5 / step 1)", "grasp_success expert (truthy / >=0.5)"]
    print_table(heads, rows)
    print()
    rows = []
    for task, res in results.items():
        for policy in POLICIES:
            for key, (lo, mlo, mhi, hi) in key_ranges(res[policy]["episodes"]).items():
                rows.append([task, policy, key, lo, mlo, mhi, hi])
    print_table(["task", "policy", "info key", "min", "median ep. min", "median ep. max", "max"], rows)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(METAWORLD_SUBGOALS), help="tasks (default: the table's)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per policy (seeds 0 .. N - 1)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    start = time.perf_counter()
    results = {task: measure_task(task, args.episodes) for task in args.tasks}
    print_tables(results)
    table = {
        task: [{"stage": g.name, "predicate": g.describe(), "reason": g.reason} for g in subgoals_for(task)]
        for task in args.tasks
    }
    payload = {
        "settings": recorded_settings(args),
        "machine": machine_info(),
        "seconds": time.perf_counter() - start,
        "table": table,
        "results": {
            task: {
                **{k: v for k, v in res.items() if k not in POLICIES},
                **{
                    policy: {
                        "rates": res[policy]["rates"],
                        "episodes": _columns(res[policy]["episodes"]),
                    }
                    for policy in POLICIES
                },
            }
            for task, res in results.items()
        },
    }
    atomic_write_json(args.out, payload)
    print(f"\nwrote {args.out} ({payload['seconds']:.0f} s)")
    return payload


if __name__ == "__main__":
    main()
