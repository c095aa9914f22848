"""Deterministic evaluation episodes of an SB3 model on an ADS-wrapped env, every ``eval_freq`` steps.

:class:`ADSEvaluation` runs ``n_eval_episodes`` through SB3's ``evaluate_policy`` (full horizon,
deterministic actions), reads each episode's :class:`~ads_wrappers.episodes.EpisodeRecord` from the
wrapper's ``info`` and summarises them (``last_eval``): mean env return, mean scaled proxy return,
success rate, and the rate of every sub-goal the env reports. It also keeps the evaluation clock
(``next_eval_step``, ``last_eval_step``, ``n_evals``) in ``model.num_timesteps`` and the step budget of
the running ``learn`` (``total_steps``), so it can say whether an evaluation is the run's final one.
Whether the episodes also update the progress recognizer is the caller's choice
(:class:`~sb3_integration.callback.ADSCallback` does in ``"eval"`` mode).

What an evaluation measured is an :class:`EvalResult`; :class:`ADSCallback` hands it to its
``callback_after_eval`` children (:class:`EvalEventCallback`: ``on_eval(result)``), as SB3's
``EvalCallback`` fires its ``callback_after_eval``. A child may also give a wrapper for the first env of
an evaluation's episodes (:meth:`EvalEventCallback.episode_wrapper`, e.g. a video recorder): the episodes
then run on a ``DummyVecEnv`` over the same envs with that one wrapped, and the eval env itself is never
changed.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from ads_wrappers.contract import INFO_KEY
from ads_wrappers.episodes import EpisodeAccumulator, EpisodeRecord
from ads_wrappers.subgoals import SubGoal, as_subgoals

__all__ = ["ADSEvaluation", "EnvWrapper", "EvalEventCallback", "EvalResult"]

#: a wrapper for the first env of one evaluation's episodes (``env -> wrapped env``)
EnvWrapper = Callable[[gym.Env], gym.Env]


@dataclasses.dataclass(frozen=True)
class EvalResult:
    """What one evaluation measured, and the ADS state right after it (the recognizer already updated).

    :param step: ``model.num_timesteps`` at the evaluation
    :param index: the evaluation's number in the run (1 for the first, restored counts included)
    :param final: the run's last evaluation: the one at the end of ``learn`` (``eval_at_end``) or a scheduled
        one at or past the step budget of ``learn`` (training ends with that rollout)
    :param env_reward_mean: mean env return of the episodes
    :param proxy_reward_mean: mean scaled proxy return of the episodes
    :param success_rate: fraction of successful episodes (``None``: the env reports no success flag)
    :param rates: sub-goal rates by column (``SubGoal.column``, e.g. ``"near_object_rate"``)
    :param demo_progress: the recognizer's k over ``max_k`` (``None`` for a recognizer without them)
    :param prefix_fraction: the episodes' mean matched prefix over ``max_k`` (``None`` likewise)
    :param gamma: the discount in force after the evaluation (``None`` before one was applied)
    :param k: the recognizer's k after the evaluation
    :param horizon: the training envs' truncated horizon (``None``: full)
    :param relabel_s: cumulative seconds of relabelling (training and eval wrappers)
    :param recognizer_s: cumulative seconds of recognizer updates
    :param records: the episodes' records
    """

    step: int
    index: int
    final: bool
    env_reward_mean: float
    proxy_reward_mean: float
    success_rate: float | None
    rates: Mapping[str, float]
    demo_progress: float | None
    prefix_fraction: float | None
    gamma: float | None
    k: int | None
    horizon: int | None
    relabel_s: float
    recognizer_s: float
    records: tuple[EpisodeRecord, ...] = dataclasses.field(repr=False)

    def summary(self) -> dict[str, float]:
        """The flat summary kept as ``ADSEvaluation.last_eval`` (and in the callback's state)."""
        out = {"env_reward_mean": self.env_reward_mean, "proxy_reward_mean": self.proxy_reward_mean}
        if self.success_rate is not None:
            out["env_success_rate"] = self.success_rate
        out.update(self.rates)
        for key in ("demo_progress", "prefix_fraction"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        return out


class EvalEventCallback(BaseCallback):
    """A child of :class:`~sb3_integration.callback.ADSCallback` (``callback_after_eval=``): told of every
    evaluation by :meth:`on_eval`, and given the callback's other hooks after the callback's own work.

    ``self.parent`` is the ADSCallback. Override :meth:`_on_eval` (return ``False`` to stop training) and, to
    wrap the first env of an evaluation's episodes (a recorder), :meth:`episode_wrapper`.
    """

    def on_eval(self, result: EvalResult) -> bool:
        """The evaluation ``result`` has just been measured; ``False`` stops training."""
        return bool(self._on_eval(result))

    def _on_eval(self, result: EvalResult) -> bool:
        return True

    def episode_wrapper(self, final: bool) -> EnvWrapper | None:
        """A wrapper for the first env of the coming evaluation's episodes (``final``: the run's last one)."""
        return None

    def _on_step(self) -> bool:
        return True


def eval_event_child(child: object) -> EvalEventCallback:
    """``child`` as a child of an ADSCallback.

    :raises TypeError: for anything but an :class:`EvalEventCallback` (an SB3 callback such as
        ``StopTrainingOnRewardThreshold`` reads ``EvalCallback``'s own attributes)
    """
    if not isinstance(child, EvalEventCallback):
        raise TypeError(
            f"callback_after_eval: {type(child).__name__} is not an EvalEventCallback. ADSCallback's children "
            "subclass sb3_integration.evaluation.EvalEventCallback (_on_eval(result) after each evaluation); "
            "an SB3 callback that runs on every step goes beside it: model.learn(callback=[ads, yours])"
        )
    return child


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
        self.total_steps: int | None = None  # the step budget of the running learn (None: not learning)
        self.last_result: EvalResult | None = None  # the last evaluation of this process

    def setup(self) -> None:
        """Wrap a plain env in a ``DummyVecEnv`` (once)."""
        if self.env is None or self.vec is not None:
            return
        env = self.env
        self.vec = env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env])

    def start(self, steps: int, total_steps: int | None = None) -> None:
        """Set the clock at training start (``total_steps``: the budget of this ``learn``); a step counter that
        went back restarts it (with a warning)."""
        self.total_steps = None if total_steps is None else int(total_steps)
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

    def is_final(self, steps: int) -> bool:
        """Whether a scheduled evaluation at ``steps`` is the run's last: the budget of ``learn`` is spent."""
        return self.total_steps is not None and int(steps) >= self.total_steps

    def run(self, model: Any, wrappers: Sequence[EnvWrapper] = ()) -> list[EpisodeRecord]:
        """The records of ``n_eval_episodes`` deterministic episodes of ``model``; ``wrappers`` wrap the first env
        of these episodes only (on a ``DummyVecEnv`` over the eval env's envs: the eval env is not changed)."""
        if self.vec is None:
            raise ValueError("evaluate() needs eval_env")
        vec = self._episode_env(wrappers)
        episodes = EpisodeAccumulator(
            self.vec.num_envs, self.info_key, self.success_key, self.success_min_steps, "eval_env: ", self.subgoal_keys
        )
        records: list[EpisodeRecord] = []

        def collect(local_vars: dict[str, Any], _globals: dict[str, Any]) -> None:
            record = episodes.step(local_vars["i"], local_vars["info"], bool(local_vars["done"]))
            if record is not None:
                records.append(record)

        n = self.n_eval_episodes
        evaluate_policy(model, vec, n_eval_episodes=n, deterministic=True, callback=collect, warn=False)
        return records

    def _episode_env(self, wrappers: Sequence[EnvWrapper]) -> VecEnv:
        """The eval env, or with ``wrappers`` a ``DummyVecEnv`` over its envs, the first one wrapped."""
        vec = self.vec
        if vec is None:
            raise RuntimeError("ADSEvaluation has no eval env: give ADSCallback an eval_env to evaluate")
        if not wrappers:
            return vec
        pending = any(s is not None for s in getattr(vec, "_seeds", ())) or any(getattr(vec, "_options", ()))
        if type(vec) is not DummyVecEnv or pending:
            why = "a seed or options wait for its next reset" if pending else f"it is a {type(vec).__name__}"
            warnings.warn(f"ADSEvaluation: the episodes are not wrapped ({why}, not a plain DummyVecEnv)", stacklevel=3)
            return vec
        first = vec.envs[0]
        for wrap in wrappers:
            first = wrap(first)
        envs = [first, *vec.envs[1:]]
        return DummyVecEnv([_returning(env) for env in envs])

    def measure(
        self, records: Sequence[EpisodeRecord], proxy_return: Callable[[EpisodeRecord], float]
    ) -> dict[str, Any]:
        """The measured fields of an :class:`EvalResult` from the episodes' ``records``."""
        successes = [r.success for r in records if r.success is not None]
        rates = {}
        for goal in as_subgoals(self.subgoal_keys):
            reached = [r.subgoals[goal.name] for r in records if goal.name in r.subgoals]
            if reached:
                rates[goal.column] = float(np.mean(reached))
        return {
            "env_reward_mean": float(np.mean([r.env_return for r in records])),
            "proxy_reward_mean": float(np.mean([proxy_return(r) for r in records])),
            "success_rate": float(np.mean(successes)) if successes else None,
            "rates": rates,
            "records": tuple(records),
        }

    def count(self, result: EvalResult) -> None:
        """Count the evaluation ``result`` (at ``result.step``) and keep its summary as ``last_eval``."""
        self.n_evals = result.index
        self.last_eval_step = int(result.step)
        self.last_eval = result.summary()
        self.last_result = result


def _returning(env: gym.Env) -> Callable[[], gym.Env]:
    """An env factory that returns ``env`` itself (a ``DummyVecEnv`` over envs that exist)."""
    return lambda: env


def demo_progress(recognizer: Any, k: int | None, records: Sequence[EpisodeRecord]) -> dict[str, float | None]:
    """How far along the demos the agent is: ``demo_progress`` (the recognizer's k over ``max_k``) and
    ``prefix_fraction`` (the mean over the episodes of :meth:`ProgressRecognizer.matched_prefix` over ``max_k``:
    each episode on its own, uncapped), for any method; ``None`` for a recognizer without them."""
    max_k = getattr(recognizer, "max_k", None)
    progress: dict[str, float | None] = {"demo_progress": None, "prefix_fraction": None}
    if not max_k or k is None:
        return progress
    progress["demo_progress"] = float(k) / max_k
    if hasattr(recognizer, "matched_prefix") and records:
        matched = [recognizer.matched_prefix(r.costs) for r in records]
        progress["prefix_fraction"] = float(np.mean(matched)) / max_k
    return progress
