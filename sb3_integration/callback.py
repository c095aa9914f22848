"""ADSCallback: hosts the progress recognizer, applies a discount / horizon schedule live, logs ``ads/*``.

Use it with an off-policy SB3 / sb3-contrib algorithm whose replay buffer is an
:class:`~sb3_integration.buffers.ADSReplayBuffer` and whose envs are wrapped with
``ads_wrappers.ADSRewardWrapper``::

    model = TD3("MlpPolicy", venv, replay_buffer_class=ADSReplayBuffer,
                replay_buffer_kwargs=dict(n_steps=3))
    model.learn(1_000_000, callback=ADSCallback(recognizer_kwargs=dict(rule="paper")))  # Algorithm 1
    model.learn(1_000_000, callback=ADSCallback(eval_env=wrapped_eval_env))             # reference code

What it does

* Each progress rule comes with its own update mode (``update_mode=None``, the default):
  ``rule="paper"`` -> ``"episodes"``, ``rule="reference"`` (the recognizer's default) -> ``"eval"``.
  ``"episodes"`` (Algorithm 1 of the paper): every finished training episode's
  ``info["ads"]["costs"]`` is fed to the recognizer (the episodes that end on the same VecEnv
  step are passed together, as one list). ``"eval"`` (the authors' code): every ``eval_freq``
  steps, ``n_eval_episodes`` deterministic episodes are run on ``eval_env`` (through SB3's
  ``evaluate_policy``) and the recognizer is updated from all their costs at once. Steps are
  ``model.num_timesteps`` (agent steps summed over the envs of the VecEnv). Action repeat is not
  counted: with an env that repeats each action ``r`` times, the reference's "every 10k frames" is
  ``eval_freq=10_000 // r``. An explicit mismatching pair (e.g. the reference rule every episode)
  works but warns: the reference rule may raise ``k`` by 5 per update.
* A schedule (:mod:`ads_wrappers.schedules`; default :class:`~ads_wrappers.schedules.ADSGamma`,
  ``gamma = recognizer.gamma``; ``fixed_gamma=g`` is short for ``ConstantGamma(g)``) is evaluated at
  training start, after every recognizer update and after every VecEnv step, on the progress
  ``(model.num_timesteps, frames = num_timesteps * frames_per_step, k, T, recognizer.gamma)``. Its
  gamma is written to ``model.gamma`` *and* ``model.replay_buffer.gamma``: the buffer's n-step
  returns and the bootstrap discounts it returns (``gamma ** n``) change at the very next gradient
  step. A truncating schedule's horizon is sent, when it changes, to the *training* envs' wrappers
  (``env_method("set_horizon", L)``; it applies from each env's next episode, or at once to an
  episode that has only been reset); evaluation episodes keep the full horizon. ``T`` is the
  training wrapper's ``demo_horizon``.
* Whenever ``eval_env`` is given, ``n_eval_episodes`` deterministic episodes are run every
  ``eval_freq`` steps (``last_eval``); in ``"episodes"`` mode they only measure, in ``"eval"`` mode
  they also update the recognizer.
* The reward scale lives in the replay buffer only (``model.replay_buffer.scale``, a
  :class:`~ads_wrappers.scale.RewardScale`); the callback reads it to log proxy returns (and fits
  it from the first ended episode if the buffer has not, e.g. an evaluation before any training
  episode has ended).
* At training start it registers itself with every training and eval wrapper
  (``register_consumer``), which silences their "rewards unclaimed" warning.
* Gradient steps are skipped (``model.gradient_steps`` is set to 0 for that rollout only) while the
  replay buffer holds no relabelled transition, so ``learning_starts`` may be shorter than the
  first episode.
* ``learner_reward=`` (optional; e.g. :class:`~sb3_integration.gaifo.GAIfOReward`): rewards the
  learner computes itself. At training start (and in :meth:`ADSCallback.attach`) it is attached to the
  model (``learner_reward.attach(model)``) and installed as the replay buffer's reward override
  (``set_reward_override(learner_reward.rewards)``: each ended episode's rewards are
  ``learner_reward.rewards(next_observations)`` instead of ``info["ads"]["rewards"]``); at every
  rollout end it takes ``learner_reward.train_steps(n)`` with ``n`` the gradient steps the learner is
  about to take (``model.gradient_steps``; the rollout's env steps when that is -1; 0 while gated or
  before ``learning_starts``). Its ``state_dict`` is part of :meth:`ADSCallback.state_dict`. The logged
  proxy returns still come from ``info["ads"]["rewards"]`` (zeros with the ``"none"`` wrapper source).
* ``rollout/ep_rew_mean``: the callback runs before SB3 reads ``info["episode"]``, and replaces the
  ``"r"`` that ``Monitor`` put there by the episode's scaled proxy return, so SB3's
  ``rollout/ep_rew_mean`` is the proxy return whether ``Monitor`` wraps the ADS wrapper (it would
  see the placeholder 0) or is wrapped by it (it would see the env's reward). The env's own return
  is logged as ``rollout/ep_env_rew_mean`` and the training success rate as
  ``rollout/ep_success_rate`` (last ``stats_window`` training episodes).
* Logs (SB3 logger): ``ads/gamma``, ``ads/horizon`` (agent steps; ``T`` when untruncated),
  ``ads/progress_k``, ``ads/match_score``, ``ads/ref_score``,
  ``ads/proxy_reward_mean`` (mean proxy return per training episode), ``ads/reward_scale``,
  ``ads/env_reward_mean`` (mean per-episode sum of ``info["env_reward"]``) and
  ``ads/env_success_rate`` when the env reports ``info["success"]`` (an episode succeeds when the
  flag is on for more than ``success_min_steps`` = 3 of its steps). In ``"eval"`` mode the last two
  describe the last evaluation (plus ``ads/eval_proxy_reward_mean``); in ``"episodes"`` mode the
  last ``stats_window`` training episodes.
* Cost timers (always on, cumulative wall-clock seconds, kept across ``save_run`` / ``load_run``):
  ``time/relabel_s`` (:meth:`ADSCallback.relabel_seconds`: the wrappers' end-of-episode relabelling,
  training and eval envs summed) and ``time/recognizer_s`` (``recognizer_seconds``: the recognizer's
  updates).
"""

