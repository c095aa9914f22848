"""The Meta-World sub-goal table (ads_wrappers.envs.metaworld_subgoals) against the envs themselves.

Every sub-goal: a seeded uniform random policy turns it on in at most half of 10 episodes, the scripted
expert reaches it in at least half of its episodes, its key is in the info at every step. Every legacy flag
that ``BY_CONSTRUCTION`` lists is on (truthy) for the random policy in more than half of its episodes, and
no other is. Episodes are those of ``benchmarks/measure_subgoals.py`` (reset seeds 0 .. N - 1, the action
space seeded with the episode's seed), so its table in docs/subgoals.md is what these tests check.
"""

from __future__ import annotations

import functools
import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest

from ads_wrappers.envs.metaworld_subgoals import BY_CONSTRUCTION, METAWORLD_SUBGOALS, subgoals_for
from ads_wrappers.subgoals import STAGES, as_subgoals

pytestmark = pytest.mark.slow  # end-to-end: every test here runs training or simulators at length

LEGACY = ("near_object", "grasp_success")
RANDOM_EPISODES = 10
EXPERT_EPISODES = 10
TASKS = sorted(METAWORLD_SUBGOALS)


@dataclass(frozen=True)
class Episode:
    """What one episode did: the sub-goals reached, the legacy flags ever truthy, keys missing at a step."""

    reached: frozenset[str]
    legacy_on: frozenset[str]
    missing: frozenset[str]


def _rollout(env, act, task: str, seed: int) -> Episode:
    goals = subgoals_for(task)
    _, info = env.reset(seed=seed)
    reached: set[str] = set()
    legacy_on: set[str] = set()
    missing: set[str] = set()
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(act(info))
        done = bool(terminated or truncated)
        for goal in goals:
            on = goal.reached(info)
            if on is None:
                missing.add(goal.key)
            elif on:
                reached.add(goal.name)
        legacy_on.update(key for key in LEGACY if bool(info.get(key, False)))
    return Episode(frozenset(reached), frozenset(legacy_on), frozenset(missing))


@functools.cache
def _episodes(task: str, policy: str) -> tuple[Episode, ...]:
    """``RANDOM_EPISODES`` random-policy or ``EXPERT_EPISODES`` expert episodes of ``task`` (cached)."""
    pytest.importorskip("metaworld")
    from ads_wrappers.envs import expert_policy, make_metaworld_env

    env = make_metaworld_env(task, "state", seed=0, render_cost_view=False)
    try:
        if policy == "random":
            out = []
            for seed in range(RANDOM_EPISODES):
                env.action_space.seed(seed)
                out.append(_rollout(env, lambda _: env.action_space.sample(), task, seed))
            return tuple(out)
        expert = expert_policy(task)
        return tuple(_rollout(env, lambda info: expert(info["state"]), task, s) for s in range(EXPERT_EPISODES))
    finally:
        env.close()


def _rate(episodes: tuple[Episode, ...], name: str, field: str = "reached") -> float:
    return float(np.mean([name in getattr(e, field) for e in episodes]))


# ----------------------------------------------------------------------- the table itself (no Meta-World)


def test_the_table_is_plain_data():
    """Importing the table imports neither Meta-World nor MuJoCo (checked in a fresh interpreter)."""
    code = (
        "import sys, ads_wrappers.envs.metaworld_subgoals as m; "
        "assert m.METAWORLD_SUBGOALS; "
        "print(sorted(n for n in ('metaworld', 'mujoco') if n in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_table_entries_are_well_formed():
    """Stages are known, distinct and in order; reasons cite a source line; legacy flags are named right."""
    assert set(TASKS) == {
        "assembly-v3", "hammer-v3", "basketball-v3", "door-unlock-v3", "lever-pull-v3", "stick-push-v3",
        "door-lock-v3", "pick-place-wall-v3", "door-open-v3", "button-press-v3", "button-press-topdown-v3",
        "reach-v3", "push-v3", "pick-place-v3", "drawer-open-v3",
    }  # fmt: skip
    for task, goals in METAWORLD_SUBGOALS.items():
        assert 0 <= len(goals) <= 3
        as_subgoals(goals)  # distinct names
        order = [STAGES.index(g.name) for g in goals]
        assert order == sorted(order), f"{task}: stages out of order"
        for goal in goals:
            assert goal.reason and ":L" in goal.reason and "sawyer_" in goal.reason, (task, goal)
    assert set(BY_CONSTRUCTION) <= set(TASKS)
    assert all(flags and set(flags) <= set(LEGACY) for flags in BY_CONSTRUCTION.values())
    assert subgoals_for("no-such-task-v3") == ()


# ----------------------------------------------------------------------- against the envs


@pytest.mark.parametrize("task", TASKS)
def test_subgoals_are_real_early_stages(task: str):
    """Random policy: each sub-goal on in <= half of 10 episodes; expert: reached in >= half; keys present."""
    random, expert = _episodes(task, "random"), _episodes(task, "expert")
    for episodes in (random, expert):
        missing = set().union(*(e.missing for e in episodes))
        assert not missing, f"{task}: info lacks {sorted(missing)}"
    for goal in subgoals_for(task):
        r, x = _rate(random, goal.name), _rate(expert, goal.name)
        assert r <= 0.5, f"{task} {goal.name} ({goal.describe()}): on for a random policy in {r:.0%} of episodes"
        assert x >= 0.5, f"{task} {goal.name} ({goal.describe()}): the expert reached it in only {x:.0%}"


@pytest.mark.parametrize("task", TASKS)
def test_by_construction_flags_are_on_for_a_random_policy(task: str):
    """The legacy flags listed for ``task`` are truthy for the random policy in > half its episodes; no other."""
    random = _episodes(task, "random")
    on = {key for key in LEGACY if _rate(random, key, "legacy_on") > 0.5}
    assert on == set(BY_CONSTRUCTION.get(task, ())), f"{task}: legacy flags on for a random policy: {sorted(on)}"
