"""Sub-goals: named predicates on an env's ``info`` that mark an early stage of a task.

A :class:`SubGoal` is on at a step when ``info[key]`` passes ``threshold`` (``>=`` by default, ``<=``
with ``above=False``, e.g. a distance). An episode *reached* a sub-goal when it was on at some step;
an evaluation reports the fraction of its episodes that reached it (``eval.csv``:
``subgoal_<stage>_rate``). A plain info key (a string) stands for ``SubGoal(key, key)`` without a
threshold: a flag that is on when truthy (non-zero), as Meta-World's ``near_object`` and ``grasp_success``
have always been counted.

Stages have fixed names, so that reports can line tasks up: ``reach`` (the hand at the object),
``grasp`` (the object held, lifted or engaged), ``move`` (the object moved part of the way to its goal).

>>> goal = SubGoal("reach", "tcp_to_obj", 0.05, above=False)
>>> goal.reached({"tcp_to_obj": 0.03}), goal.reached({"tcp_to_obj": 0.2}), goal.reached({})
(True, False, None)
>>> goal.column, as_subgoal("near_object").column
('subgoal_reach_rate', 'near_object_rate')
>>> as_subgoal("near_object").reached({"near_object": 0.2}), as_subgoal("near_object").describe()
(True, 'near_object != 0')
>>> as_subgoal(goal.spec()) == goal, as_subgoal("near_object").spec()
(True, 'near_object')
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["STAGES", "SubGoal", "as_subgoal", "as_subgoals"]

#: the stage names a sub-goal may have, earliest first
STAGES: tuple[str, ...] = ("reach", "grasp", "move")


@dataclass(frozen=True)
class SubGoal:
    """On when ``info[key] >= threshold`` (``above``) or ``info[key] <= threshold`` (not ``above``).

    :param name: the stage (one of :data:`STAGES`) or, for a plain flag, the info key itself
    :param key: the info key read at every step
    :param threshold: the value it must reach (``None``: a flag, on when ``info[key]`` is truthy)
    :param above: on at or above ``threshold`` (``False``: at or below, for distances)
    :param reason: why this marks the stage, from the env's source (reports and docs quote it)
    """

    name: str
    key: str
    threshold: float | None = None
    above: bool = True
    reason: str = ""

    def __post_init__(self) -> None:
        if not self.name or not self.key:
            raise ValueError(f"A SubGoal needs a name and an info key, got name={self.name!r}, key={self.key!r}.")
        if self.threshold is not None and not math.isfinite(float(self.threshold)):
            raise ValueError(f"SubGoal {self.name!r}: the threshold must be finite, got {self.threshold!r}.")

    def reached(self, info: Mapping[str, Any]) -> bool | None:
        """Whether the sub-goal is on at this step (``None``: the info does not carry ``key``)."""
        if self.key not in info:
            return None
        if self.threshold is None:
            return bool(info[self.key])
        value = float(info[self.key])
        return value >= self.threshold if self.above else value <= self.threshold

    @property
    def column(self) -> str:
        """The key of its rate in an evaluation summary and ``eval.csv``: ``"subgoal_<stage>_rate"`` for a stage,
        ``"<key>_rate"`` for a plain flag (e.g. ``"near_object_rate"``)."""
        return f"subgoal_{self.name}_rate" if self.name in STAGES else f"{self.name}_rate"

    def describe(self) -> str:
        """``"tcp_to_obj <= 0.05"``: the predicate, for tables (``"near_object != 0"`` for a flag)."""
        if self.threshold is None:
            return f"{self.key} != 0"
        return f"{self.key} {'>=' if self.above else '<='} {self.threshold:g}"

    def spec(self) -> str | dict[str, Any]:
        """JSON-ready: the info key for a plain flag, else the fields (:func:`as_subgoal` reads both back)."""
        return self.key if self == as_subgoal(self.key) else asdict(self)


def as_subgoal(goal: SubGoal | str | Mapping[str, Any]) -> SubGoal:
    """``goal`` itself, a plain info key as a truthy flag (``SubGoal(key, key)``), or a :meth:`SubGoal.spec`."""
    if isinstance(goal, SubGoal):
        return goal
    if isinstance(goal, str) and goal:
        return SubGoal(goal, goal)
    if isinstance(goal, Mapping):
        return SubGoal(**goal)
    raise TypeError(f"A sub-goal is a SubGoal, an info key (a non-empty string) or its spec, got {goal!r}.")


def as_subgoals(goals: Sequence[SubGoal | str | Mapping[str, Any]]) -> tuple[SubGoal, ...]:
    """Each of ``goals`` as a :class:`SubGoal`; names must be distinct (each is one rate)."""
    out = tuple(as_subgoal(g) for g in goals)
    names = [g.name for g in out]
    if len(set(names)) != len(names):
        raise ValueError(f"Sub-goal names must be distinct (each is one rate), got {names}.")
    return out
