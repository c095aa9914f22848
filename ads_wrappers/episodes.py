"""Per-episode statistics of a vectorised rollout, read from the wrapper's ``info`` (no RL library needed).

:class:`EpisodeAccumulator` is fed every step of every env of a VecEnv (training or evaluation: same
rules) and returns an :class:`EpisodeRecord` on the step that ends an episode: the ``info["ads"]``
rewards and costs, the env's own return (the sum of ``info["env_reward"]``), whether it succeeded and
which sub-goals it reached. An episode *succeeds* when the success flag is on for more than
``success_min_steps`` of its steps (Meta-World's flag can flicker on for a step while the object passes
the goal).

>>> import numpy as np
>>> from ads_wrappers.contract import make_payload
>>> payload = make_payload(np.ones(2), 0, np.zeros(1), np.zeros((1, 3, 3)), np.array([3]))
>>> acc = EpisodeAccumulator(n_envs=1, success_min_steps=0)
>>> acc.step(0, {"env_reward": 1.0, "success": True}, done=False) is None
True
>>> record = acc.step(0, {"env_reward": 2.0, "success": False, "ads": payload}, done=True)
>>> record.env_return, record.success, record.rewards.tolist()
(3.0, 1.0, [1.0, 1.0])
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ads_wrappers.contract import INFO_KEY, MissingADSInfoError, check_payload, missing_ads_message
from ads_wrappers.subgoals import SubGoal, as_subgoals

__all__ = ["DEFAULT_SUBGOAL_KEYS", "EpisodeAccumulator", "EpisodeRecord"]

#: Meta-World's sub-goal flags (its info also holds them on other tasks, where they may be trivially on).
DEFAULT_SUBGOAL_KEYS: tuple[str, ...] = ("near_object", "grasp_success")


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode: its ``info["ads"]`` rewards and costs, env return, success and sub-goals.

    ``success`` is ``None`` when the env reports no success flag. ``subgoals`` maps the name of each sub-goal
    whose info key the env reported to 1.0 if it was on at some step of the episode, else 0.0.
    """

    rewards: np.ndarray
    costs: np.ndarray
    env_return: float
    success: float | None
    subgoals: dict[str, float] = field(default_factory=dict)


class EpisodeAccumulator:
    """Running per-env sums of the episodes of a VecEnv.

    :param n_envs: envs of the VecEnv
    :param info_key: key of the ADS payload in the final info of an episode
    :param success_key: info key of the env's success flag
    :param success_min_steps: an episode succeeds when the flag is on for more than this many steps
    :param where: prefixed to the error when an episode ends without the payload (e.g. ``"eval_env: "``)
    :param subgoal_keys: sub-goals (:class:`~ads_wrappers.subgoals.SubGoal`, or info keys of flags) whose
        per-episode "ever on" is recorded, by name
    """

    def __init__(
        self,
        n_envs: int,
        info_key: str = INFO_KEY,
        success_key: str = "success",
        success_min_steps: int = 3,
        where: str = "",
        subgoal_keys: Sequence[SubGoal | str] = (),
    ) -> None:
        self.info_key, self.success_key, self.where = info_key, success_key, where
        self.success_min_steps = int(success_min_steps)
        self.success_steps = np.zeros(n_envs, dtype=np.int64)
        self.env_returns = np.zeros(n_envs, dtype=np.float64)
        self.subgoal_keys = as_subgoals(subgoal_keys)
        self.subgoals: list[dict[str, float]] = [{} for _ in range(n_envs)]

    def step(self, e: int, info: dict[str, Any], done: bool) -> EpisodeRecord | None:
        """Account one step of env ``e``; the :class:`EpisodeRecord` when the step ends its episode.

        :raises MissingADSInfoError: when the episode ends without ``info[info_key]``
        """
        if info.get(self.success_key):
            self.success_steps[e] += 1
        self.env_returns[e] += info.get("env_reward", 0.0)
        for goal in self.subgoal_keys:
            on = goal.reached(info)
            if on is not None:
                seen = self.subgoals[e]
                seen[goal.name] = max(seen.get(goal.name, 0.0), float(on))
        if not done:
            return None
        ads = info.get(self.info_key)
        if ads is None:
            raise MissingADSInfoError(self.where + missing_ads_message(e, self.info_key))
        check_payload(ads)
        success = float(self.success_steps[e] > self.success_min_steps) if self.success_key in info else None
        record = EpisodeRecord(ads["rewards"], ads["costs"], float(self.env_returns[e]), success, self.subgoals[e])
        self.success_steps[e] = 0
        self.env_returns[e] = 0.0
        self.subgoals[e] = {}
        return record
