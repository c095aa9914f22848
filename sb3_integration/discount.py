"""The discount side of ADS: a progress recognizer and a schedule, written live into an SB3 model.

:class:`DiscountController` owns the recognizer (``k``), the schedule (:mod:`ads_wrappers.schedules`)
and the values it produces. :meth:`~DiscountController.apply` evaluates the schedule on the
:class:`~ads_wrappers.schedules.TrainingProgress` of the model and writes its discount to the three
places that hold one: ``model.replay_buffer.gamma`` (the n-step returns and the bootstrap discounts
``gamma ** n`` it returns with every batch: what TD3, SAC, ``LeanTD3`` and the DrQ learners read, since
their updates take ``replay_data.discounts`` whenever a batch has them, as the ADS buffers' batches always
do), ``model.gamma`` (a mirror of the same value: no update reads it with an ADS buffer; it is kept equal
for code that reads it, e.g. a learner whose buffer returns no discounts) and, for a truncating schedule,
the training envs' wrappers (``env_method("set_horizon", L)``).

``T`` of the progress is the training wrapper's ``demo_horizon``. :func:`update_mode_for_rule` pairs
each progress rule with the update mode it was designed with: the paper's rule (Algorithm 1) after
every training episode, the reference rule at every evaluation.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from ads_wrappers.frames import steps_to_frames
from ads_wrappers.progress import ProgressRecognizer, Recognizer
from ads_wrappers.schedules import ADSGamma, ConstantGamma, Schedule, TrainingProgress, check_gamma, schedule_from_spec

__all__ = ["RULE_UPDATE_MODES", "UPDATE_MODES", "DiscountController", "update_mode_for_rule"]

UPDATE_MODES = ("episodes", "eval")
#: the update mode each progress rule was designed with
RULE_UPDATE_MODES = {"paper": "episodes", "reference": "eval"}
DEFAULT_RULE = inspect.signature(ProgressRecognizer).parameters["rule"].default


def update_mode_for_rule(rule: str | None) -> str:
    """``"episodes"`` for the paper's rule, ``"eval"`` for the reference rule; ``"episodes"`` for a recognizer
    that names no rule (``None``, e.g. one of your own); an unknown rule name is a ``ValueError``."""
    if rule is None:
        return "episodes"
    if rule not in RULE_UPDATE_MODES:
        raise ValueError(
            f"unknown progress rule {rule!r}: use one of {sorted(RULE_UPDATE_MODES)}, or pass update_mode "
            "('episodes' or 'eval') explicitly."
        )
    return RULE_UPDATE_MODES[rule]


def _schedule(schedule: Schedule | dict[str, Any] | None, fixed_gamma: float | None) -> Schedule:
    if fixed_gamma is None:
        return ADSGamma() if schedule is None else schedule_from_spec(schedule)
    if schedule is not None:
        raise ValueError(
            f"ADSCallback: pass either fixed_gamma={fixed_gamma} or schedule={schedule!r}, not both "
            "(fixed_gamma=g is short for schedule=ConstantGamma(g))."
        )
    return ConstantGamma(fixed_gamma)


class DiscountController:
    """Recognizer + schedule -> ``gamma`` (and horizon) of an SB3 model, its replay buffer and its envs.

    :param recognizer: a :class:`~ads_wrappers.progress.Recognizer` (e.g. a ``ProgressRecognizer``); ``None``:
        built by the env's wrapper on first use
    :param schedule: a :class:`Schedule` or its ``spec()``; ``None``: ``ConstantGamma(fixed_gamma)`` if
        ``fixed_gamma`` is given, else :class:`ADSGamma`. A schedule's ``rule`` becomes
        ``recognizer_kwargs["rule"]`` unless that is set (a different one raises)
    :param fixed_gamma: short for ``schedule=ConstantGamma(fixed_gamma)``
    :param frames_per_step: environment frames per agent step (the action repeat)
    :param recognizer_kwargs: keyword arguments of the wrapper's ``make_recognizer``
    """

    def __init__(
        self,
        recognizer: Recognizer | None = None,
        schedule: Schedule | dict[str, Any] | None = None,
        fixed_gamma: float | None = None,
        frames_per_step: int = 1,
        recognizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        self.fixed_gamma = None if fixed_gamma is None else check_gamma(fixed_gamma)
        if int(frames_per_step) < 1:
            raise ValueError(f"frames_per_step must be >= 1 (the action repeat), got {frames_per_step}")
        self.schedule = _schedule(schedule, self.fixed_gamma)
        self.frames_per_step = int(frames_per_step)
        self.recognizer_kwargs = dict(recognizer_kwargs or {})
        if self.schedule.rule is not None:
            rule = self.recognizer_kwargs.setdefault("rule", self.schedule.rule)
            given = getattr(recognizer, "rule_name", rule) if recognizer is not None else rule
            if given != self.schedule.rule:
                raise ValueError(
                    f"ADSCallback: the schedule {self.schedule!r} wants the {self.schedule.rule!r} progress rule "
                    f"but the recognizer uses {given!r}: make them agree (or use a schedule with rule=None)."
                )
        self.recognizer: Recognizer | None = recognizer
        self.gamma: float | None = None
        self.horizon: int | None = None  # the training envs' truncated horizon L (None: full)
        self.demo_horizon: int | None = None  # T, from the training envs' wrapper
        self.n_updates = 0
        self.recognizer_seconds = 0.0  # wall-clock seconds in recognizer.update, cumulative
        self._horizon_env: Any = None  # the VecEnv the horizon was last sent to
        self._asked_demo_horizon: Any = None  # the VecEnv last asked for demo_horizon
        self._pending_state: dict[str, Any] | None = None

    @property
    def rule(self) -> str | None:
        """The progress rule in use (``None`` for a recognizer of your own that names none)."""
        if self.recognizer is not None:
            return getattr(self.recognizer, "rule_name", None)
        return self.recognizer_kwargs.get("rule", DEFAULT_RULE)

    @property
    def k(self) -> int | None:
        return None if self.recognizer is None else int(self.recognizer.k)

    # ------------------------------------------------------------------ recognizer
    def build_recognizer(self, env: gym.Env | VecEnv) -> Recognizer:
        """Ask env's ADSRewardWrapper (first env of a VecEnv) for a recognizer."""
        try:
            if isinstance(env, VecEnv):
                return env.env_method("make_recognizer", indices=0, **self.recognizer_kwargs)[0]
            return env.get_wrapper_attr("make_recognizer")(**self.recognizer_kwargs)
        except AttributeError as err:
            raise AttributeError(
                "ADSCallback(recognizer=None) builds its recognizer with the env's "
                "ADSRewardWrapper.make_recognizer(), but the env has none: wrap the env with "
                "ads_wrappers.ADSRewardWrapper or pass recognizer=ProgressRecognizer(...)."
            ) from err

    def ensure_recognizer(self, env: Any) -> None:
        """Build the recognizer from ``env`` if there is none; apply a state loaded before it existed."""
        if self.recognizer is None:
            if env is None:
                raise ValueError("no env to build the recognizer from: pass recognizer=...")
            self.recognizer = self.build_recognizer(env)
        if self._pending_state is not None:
            self.recognizer.load_state_dict(self._pending_state)
            self._pending_state = None

    def update(self, costs: Sequence[np.ndarray]) -> None:
        """One recognizer update from the cost matrices of finished episodes (timed)."""
        if self.recognizer is None:
            raise RuntimeError("no recognizer to update yet: ensure_recognizer(env) builds it")
        started = time.perf_counter()
        self.recognizer.update(costs)
        self.recognizer_seconds += time.perf_counter() - started
        self.n_updates += 1

    def recognizer_state(self) -> dict[str, Any] | None:
        return self.recognizer.state_dict() if self.recognizer is not None else self._pending_state

    def load_recognizer_state(self, state: dict[str, Any]) -> None:
        """Restore the recognizer now, or when it is built."""
        if self.recognizer is not None:
            self.recognizer.load_state_dict(state)
        else:
            self._pending_state = state

    def state_dict(self) -> dict[str, Any]:
        """The discount's part of a checkpoint (flat keys of ``ADSCallback.state_dict``): the recognizer's state,
        ``gamma`` (the one copy of the discount a checkpoint holds; a record, recomputed on load), ``k`` and the
        update counters."""
        return {
            "recognizer": self.recognizer_state(),
            "gamma": self.gamma,
            "k": self.k,
            "n_updates": self.n_updates,
            "recognizer_s": self.recognizer_seconds,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore the recognizer and the counters. The discount is not restored: :meth:`apply` computes it from
        the schedule (on the restored k and step counter) and writes it, as at every step."""
        if state.get("recognizer") is not None:
            self.load_recognizer_state(state["recognizer"])
        self.n_updates = int(state.get("n_updates", 0))
        self.recognizer_seconds = float(state.get("recognizer_s", 0.0))

    # ------------------------------------------------------------------ schedule
    def _find_demo_horizon(self, env: VecEnv | None) -> int | None:
        if self.demo_horizon is None and env is not None and env is not self._asked_demo_horizon:
            self._asked_demo_horizon = env
            if env.has_attr("demo_horizon"):  # else not an ADSRewardWrapper: only truncating schedules need T
                self.demo_horizon = int(env.get_attr("demo_horizon", indices=0)[0])
        return self.demo_horizon

    def progress(self, model: Any) -> TrainingProgress:
        """The training progress the schedule sees now (``model`` may be ``None`` before attaching)."""
        steps = int(model.num_timesteps) if model is not None else 0
        recognizer = self.recognizer
        return TrainingProgress(
            steps=steps,
            frames=steps_to_frames(steps, self.frames_per_step),
            k=self.k,
            demo_horizon=self._find_demo_horizon(model.get_env() if model is not None else None),
            recognizer_gamma=None if recognizer is None else float(recognizer.gamma),
        )

    def apply(self, model: Any, verbose: int = 0) -> None:
        """Evaluate the schedule and write its gamma to the model and its buffer, its horizon to the envs."""
        try:
            value = self.schedule(self.progress(model))
            gamma = check_gamma(value.gamma)
        except ValueError as err:
            raise ValueError(f"ADSCallback: invalid discount from {self.schedule!r} (k={self.k}): {err}") from err
        self.gamma = gamma
        model.gamma = gamma
        model.replay_buffer.gamma = gamma
        env = model.get_env()
        if env is not None and (value.horizon != self.horizon or env is not self._horizon_env):
            if value.horizon is not None or self._horizon_env is env:  # fresh envs already have the full horizon
                if not env.has_attr("set_horizon"):
                    raise AttributeError(
                        f"ADSCallback: {self.schedule!r} truncates episodes, which needs the training envs wrapped "
                        "with ads_wrappers.ADSRewardWrapper (set_horizon)."
                    )
                env.env_method("set_horizon", value.horizon)
            self._horizon_env = env
            if verbose >= 1 and value.horizon != self.horizon:
                print(f"ADS: horizon {self.horizon} -> {value.horizon} at step {model.num_timesteps}")
        self.horizon = value.horizon