from __future__ import annotations

import inspect
import time
import warnings
from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from ads_wrappers.contract import INFO_KEY, check_payload
from ads_wrappers.progress import ProgressRecognizer
from ads_wrappers.schedules import ADSGamma, ConstantGamma, Schedule, TrainingProgress, schedule_from_spec
from sb3_integration.buffers import ADSReplayBuffer, MissingADSInfoError, check_gamma, missing_ads_message

__all__ = ["ADSCallback", "EpisodeAccumulator", "EpisodeRecord", "update_mode_for_rule"]

_UPDATE_MODES = ("episodes", "eval")
#: the update mode each progress rule was designed with
RULE_UPDATE_MODES = {"paper": "episodes", "reference": "eval"}
#: The layout of :meth:`ADSCallback.state_dict`; a state from a newer layout is refused on load.
STATE_VERSION = 2
_DEFAULT_RULE = inspect.signature(ProgressRecognizer).parameters["rule"].default
#: Meta-World's sub-goal flags (its info also holds them on other tasks, where they may be trivially on).
DEFAULT_SUBGOAL_KEYS: tuple[str, ...] = ("near_object", "grasp_success")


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


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode: its ``info["ads"]`` rewards and costs, env return, success and sub-goals.

    ``subgoals`` maps each sub-goal info key the env reported to 1.0 if it was on at some step of the
    episode, else 0.0 (e.g. Meta-World's ``near_object`` and ``grasp_success``).
    """

    rewards: np.ndarray
    costs: np.ndarray
    env_return: float
    success: float | None
    subgoals: dict[str, float] = field(default_factory=dict)


class EpisodeAccumulator:
    """Running per-env sums of the episodes of a VecEnv (training or evaluation, same rules).

    :param n_envs: envs of the VecEnv
    :param info_key: key of the ADS payload in the final info of an episode
    :param success_key: info key of the env's success flag
    :param success_min_steps: an episode succeeds when the flag is on for more than this many steps
    :param where: named in the error when an episode ends without the payload
    :param subgoal_keys: info keys of sub-goal flags whose per-episode "ever on" is recorded
    """

    def __init__(
        self,
        n_envs: int,
        info_key: str,
        success_key: str,
        success_min_steps: int,
        where: str = "",
        subgoal_keys: Sequence[str] = (),
    ) -> None:
        self.info_key, self.success_key, self.where = info_key, success_key, where
        self.success_min_steps = int(success_min_steps)
        self.success_steps = np.zeros(n_envs, dtype=np.int64)
        self.env_returns = np.zeros(n_envs, dtype=np.float64)
        self.subgoal_keys = tuple(subgoal_keys)
        self.subgoals: list[dict[str, float]] = [{} for _ in range(n_envs)]

    def step(self, e: int, info: dict[str, Any], done: bool) -> EpisodeRecord | None:
        """Account one step of env ``e``; the :class:`EpisodeRecord` when the step ends its episode."""
        if info.get(self.success_key):
            self.success_steps[e] += 1
        self.env_returns[e] += info.get("env_reward", 0.0)
        for key in self.subgoal_keys:
            if key in info:
                seen = self.subgoals[e]
                seen[key] = max(seen.get(key, 0.0), float(bool(info[key])))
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


class ADSCallback(BaseCallback):
    """Automatic Discount Scheduling for SB3 off-policy algorithms.

    >>> import gymnasium as gym
    >>> import numpy as np
    >>> from stable_baselines3 import TD3
    >>> from ads_wrappers import ADSRewardWrapper
    >>> from sb3_integration import ADSCallback, ADSReplayBuffer
    >>> demos = [np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])] * 2
    >>> env = ADSRewardWrapper(gym.make("Pendulum-v1", max_episode_steps=4), demos)
    >>> model = TD3("MlpPolicy", env, learning_starts=0, batch_size=8, seed=0, device="cpu",
    ...             replay_buffer_class=ADSReplayBuffer, policy_kwargs=dict(net_arch=[8]))
    >>> callback = ADSCallback(recognizer_kwargs=dict(rule="paper"))
    >>> _ = model.learn(12, callback=callback)
    >>> callback.update_mode, callback.n_train_episodes, model.replay_buffer.n_ready
    ('episodes', 3, 12)
    >>> callback.k, round(callback.gamma, 6), model.gamma == model.replay_buffer.gamma == callback.gamma
    (1, 0.2, True)
    >>> model.replay_buffer.reward_scale is not None  # fixed by the first episode, held by the buffer
    True

    :param recognizer: a ``ProgressRecognizer`` (anything with ``k``, ``gamma``, ``update(costs)``,
        ``last_agent_score``, ``last_ref_score``, ``state_dict()``, ``load_state_dict()``); ``None``
        -> built at training start by the training env's wrapper, ``make_recognizer(**recognizer_kwargs)``
    :param update_mode: ``"episodes"`` (paper), ``"eval"`` (reference code) or ``None``: derived
        from the recognizer's rule (``rule_name``, or ``recognizer_kwargs["rule"]``): paper ->
        ``"episodes"``, reference -> ``"eval"``; a recognizer without a rule -> ``"episodes"``
    :param eval_env: ADS-wrapped env or VecEnv: evaluations every ``eval_freq`` steps (which update the
        recognizer in ``"eval"`` mode)
    :param eval_freq: evaluation period in ``model.num_timesteps``
    :param n_eval_episodes: deterministic episodes per evaluation
    :param schedule: what to apply (:mod:`ads_wrappers.schedules`), a :class:`Schedule` or its ``spec()``;
        ``None``: ``fixed_gamma`` if given, else :class:`ADSGamma` (the recognizer's gamma). A schedule's
        ``rule`` becomes ``recognizer_kwargs["rule"]`` unless that is set (a different one raises)
    :param fixed_gamma: short for ``schedule=ConstantGamma(fixed_gamma)`` (e.g. 0.99 for the OT
        baseline); k is still tracked and logged
    :param frames_per_step: environment frames per agent step (the action repeat), for schedules in frames
    :param recognizer_kwargs: keyword arguments of ``make_recognizer`` (lam, alpha, rule, ...)
    :param info_key: key of the ADS payload in the final info of an episode
    :param success_key: info key of the env's success flag
    :param success_min_steps: an episode succeeds when the flag is on for more than this many steps
    :param subgoal_keys: info keys of sub-goal flags (default Meta-World's ``near_object`` and
        ``grasp_success``): each evaluation reports the fraction of episodes in which the flag was on at
        some step as ``last_eval["<key>_rate"]`` (keys the env never reports are left out)
    :param stats_window: training episodes averaged in the logged statistics
    :param eval_at_end: evaluate when ``learn`` ends unless the last evaluation was at that step (with
        ``eval_env``), so the final policy is always evaluated
    :param learner_reward: a learner-side reward (``attach(model)``, ``rewards(next_observations)``,
        ``train_steps(n)``, ``state_dict()``, ``load_state_dict()``), e.g. GAIfO's discriminator; ``None``:
        the buffer writes the wrapper's rewards
    :param verbose: 1 prints every change of k
    """

    def __init__(
        self,
        recognizer: Any = None,
        *,
        update_mode: str | None = None,
        eval_env: gym.Env | VecEnv | None = None,
        eval_freq: int = 10_000,
        n_eval_episodes: int = 10,
        fixed_gamma: float | None = None,
        schedule: Schedule | dict[str, Any] | None = None,
        frames_per_step: int = 1,
        recognizer_kwargs: dict[str, Any] | None = None,
        info_key: str = INFO_KEY,
        success_key: str = "success",
        success_min_steps: int = 3,
        subgoal_keys: Sequence[str] = DEFAULT_SUBGOAL_KEYS,
        stats_window: int = 100,
        learner_reward: Any = None,
        eval_at_end: bool = True,
        verbose: int = 0,
    ):
        super().__init__(verbose=verbose)
        if int(eval_freq) <= 0 or int(n_eval_episodes) <= 0:
            raise ValueError("eval_freq and n_eval_episodes must be positive")
        if fixed_gamma is not None:
            fixed_gamma = check_gamma(fixed_gamma)
            if schedule is not None:
                raise ValueError(
                    f"ADSCallback: pass either fixed_gamma={fixed_gamma} or schedule={schedule!r}, not both "
                    "(fixed_gamma=g is short for schedule=ConstantGamma(g))."
                )
        if int(frames_per_step) < 1:
            raise ValueError(f"frames_per_step must be >= 1 (the action repeat), got {frames_per_step}")
        if schedule is not None:
            schedule = schedule_from_spec(schedule)
        else:
            schedule = ConstantGamma(fixed_gamma) if fixed_gamma is not None else ADSGamma()
        self.schedule: Schedule = schedule
        self.frames_per_step = int(frames_per_step)
        self.recognizer_kwargs = dict(recognizer_kwargs or {})
        if schedule.rule is not None:
            rule = self.recognizer_kwargs.setdefault("rule", schedule.rule)
            given = getattr(recognizer, "rule_name", rule) if recognizer is not None else rule
            if given != schedule.rule:
                raise ValueError(
                    f"ADSCallback: the schedule {schedule!r} wants the {schedule.rule!r} progress rule but the "
                    f"recognizer uses {given!r}: make them agree (or use a schedule with rule=None)."
                )
        self.update_mode = self._resolve_update_mode(update_mode, recognizer, eval_env)
        self.recognizer = recognizer
        self.eval_env = eval_env
        self.eval_freq = int(eval_freq)
        self.n_eval_episodes = int(n_eval_episodes)
        self.fixed_gamma = fixed_gamma
        self.info_key = info_key
        self.success_key = success_key
        self.success_min_steps = int(success_min_steps)
        self.subgoal_keys = tuple(subgoal_keys)
        self.stats_window = int(stats_window)
        self.eval_at_end = bool(eval_at_end)

        self.gamma: float | None = None
        self.horizon: int | None = None  # the training envs' horizon (None: full)
        self.demo_horizon: int | None = None  # T, from the training envs' wrapper
        self._horizon_env: Any = None  # the VecEnv the horizon was last sent to
        self._asked_demo_horizon: Any = None  # the VecEnv last asked for demo_horizon
        self.next_eval_step: int | None = None
        self.last_eval_step: int | None = None  # model.num_timesteps at the last evaluation
        self.n_updates = 0
        self.n_train_episodes = 0
        self.n_evals = 0
        self.last_eval: dict[str, float] = {}
        self._user_gradient_steps: int | None = None  # model.gradient_steps while gated to 0
        self._pending_recognizer_state: dict[str, Any] | None = None
        self._eval_vec: VecEnv | None = None
        self._proxy_returns: deque[float] = deque(maxlen=self.stats_window)
        self._env_returns: deque[float] = deque(maxlen=self.stats_window)
        self._successes: deque[float] = deque(maxlen=self.stats_window)
        self._episodes: EpisodeAccumulator | None = None
        self.learner_reward = learner_reward
        self._pending_learner_reward_state: dict[str, Any] | None = None
        self._rollout_steps = 0  # env steps (summed over envs) of the running rollout
        self.n_learner_reward_steps = 0  # learner_reward.train_steps taken through this callback
        self.recognizer_seconds = 0.0  # wall-clock seconds in recognizer.update, cumulative
        self._relabel_offset = 0.0  # relabelling seconds of the run before a load_state_dict

    def _resolve_update_mode(self, update_mode: str | None, recognizer: Any, eval_env: Any) -> str:
        rule = getattr(recognizer, "rule_name", None) if recognizer is not None else None
        if recognizer is None:
            rule = self.recognizer_kwargs.get("rule", _DEFAULT_RULE)
        derived = update_mode is None
        if derived:
            update_mode = update_mode_for_rule(rule)
        if update_mode not in _UPDATE_MODES:
            raise ValueError(f"update_mode must be one of {_UPDATE_MODES} or None, got {update_mode!r}")
        if update_mode == "eval" and eval_env is None:
            why = f" (derived from rule={rule!r})" if derived else ""
            raise ValueError(
                f"update_mode='eval'{why} needs eval_env (an ADSRewardWrapper-wrapped env or VecEnv): pass "
                "eval_env=..., or use the paper's rule, updated after every training episode: "
                "recognizer_kwargs=dict(rule='paper')."
            )
        if not derived and rule in RULE_UPDATE_MODES and RULE_UPDATE_MODES[rule] != update_mode:
            warnings.warn(
                f"ADSCallback: rule={rule!r} was designed for update_mode={RULE_UPDATE_MODES[rule]!r} but "
                f"update_mode={update_mode!r} was given (e.g. the reference rule on every training episode "
                "may raise k by up to 5 per episode). Leave update_mode=None to pair them.",
                UserWarning,
                stacklevel=3,
            )
        return update_mode

    # ------------------------------------------------------------------ setup
    def _init_callback(self) -> None:
        self._check_model(self.model)

    def _check_model(self, model) -> ADSReplayBuffer:
        if not isinstance(model, OffPolicyAlgorithm):
            raise TypeError(
                f"ADSCallback needs an off-policy algorithm with a replay buffer (SAC, TD3, DDPG, TQC, "
                f"CrossQ, ...), got {type(model).__name__}: on-policy algorithms such as PPO/A2C consume "
                "their rollouts at once and have no replay buffer whose rewards can be relabelled when "
                "an episode ends."
            )
        buf = model.replay_buffer
        if not isinstance(buf, ADSReplayBuffer):
            raise TypeError(
                f"ADSCallback needs model.replay_buffer to be an ADSReplayBuffer, got {type(buf).__name__}: "
                "create the model with replay_buffer_class=ADSReplayBuffer (and replay_buffer_kwargs="
                "dict(n_steps=...)). Other buffers would store the wrapper's placeholder rewards (0)."
            )
        vec_normalize = getattr(model, "_vec_normalize_env", None)
        if vec_normalize is not None and getattr(vec_normalize, "norm_reward", False):
            raise ValueError(
                "VecNormalize(norm_reward=True) normalises the replay rewards with statistics of the "
                "wrapper's placeholder rewards (all 0): use VecNormalize(..., norm_reward=False) with ADS."
            )
        if buf.info_key != self.info_key:
            raise ValueError(f"buffer info_key {buf.info_key!r} differs from the callback's {self.info_key!r}")
        try:
            check_gamma(model.gamma, f"{type(model).__name__}(gamma=...)")
        except ValueError as err:
            raise ValueError(
                f"ADSCallback: {err} Pass gamma in (0, 1) to the algorithm (the schedule then sets model.gamma "
                "and the replay buffer's gamma together at training start)."
            ) from err
        model_n = int(getattr(model, "n_steps", 1))
        if model_n > 1 and buf.n_steps != model_n:
            if buf.n_steps_explicit:
                raise ValueError(
                    f"n_steps conflict: the algorithm has n_steps={model_n} but the ADSReplayBuffer was "
                    f"created with n_steps={buf.n_steps}; set only replay_buffer_kwargs=dict(n_steps=...)."
                )
            buf.n_steps = model_n
        return buf

    def build_recognizer(self, env: gym.Env | VecEnv) -> Any:
        """Ask env's ADSRewardWrapper (first env of a VecEnv) for a recognizer."""
        try:
            if isinstance(env, VecEnv):
                rec = env.env_method("make_recognizer", indices=0, **self.recognizer_kwargs)[0]
            else:
                rec = env.get_wrapper_attr("make_recognizer")(**self.recognizer_kwargs)
        except AttributeError as err:
            raise AttributeError(
                "ADSCallback(recognizer=None) builds its recognizer with the env's "
                "ADSRewardWrapper.make_recognizer(), but the env has none: wrap the env with "
                "ads_wrappers.ADSRewardWrapper or pass recognizer=ProgressRecognizer(...)."
            ) from err
        return rec

    def attach(self, model) -> None:
        """Bind to ``model`` now (``learn`` does it too): recognizer, gamma, consumer registration.

        Used by :func:`sb3_integration.persistence.load_run` so that a loaded model already has the
        restored gamma before ``learn`` is called.
        """
        self.model = model
        self._check_model(model)
        self._ensure_recognizer(model.get_env())
        self._setup_eval_env()
        self._register_consumers(model.get_env())
        self._attach_learner_reward(model)
        self._apply_schedule()

    def _attach_learner_reward(self, model) -> None:
        if self.learner_reward is None:
            if self._pending_learner_reward_state is not None:
                raise ValueError(
                    "ADSCallback: the saved run has a learner-side reward (e.g. GAIfO's discriminator) but this "
                    "callback has none: pass learner_reward=... (load_run: callback_kwargs=dict(learner_reward=...))."
                )
            return
        if getattr(self.learner_reward, "model", None) is not model:
            self.learner_reward.attach(model)
        if self._pending_learner_reward_state is not None:
            self.learner_reward.load_state_dict(self._pending_learner_reward_state)
            self._pending_learner_reward_state = None
        model.replay_buffer.set_reward_override(self.learner_reward.rewards)

    def _ensure_recognizer(self, env) -> None:
        if self.recognizer is None:
            source = env if env is not None else self.eval_env
            if source is None:
                raise ValueError("no env to build the recognizer from: pass recognizer=...")
            self.recognizer = self.build_recognizer(source)
        if self._pending_recognizer_state is not None:
            self.recognizer.load_state_dict(self._pending_recognizer_state)
            self._pending_recognizer_state = None

    def _setup_eval_env(self) -> None:
        if self.eval_env is None or self._eval_vec is not None:
            return
        if isinstance(self.eval_env, VecEnv):
            self._eval_vec = self.eval_env
        else:
            env = self.eval_env
            self._eval_vec = DummyVecEnv([lambda: env])

    def _register_consumers(self, env: VecEnv | None) -> None:
        """Tell the ADS wrappers of the training and eval envs that their payload is consumed."""
        for vec in (env, self._eval_vec):
            if vec is not None and vec.has_attr("register_consumer"):
                vec.env_method("register_consumer", type(self).__name__)

    def _on_training_start(self) -> None:
        env = self.training_env
        self._ensure_recognizer(env)
        self._setup_eval_env()
        self._register_consumers(env)
        self._attach_learner_reward(self.model)
        self._episodes = EpisodeAccumulator(env.num_envs, self.info_key, self.success_key, self.success_min_steps)
        if self._eval_vec is not None and self.next_eval_step is None:
            self.next_eval_step = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        elif self.next_eval_step is not None and self.num_timesteps < self.next_eval_step - self.eval_freq:
            warnings.warn(
                f"ADSCallback: the step counter went back to {self.num_timesteps} (learn(reset_num_timesteps=True) "
                f"after load_run?) while the next evaluation was due at step {self.next_eval_step}: the "
                "evaluations restart from here and schedules in frames restart from 0. Continue a loaded run "
                "with learn(n, reset_num_timesteps=False).",
                stacklevel=2,
            )
            self.next_eval_step = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        self._apply_schedule()
        self._record()

    # ------------------------------------------------------------------ schedule and scale
    def _find_demo_horizon(self, env: VecEnv | None) -> int | None:
        if self.demo_horizon is None and env is not None and env is not self._asked_demo_horizon:
            self._asked_demo_horizon = env
            if env.has_attr("demo_horizon"):  # else not an ADSRewardWrapper: only truncating schedules need T
                self.demo_horizon = int(env.get_attr("demo_horizon", indices=0)[0])
        return self.demo_horizon

    def progress(self) -> TrainingProgress:
        """The training progress the schedule sees now."""
        steps = int(self.model.num_timesteps) if self.model is not None else 0
        recognizer = self.recognizer
        return TrainingProgress(
            steps=steps,
            frames=steps * self.frames_per_step,
            k=self.k,
            horizon=self._find_demo_horizon(self.model.get_env() if self.model is not None else None),
            recognizer_gamma=None if recognizer is None else float(recognizer.gamma),
        )

    def current_gamma(self) -> float:
        return float(self.schedule(self.progress()).gamma)

    def _apply_schedule(self) -> None:
        try:
            value = self.schedule(self.progress())
            gamma = check_gamma(value.gamma)
        except ValueError as err:
            raise ValueError(f"ADSCallback: invalid discount from {self.schedule!r} (k={self.k}): {err}") from err
        self.gamma = gamma
        self.model.gamma = gamma
        self.model.replay_buffer.gamma = gamma
        env = self.model.get_env()
        if env is not None and (value.horizon != self.horizon or env is not self._horizon_env):
            if value.horizon is not None or self._horizon_env is env:  # fresh envs already have the full horizon
                if not env.has_attr("set_horizon"):
                    raise AttributeError(
                        f"ADSCallback: {self.schedule!r} truncates episodes, which needs the training envs wrapped "
                        "with ads_wrappers.ADSRewardWrapper (set_horizon)."
                    )
                env.env_method("set_horizon", value.horizon)
            self._horizon_env = env
            if self.verbose >= 1 and value.horizon != self.horizon:
                print(f"ADS: horizon {self.horizon} -> {value.horizon} at step {self.num_timesteps}")
        self.horizon = value.horizon

    @property
    def k(self) -> int | None:
        return None if self.recognizer is None else int(self.recognizer.k)

    @property
    def reward_scale(self) -> float | None:
        """The replay buffer's reward scale (``None`` before the first episode or before attaching)."""
        buffer = getattr(self.model, "replay_buffer", None) if self.model is not None else None
        return None if buffer is None else buffer.reward_scale

    def _proxy_return(self, record: EpisodeRecord) -> float:
        scale = self.model.replay_buffer.scale
        scale.fit(record.rewards)  # a no-op once fixed; the buffer fits the same way in add()
        return scale.episode_return(record.rewards)

    # ------------------------------------------------------------------ gradient-step gate
    @property
    def gradient_steps_gated(self) -> bool:
        """Whether the callback has set ``model.gradient_steps = 0`` for this rollout (no ready data)."""
        return self._user_gradient_steps is not None

    @contextmanager
    def ungated_gradient_steps(self) -> Iterator[None]:
        """Within the block ``model.gradient_steps`` has the user's value even while gated (to save it)."""
        gated = self._user_gradient_steps
        if gated is None:
            yield
            return
        self.model.gradient_steps = gated
        try:
            yield
        finally:
            self.model.gradient_steps = 0

    # ------------------------------------------------------------------ training loop hooks
    def _on_rollout_start(self) -> None:
        self._rollout_steps = 0
        if self._user_gradient_steps is not None:
            self.model.gradient_steps = self._user_gradient_steps
            self._user_gradient_steps = None

    def _on_rollout_end(self) -> None:
        # Nothing relabelled yet (no episode ended): skip this round of gradient steps.
        if self.model.replay_buffer.n_ready == 0 and self._user_gradient_steps is None:
            self._user_gradient_steps = self.model.gradient_steps
            self.model.gradient_steps = 0
        if self.learner_reward is not None:
            self.n_learner_reward_steps += int(self.learner_reward.train_steps(self.planned_gradient_steps()))

    def planned_gradient_steps(self) -> int:
        """The gradient steps SB3 takes after the rollout that just ended (its rule in ``learn``)."""
        model = self.model
        if model.gradient_steps == 0 or not (0 < model.num_timesteps and model.num_timesteps > model.learning_starts):
            return 0
        return int(model.gradient_steps) if model.gradient_steps >= 0 else int(self._rollout_steps)

    def _on_training_end(self) -> None:
        self._on_rollout_start()
        steps = int(self.model.num_timesteps)
        if self.eval_at_end and self._eval_vec is not None and steps > 0 and self.last_eval_step != steps:
            self.num_timesteps = steps
            self.evaluate()  # the final policy is always evaluated, whatever eval_freq

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        self._rollout_steps += len(dones)
        costs = []
        for e, info in enumerate(infos):
            record = self._episodes.step(e, info, bool(dones[e]))
            if record is None:
                continue
            proxy = self._proxy_return(record)
            self._proxy_returns.append(proxy)
            self._env_returns.append(record.env_return)
            if record.success is not None:
                self._successes.append(record.success)
            if isinstance(info.get("episode"), dict):  # Monitor's entry, read by SB3 after this hook
                info["episode"]["r"] = proxy
            self.n_train_episodes += 1
            costs.append(record.costs)
        if costs:
            if self.update_mode == "episodes":
                self._update_recognizer(costs)
        self._apply_schedule()  # schedules in frames move on every step
        if costs:
            self._record()
        if self._eval_vec is not None and self.num_timesteps >= self.next_eval_step:
            self.evaluate()
            while self.next_eval_step <= self.num_timesteps:
                self.next_eval_step += self.eval_freq
        return True

    def _update_recognizer(self, costs: list[np.ndarray]) -> None:
        old_k = self.k
        started = time.perf_counter()
        self.recognizer.update(costs)
        self.recognizer_seconds += time.perf_counter() - started
        self.n_updates += 1
        self._apply_schedule()
        if self.verbose >= 1 and self.k != old_k:
            print(f"ADS: k {old_k} -> {self.k}, gamma {self.gamma:.4f} at step {self.num_timesteps}")

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> dict[str, float]:
        """Run ``n_eval_episodes`` deterministic episodes on the eval env (full horizon); in ``"eval"`` mode
        they also update the recognizer."""
        if self._eval_vec is None:
            raise ValueError("evaluate() needs eval_env")
        env = self._eval_vec
        episodes = EpisodeAccumulator(
            env.num_envs, self.info_key, self.success_key, self.success_min_steps, "eval_env: ", self.subgoal_keys
        )
        records: list[EpisodeRecord] = []

        def collect(local_vars: dict[str, Any], _globals: dict[str, Any]) -> None:
            record = episodes.step(local_vars["i"], local_vars["info"], bool(local_vars["done"]))
            if record is not None:
                records.append(record)

        evaluate_policy(
            self.model, env, n_eval_episodes=self.n_eval_episodes, deterministic=True, callback=collect, warn=False
        )
        if self.update_mode == "eval":
            self._update_recognizer([r.costs for r in records])
        self.n_evals += 1
        self.last_eval_step = int(self.model.num_timesteps)
        self.last_eval = {
            "env_reward_mean": float(np.mean([r.env_return for r in records])),
            "proxy_reward_mean": float(np.mean([self._proxy_return(r) for r in records])),
        }
        successes = [r.success for r in records if r.success is not None]
        if successes:
            self.last_eval["env_success_rate"] = float(np.mean(successes))
        for key in self.subgoal_keys:
            reached = [r.subgoals[key] for r in records if key in r.subgoals]
            if reached:
                self.last_eval[f"{key}_rate"] = float(np.mean(reached))
        self._record()
        return dict(self.last_eval)

    # ------------------------------------------------------------------ logging
    def relabel_seconds(self) -> float:
        """Wall-clock seconds the wrappers of the training and eval envs spent relabelling episodes (cumulative)."""
        total = self._relabel_offset
        model = getattr(self, "model", None)  # set by init_callback / attach
        envs = (model.get_env() if model is not None else None, self._eval_vec)
        for vec in dict.fromkeys(v for v in envs if v is not None):
            if vec.has_attr("relabel_seconds"):
                total += float(sum(vec.get_attr("relabel_seconds")))
        return total

    def _record(self) -> None:
        record = self.logger.record
        record("time/relabel_s", self.relabel_seconds())
        record("time/recognizer_s", self.recognizer_seconds)
        record("ads/gamma", self.gamma)
        horizon = self.horizon if self.horizon is not None else self.demo_horizon
        if horizon is not None:
            record("ads/horizon", horizon)
        record("ads/progress_k", self.k)
        agent = getattr(self.recognizer, "last_agent_score", None)
        ref = getattr(self.recognizer, "last_ref_score", None)
        if agent is not None and np.isfinite(agent):  # NaN before the first test
            record("ads/match_score", float(agent))
        if ref is not None and np.isfinite(ref):
            record("ads/ref_score", float(ref))
        if self.reward_scale is not None:
            record("ads/reward_scale", float(self.reward_scale))
        if self._proxy_returns:
            record("ads/proxy_reward_mean", float(np.mean(self._proxy_returns)))
        if self._env_returns:
            record("rollout/ep_env_rew_mean", float(np.mean(self._env_returns)))
        if self._successes:
            record("rollout/ep_success_rate", float(np.mean(self._successes)))
        if self.update_mode == "eval":
            if self.last_eval:
                record("ads/env_reward_mean", self.last_eval["env_reward_mean"])
                record("ads/eval_proxy_reward_mean", self.last_eval["proxy_reward_mean"])
                if "env_success_rate" in self.last_eval:
                    record("ads/env_success_rate", self.last_eval["env_success_rate"])
        else:
            if self._env_returns:
                record("ads/env_reward_mean", float(np.mean(self._env_returns)))
            if self._successes:
                record("ads/env_success_rate", float(np.mean(self._successes)))

    # ------------------------------------------------------------------ persistence
    def config(self) -> dict[str, Any]:
        """Constructor arguments (except ``recognizer`` and ``eval_env``), JSON-compatible."""
        return {
            "update_mode": self.update_mode,
            "eval_freq": self.eval_freq,
            "n_eval_episodes": self.n_eval_episodes,
            "fixed_gamma": self.fixed_gamma,
            "schedule": None if self.fixed_gamma is not None else self.schedule.spec(),
            "frames_per_step": self.frames_per_step,
            "recognizer_kwargs": dict(self.recognizer_kwargs),
            "info_key": self.info_key,
            "success_key": self.success_key,
            "success_min_steps": self.success_min_steps,
            "subgoal_keys": list(self.subgoal_keys),
            "stats_window": self.stats_window,
            "eval_at_end": self.eval_at_end,
            "verbose": self.verbose,
        }

    def state_dict(self) -> dict[str, Any]:
        """Config, recognizer state, gamma and counters (the reward scale is the buffer's, not here)."""
        rec_state = self.recognizer.state_dict() if self.recognizer is not None else self._pending_recognizer_state
        return {
            "version": STATE_VERSION,
            "config": self.config(),
            "recognizer": rec_state,
            "gamma": self.gamma,
            "k": self.k,
            "next_eval_step": self.next_eval_step,
            "last_eval_step": self.last_eval_step,
            "n_updates": self.n_updates,
            "n_train_episodes": self.n_train_episodes,
            "n_evals": self.n_evals,
            "last_eval": dict(self.last_eval),
            "proxy_returns": list(self._proxy_returns),
            "env_returns": list(self._env_returns),
            "successes": list(self._successes),
            "learner_reward": (
                self._pending_learner_reward_state if self._pending_learner_reward_state is not None
                else None if self.learner_reward is None else self.learner_reward.state_dict()
            ),
            "n_learner_reward_steps": self.n_learner_reward_steps,
            "relabel_s": self.relabel_seconds(),
            "recognizer_s": self.recognizer_seconds,
        }  # fmt: skip

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore counters and the recognizer state (applied now, or when the recognizer is built).

        :raises ValueError: for a state written by a newer layout (``state["version"]`` > this version's)
        """
        if int(state.get("version", 1)) > STATE_VERSION:
            raise ValueError(
                f"the ADS state has layout version {state['version']}, this library reads up to {STATE_VERSION}: "
                "it was written by a newer version; upgrade the library to load it."
            )
        if state.get("recognizer") is not None:
            if self.recognizer is not None:
                self.recognizer.load_state_dict(state["recognizer"])
            else:
                self._pending_recognizer_state = state["recognizer"]
        self.gamma = state.get("gamma")
        self.next_eval_step = state.get("next_eval_step")
        self.last_eval_step = state.get("last_eval_step")
        self.n_updates = int(state.get("n_updates", 0))
        self.n_train_episodes = int(state.get("n_train_episodes", 0))
        self.n_evals = int(state.get("n_evals", 0))
        self.last_eval = dict(state.get("last_eval", {}))
        self._proxy_returns.extend(state.get("proxy_returns", []))
        self._env_returns.extend(state.get("env_returns", []))
        self._successes.extend(state.get("successes", []))
        self.n_learner_reward_steps = int(state.get("n_learner_reward_steps", 0))
        self._relabel_offset = float(state.get("relabel_s", 0.0))
        self.recognizer_seconds = float(state.get("recognizer_s", 0.0))
        if state.get("learner_reward") is not None:
            if self.learner_reward is not None and getattr(self.learner_reward, "model", None) is not None:
                self.learner_reward.load_state_dict(state["learner_reward"])
            else:  # applied when attached
                self._pending_learner_reward_state = state["learner_reward"]

    @classmethod
    def from_state_dict(
        cls, state: dict[str, Any], *, recognizer: Any = None, eval_env=None, **overrides: Any
    ) -> ADSCallback:
        """A callback configured and restored from :meth:`state_dict` (``overrides`` replace config)."""
        kwargs = dict(state.get("config", {}))
        kwargs.update(overrides)
        callback = cls(recognizer, eval_env=eval_env, **kwargs)
        callback.load_state_dict(state)
        return callback
