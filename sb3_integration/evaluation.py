"""Deterministic evaluation episodes of an SB3 model on an ADS-wrapped env, every ``eval_freq`` steps.

:class:`ADSEvaluation` runs ``n_eval_episodes`` through SB3's ``evaluate_policy`` (full horizon,
deterministic actions), reads each episode's :class:`~ads_wrappers.episodes.EpisodeRecord` from the
wrapper's ``info`` and summarises them (``last_eval``): mean env return, mean scaled proxy return,
success rate, and the rate of every sub-goal the env reports. It also keeps the evaluation clock
(``next_eval_step``, ``last_eval_step``, ``n_evals``) in ``model.num_timesteps``. Whether the episodes
also update the progress recognizer is the caller's choice (:class:`~sb3_integration.callback.ADSCallback`
does in ``"eval"`` mode).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from ads_wrappers.contract import INFO_KEY
from ads_wrappers.episodes import EpisodeAccumulator, EpisodeRecord
from ads_wrappers.subgoals import SubGoal, as_subgoals

__all__ = ["ADSEvaluation"]


class ADSEvaluation:
    """The evaluation env, its clock and its last summary.

    :param eval_env: ADS-wrapped env or VecEnv (``None``: no evaluations)
    :param eval_freq: evaluation period in ``model.num_timesteps``
    :param n_eval_episodes: deterministic episodes per evaluation
    :param info_key: key of the ADS payload in the final info of an episode
    :param success_key: info key of the env's success flag
    :param success_min_steps: an episode succeeds when the flag is on for more than this many steps
    :param subgoal_keys: sub-goals (:class:`~ads_wrappers.subgoals.SubGoal`, or info keys of flags) whose
        "ever on" rates are reported under :attr:`~ads_wrappers.subgoals.SubGoal.column`
    """

    def __init__(
        self,
        eval_env: gym.Env | VecEnv | None,
        eval_freq: int,
        n_eval_episodes: int,
        info_key: str = INFO_KEY,
        success_key: str = "success",
        success_min_steps: int = 3,
        subgoal_keys: Sequence[SubGoal | str] = (),
    ) -> None:
        if int(eval_freq) <= 0 or int(n_eval_episodes) <= 0:
            raise ValueError("eval_freq and n_eval_episodes must be positive")
        self.env = eval_env
        self.eval_freq, self.n_eval_episodes = int(eval_freq), int(n_eval_episodes)
        self.info_key, self.success_key = info_key, success_key
        self.success_min_steps = int(success_min_steps)
        self.subgoal_keys = tuple(subgoal_keys)
        self.vec: VecEnv | None = None  # eval_env as a VecEnv, from setup()
        self.next_eval_step: int | None = None
        self.last_eval_step: int | None = None  # model.num_timesteps at the last evaluation
        self.n_evals = 0
        self.last_eval: dict[str, float] = {}

    def setup(self) -> None:
        """Wrap a plain env in a ``DummyVecEnv`` (once)."""
        if self.env is None or self.vec is not None:
            return
        env = self.env
        self.vec = env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env])

    def start(self, steps: int) -> None:
        """Set the clock at training start; a step counter that went back restarts it (with a warning)."""
        if self.vec is None:
            return
        if self.next_eval_step is None:
            self.next_eval_step = (steps // self.eval_freq + 1) * self.eval_freq
        elif steps < self.next_eval_step - self.eval_freq:
            warnings.warn(
                f"ADSCallback: the step counter went back to {steps} (learn(reset_num_timesteps=True) "
                f"after load_run?) while the next evaluation was due at step {self.next_eval_step}: the "
                "evaluations restart from here and schedules in frames restart from 0. Continue a loaded run "
                "with learn(n, reset_num_timesteps=False).",
                stacklevel=3,
            )
            self.next_eval_step = (steps // self.eval_freq + 1) * self.eval_freq

    def due(self, steps: int) -> bool:
        return self.vec is not None and self.next_eval_step is not None and steps >= self.next_eval_step

    def advance(self, steps: int) -> None:
        """Move the clock past ``steps`` (after an evaluation at ``steps``)."""
        while self.next_eval_step is not None and self.next_eval_step <= steps:
            self.next_eval_step += self.eval_freq

    def run(self, model: Any) -> list[EpisodeRecord]:
        """The records of ``n_eval_episodes`` deterministic episodes of ``model``."""
        if self.vec is None:
            raise ValueError("evaluate() needs eval_env")
        episodes = EpisodeAccumulator(
            self.vec.num_envs, self.info_key, self.success_key, self.success_min_steps, "eval_env: ", self.subgoal_keys
        )
        records: list[EpisodeRecord] = []

        def collect(local_vars: dict[str, Any], _globals: dict[str, Any]) -> None:
            record = episodes.step(local_vars["i"], local_vars["info"], bool(local_vars["done"]))
            if record is not None:
                records.append(record)

        evaluate_policy(
            model, self.vec, n_eval_episodes=self.n_eval_episodes, deterministic=True, callback=collect, warn=False
        )
        return records

    def summarise(
        self, records: Sequence[EpisodeRecord], steps: int, proxy_return: Callable[[EpisodeRecord], float]
    ) -> dict[str, float]:
        """Count the evaluation at ``steps`` and set ``last_eval`` from its records."""
        self.n_evals += 1
        self.last_eval_step = int(steps)
        self.last_eval = {
            "env_reward_mean": float(np.mean([r.env_return for r in records])),
            "proxy_reward_mean": float(np.mean([proxy_return(r) for r in records])),
        }
        successes = [r.success for r in records if r.success is not None]
        if successes:
            self.last_eval["env_success_rate"] = float(np.mean(successes))
        for goal in as_subgoals(self.subgoal_keys):
            reached = [r.subgoals[goal.name] for r in records if goal.name in r.subgoals]
            if reached:
                self.last_eval[goal.column] = float(np.mean(reached))
        return dict(self.last_eval)
