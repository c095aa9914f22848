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
  ``eval_freq`` steps (``callback.evaluation.last_eval``); after each, the ``callback_after_eval``
  children (:class:`~sb3_integration.evaluation.EvalEventCallback`) get its
  :class:`~sb3_integration.evaluation.EvalResult`, as SB3's ``EvalCallback`` fires its
  ``callback_after_eval`` (the last one flagged ``final``); in ``"episodes"`` mode they only measure, in ``"eval"`` mode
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

import warnings
from collections import deque
from collections.abc import Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from ads_wrappers.contract import INFO_KEY
from ads_wrappers.episodes import DEFAULT_SUBGOAL_KEYS, EpisodeAccumulator, EpisodeRecord
from ads_wrappers.progress import Recognizer
from ads_wrappers.schedules import Schedule, check_gamma
from ads_wrappers.subgoals import SubGoal, as_subgoals
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.discount import RULE_UPDATE_MODES, UPDATE_MODES, DiscountController, update_mode_for_rule
from sb3_integration.evaluation import ADSEvaluation, EvalEventCallback, EvalResult, demo_progress, eval_event_child
from sb3_integration.learner_steps import GradientStepGate, LearnerReward, LearnerRewardHost, planned_gradient_steps

__all__ = ["ADSCallback"]

#: The layout of :meth:`ADSCallback.state_dict`; a state from a newer layout is refused on load.
#: 3: the recognizer's state names its bound on k ``max_k`` (was ``horizon``; layout 2 still loads).
STATE_VERSION = 3


def resolve_update_mode(update_mode: str | None, rule: str | None, has_eval_env: bool) -> str:
    """The update mode to use: the rule's own when ``None``; checked against the eval env; warns on a mismatch."""
    derived = update_mode is None
    if derived:
        update_mode = update_mode_for_rule(rule)
    if update_mode not in UPDATE_MODES:
        raise ValueError(f"update_mode must be one of {UPDATE_MODES} or None, got {update_mode!r}")
    if update_mode == "eval" and not has_eval_env:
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


def adopt_model(model: Any, info_key: str) -> ADSReplayBuffer:
    """Check that ``model`` can be trained with ADS and return its ADS replay buffer, which takes the algorithm's
    ``n_steps`` when only the algorithm sets one (the one change it makes; a conflict is refused).

    :raises TypeError: an on-policy algorithm, or a buffer that is not an :class:`ADSReplayBuffer`
    :raises ValueError: reward normalisation, another ``info_key``, gamma outside (0, 1), two ``n_steps``
    """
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
    if buf.info_key != info_key:
        raise ValueError(f"buffer info_key {buf.info_key!r} differs from the callback's {info_key!r}")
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

    :param recognizer: a :class:`~ads_wrappers.progress.Recognizer` (e.g. a ``ProgressRecognizer``); ``None``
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
    :param subgoal_keys: sub-goals (:class:`~ads_wrappers.subgoals.SubGoal`, e.g. a task's entries of
        ``ads_wrappers.envs.metaworld_subgoals``) or info keys of flags (default Meta-World's ``near_object``
        and ``grasp_success``, which on some tasks are on by construction): each evaluation reports the
        fraction of episodes in which each was on at some step as ``evaluation.last_eval[goal.column]``
        (``"subgoal_<stage>_rate"``, or ``"<key>_rate"`` for a flag; keys the env never reports are left out)
    :param stats_window: training episodes averaged in the logged statistics
    :param eval_at_end: evaluate when ``learn`` ends unless the last evaluation was at that step (with
        ``eval_env``), so the final policy is always evaluated
    :param learner_reward: a :class:`~sb3_integration.learner_steps.LearnerReward`, e.g. GAIfO's
        discriminator; ``None``: the buffer writes the wrapper's rewards
    :param callback_after_eval: children, :class:`~sb3_integration.evaluation.EvalEventCallback` s: each gets
        every evaluation's result (``on_eval``; ``False`` stops training) and this callback's other hooks after its
        own work, and may wrap the first env of an evaluation's episodes
    :param verbose: 1 prints every change of k
    """

    model: OffPolicyAlgorithm  # adopt_model refuses any other

    def __init__(
        self,
        recognizer: Recognizer | None = None,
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
        subgoal_keys: Sequence[SubGoal | str] = DEFAULT_SUBGOAL_KEYS,
        stats_window: int = 100,
        learner_reward: LearnerReward | None = None,
        eval_at_end: bool = True,
        callback_after_eval: EvalEventCallback | Sequence[EvalEventCallback] | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose=verbose)
        self.children: list[BaseCallback] = []
        children = () if callback_after_eval is None else callback_after_eval
        self.add_callback_after_eval(*([children] if isinstance(children, BaseCallback) else children))
        self.evaluation = ADSEvaluation(
            eval_env, eval_freq, n_eval_episodes, info_key, success_key, success_min_steps, subgoal_keys
        )
        self.discount = DiscountController(recognizer, schedule, fixed_gamma, frames_per_step, recognizer_kwargs)
        self.update_mode = resolve_update_mode(update_mode, self.discount.rule, eval_env is not None)
        self.info_key, self.success_key = info_key, success_key
        self.success_min_steps = int(success_min_steps)
        self.stats_window = int(stats_window)
        self.eval_at_end = bool(eval_at_end)
        self.gate = GradientStepGate()
        self.learner = LearnerRewardHost(learner_reward)
        self.n_train_episodes = 0
        self._proxy_returns: deque[float] = deque(maxlen=self.stats_window)
        self._env_returns: deque[float] = deque(maxlen=self.stats_window)
        self._successes: deque[float] = deque(maxlen=self.stats_window)
        self._episodes: EpisodeAccumulator | None = None
        self._rollout_steps = 0  # env steps (summed over envs) of the running rollout
        self._continue_training = True  # False once a child asked to stop at this step's evaluation
        self._relabel_offset = 0.0  # relabelling seconds of the run before a load_state_dict

    # ------------------------------------------------------------------ the parts' state, read here
    recognizer = property(lambda self: self.discount.recognizer, doc="The progress recognizer (``None`` until built).")
    gamma = property(lambda self: self.discount.gamma, doc="The discount last applied (``None`` before).")
    k = property(lambda self: self.discount.k, doc="The recognizer's k (``None`` until built).")

    @property
    def reward_scale(self) -> float | None:
        """The replay buffer's reward scale (``None`` before the first episode or before attaching)."""
        buffer = getattr(self.model, "replay_buffer", None) if self.model is not None else None
        return None if buffer is None else buffer.reward_scale

    def add_callback_after_eval(self, *callbacks: EvalEventCallback) -> None:
        """Add children (before ``learn``): each gets every evaluation's result and the callback's other hooks
        after the callback's own work (``parent``: this one).

        :raises TypeError: for a child that is not an :class:`~sb3_integration.evaluation.EvalEventCallback`
            (an SB3 callback such as ``StopTrainingOnRewardThreshold`` reads ``EvalCallback``'s attributes)
        """
        for child in map(eval_event_child, callbacks):
            child.parent = self
            self.children.append(child)

    @property
    def _buffer(self) -> ADSReplayBuffer:
        """The model's replay buffer, an ADSReplayBuffer (``adopt_model`` saw to it when attaching)."""
        return cast(ADSReplayBuffer, self.model.replay_buffer)

    def ungated_gradient_steps(self) -> Any:
        """Within the block ``model.gradient_steps`` has the user's value even while gated (to save it)."""
        return self.gate.ungated(self.model)

    def planned_gradient_steps(self) -> int:
        """The gradient steps SB3 takes after the rollout that just ended (its rule in ``learn``)."""
        return planned_gradient_steps(self.model, self._rollout_steps)

    # ------------------------------------------------------------------ setup
    def _init_callback(self) -> None:
        adopt_model(self.model, self.info_key)
        for child in self.children:
            child.init_callback(self.model)

    def attach(self, model: OffPolicyAlgorithm) -> None:
        """Bind to ``model`` now (``learn`` does it too): recognizer, gamma, consumer registration.

        Used by :func:`sb3_integration.persistence.load_run` so that a loaded model already has the
        restored gamma before ``learn`` is called.
        """
        self.model = model
        adopt_model(model, self.info_key)
        self._bind(model.get_env())
        self.discount.apply(model, self.verbose)

    def _bind(self, env: VecEnv | None) -> None:
        self.discount.ensure_recognizer(env if env is not None else self.evaluation.env)
        self.evaluation.setup()
        for vec in (env, self.evaluation.vec):  # their payload is consumed: no "rewards unclaimed" warning
            if vec is not None and vec.has_attr("register_consumer"):
                vec.env_method("register_consumer", type(self).__name__)
        self.learner.attach(self.model)

    # ------------------------------------------------------------------ training loop hooks (children after)
    def update_child_locals(self, locals_: dict[str, Any]) -> None:
        for child in self.children:
            child.update_locals(locals_)

    def _on_training_start(self) -> None:
        env = self.training_env
        self._bind(env)
        self._episodes = EpisodeAccumulator(env.num_envs, self.info_key, self.success_key, self.success_min_steps)
        self.evaluation.start(self.num_timesteps, self.locals.get("total_timesteps"))
        self.discount.apply(self.model, self.verbose)
        self._record()
        for child in self.children:
            child.on_training_start(self.locals, self.globals)

    def _on_rollout_start(self) -> None:
        self._rollout_steps = 0
        self.gate.open(self.model)
        for child in self.children:
            child.on_rollout_start()

    def _on_rollout_end(self) -> None:
        self.gate.close_if_empty(self.model)  # nothing relabelled yet (no episode ended): skip this round
        self.learner.train(self.planned_gradient_steps())
        for child in self.children:
            child.on_rollout_end()

    def _on_training_end(self) -> None:
        self._rollout_steps = 0
        self.gate.open(self.model)
        steps = int(self.model.num_timesteps)
        evaluation = self.evaluation
        if self.eval_at_end and evaluation.vec is not None and steps > 0 and evaluation.last_eval_step != steps:
            self.num_timesteps = steps
            self.evaluate(final=True)  # the final policy is always evaluated, whatever eval_freq
        evaluation.total_steps = None
        for child in self.children:
            child.on_training_end()

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        episodes = self._episodes
        assert episodes is not None, "attach() builds the accumulator before the first step"
        self._rollout_steps += len(dones)
        costs, checked = [], []
        for e, info in enumerate(infos):
            record = episodes.step(e, info, bool(dones[e]))
            if record is not None:
                costs.append(self._account(record, info))
                checked.append(info[self.info_key])
        if checked:  # validated by the accumulator: the buffer's add() of this step does not check them again
            self._buffer.payloads_checked(checked)
        if costs and self.update_mode == "episodes":
            self._update_recognizer(costs)
        self.discount.apply(self.model, self.verbose)  # schedules in frames move on every step
        if costs:
            self._record()
        self._continue_training = True
        if self.evaluation.due(self.num_timesteps):
            self.evaluate(self.evaluation.is_final(self.num_timesteps))
            self.evaluation.advance(self.num_timesteps)
        go_on = self._continue_training
        for child in self.children:
            go_on = child.on_step() and go_on
        return go_on

    def _account(self, record: EpisodeRecord, info: dict[str, Any]) -> np.ndarray:
        """Statistics of a finished training episode; its costs for the recognizer."""
        proxy = self._proxy_return(record)
        self._proxy_returns.append(proxy)
        self._env_returns.append(record.env_return)
        if record.success is not None:
            self._successes.append(record.success)
        if isinstance(info.get("episode"), dict):  # Monitor's entry, read by SB3 after this hook
            info["episode"]["r"] = proxy
        self.n_train_episodes += 1
        return record.costs

    def _proxy_return(self, record: EpisodeRecord) -> float:
        scale = self._buffer.scale
        scale.fit(record.rewards)  # a no-op once fixed; the buffer fits the same way in add()
        return scale.episode_return(record.rewards)

    def _update_recognizer(self, costs: list[np.ndarray]) -> None:
        old_k = self.k
        self.discount.update(costs)
        self.discount.apply(self.model, self.verbose)
        if self.verbose >= 1 and self.k != old_k:
            print(f"ADS: k {old_k} -> {self.k}, gamma {self.gamma:.4f} at step {self.num_timesteps}")

    def evaluate(self, final: bool = False) -> EvalResult:
        """Run ``n_eval_episodes`` deterministic episodes on the eval env (full horizon; in ``"eval"`` mode they
        also update the recognizer) and tell the ``callback_after_eval`` children (a child that returns ``False``
        stops training); ``final``: the run's last evaluation."""
        wrappers = [child.episode_wrapper(final) for child in self.children if isinstance(child, EvalEventCallback)]
        records = self.evaluation.run(self.model, [w for w in wrappers if w is not None])
        if self.update_mode == "eval":
            self._update_recognizer([r.costs for r in records])
        discount = self.discount
        progress = demo_progress(discount.recognizer, discount.k, records)
        result = EvalResult(
            step=int(self.model.num_timesteps),
            index=self.evaluation.n_evals + 1,
            final=bool(final),
            **self.evaluation.measure(records, self._proxy_return),
            demo_progress=progress["demo_progress"],
            prefix_fraction=progress["prefix_fraction"],
            gamma=discount.gamma,
            k=discount.k,
            horizon=discount.horizon,
            relabel_s=self.relabel_seconds(),
            recognizer_s=discount.recognizer_seconds,
        )
        self.evaluation.count(result)
        self._record()
        for child in self.children:
            if isinstance(child, EvalEventCallback):
                self._continue_training = child.on_eval(result) and self._continue_training
        return result

    # ------------------------------------------------------------------ logging
    def relabel_seconds(self) -> float:
        """Wall-clock seconds the wrappers of the training and eval envs spent relabelling episodes (cumulative)."""
        total = self._relabel_offset
        model = getattr(self, "model", None)  # set by init_callback / attach
        envs = (model.get_env() if model is not None else None, self.evaluation.vec)
        for vec in dict.fromkeys(v for v in envs if v is not None):
            if vec.has_attr("relabel_seconds"):
                total += float(sum(vec.get_attr("relabel_seconds")))
        return total

    def _record(self) -> None:
        record = self.logger.record
        record("time/relabel_s", self.relabel_seconds())
        discount = self.discount
        record("time/recognizer_s", discount.recognizer_seconds)
        record("ads/gamma", discount.gamma)
        horizon = discount.horizon if discount.horizon is not None else discount.demo_horizon
        if horizon is not None:
            record("ads/horizon", horizon)
        record("ads/progress_k", discount.k)
        for key, attr in (("ads/match_score", "last_agent_score"), ("ads/ref_score", "last_ref_score")):
            score = getattr(self.recognizer, attr, None)
            if score is not None and np.isfinite(score):  # NaN before the first test
                record(key, float(score))
        if self.reward_scale is not None:
            record("ads/reward_scale", float(self.reward_scale))
        training = {
            "ads/proxy_reward_mean": self._proxy_returns,
            "rollout/ep_env_rew_mean": self._env_returns,
            "rollout/ep_success_rate": self._successes,
        }
        if self.update_mode == "episodes":
            training.update({"ads/env_reward_mean": self._env_returns, "ads/env_success_rate": self._successes})
        for key, window in training.items():
            if window:
                record(key, float(np.mean(window)))
        last = self.evaluation.last_eval
        if self.update_mode == "eval" and last:
            record("ads/env_reward_mean", last["env_reward_mean"])
            record("ads/eval_proxy_reward_mean", last["proxy_reward_mean"])
            if "env_success_rate" in last:
                record("ads/env_success_rate", last["env_success_rate"])
        for key in ("demo_progress", "prefix_fraction"):
            if key in last:
                record(f"ads/{key}", last[key])

    # ------------------------------------------------------------------ persistence
    def config(self) -> dict[str, Any]:
        """Constructor arguments (except ``recognizer``, ``eval_env`` and the children), JSON-compatible."""
        discount, evaluation = self.discount, self.evaluation
        return {
            "update_mode": self.update_mode,
            "eval_freq": evaluation.eval_freq,
            "n_eval_episodes": evaluation.n_eval_episodes,
            "fixed_gamma": discount.fixed_gamma,
            "schedule": None if discount.fixed_gamma is not None else discount.schedule.spec(),
            "frames_per_step": discount.frames_per_step,
            "recognizer_kwargs": dict(discount.recognizer_kwargs),
            "info_key": self.info_key,
            "success_key": self.success_key,
            "success_min_steps": self.success_min_steps,
            "subgoal_keys": [goal.spec() for goal in as_subgoals(evaluation.subgoal_keys)],
            "stats_window": self.stats_window,
            "eval_at_end": self.eval_at_end,
            "verbose": self.verbose,
        }

    def state_dict(self) -> dict[str, Any]:
        """Config, the discount's state (recognizer, gamma, its counters), the evaluation clock and counters
        (the reward scale is the buffer's, not here)."""
        evaluation = self.evaluation
        return {
            "version": STATE_VERSION,
            "config": self.config(),
            **self.discount.state_dict(),
            "next_eval_step": evaluation.next_eval_step,
            "last_eval_step": evaluation.last_eval_step,
            "n_train_episodes": self.n_train_episodes,
            "n_evals": evaluation.n_evals,
            "last_eval": dict(evaluation.last_eval),
            "proxy_returns": list(self._proxy_returns),
            "env_returns": list(self._env_returns),
            "successes": list(self._successes),
            "learner_reward": self.learner.state_dict(),
            "n_learner_reward_steps": self.learner.n_steps,
            "relabel_s": self.relabel_seconds(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore counters and the recognizer state (applied now, or when the recognizer is built); the discount
        itself is not restored but recomputed by the schedule when the callback is attached (:meth:`attach`).

        :raises ValueError: for a state written by a newer layout (``state["version"]`` > this version's)
        """
        if int(state.get("version", 1)) > STATE_VERSION:
            raise ValueError(
                f"the ADS state has layout version {state['version']}, this library reads up to {STATE_VERSION}: "
                "it was written by a newer version; upgrade the library to load it."
            )
        self.discount.load_state_dict(state)
        evaluation = self.evaluation
        evaluation.next_eval_step = state.get("next_eval_step")
        evaluation.last_eval_step = state.get("last_eval_step")
        evaluation.n_evals = int(state.get("n_evals", 0))
        evaluation.last_eval = dict(state.get("last_eval", {}))
        self.n_train_episodes = int(state.get("n_train_episodes", 0))
        self._proxy_returns.extend(state.get("proxy_returns", []))
        self._env_returns.extend(state.get("env_returns", []))
        self._successes.extend(state.get("successes", []))
        self.learner.n_steps = int(state.get("n_learner_reward_steps", 0))
        self._relabel_offset = float(state.get("relabel_s", 0.0))
        if state.get("learner_reward") is not None:
            self.learner.load_state_dict(state["learner_reward"])

    @classmethod
    def from_state_dict(
        cls,
        state: dict[str, Any],
        *,
        recognizer: Recognizer | None = None,
        eval_env: gym.Env | VecEnv | None = None,
        **overrides: Any,
    ) -> ADSCallback:
        """A callback configured and restored from :meth:`state_dict` (``overrides`` replace config)."""
        kwargs = dict(state.get("config", {}))
        kwargs.update(overrides)
        callback = cls(recognizer, eval_env=eval_env, **kwargs)
        callback.load_state_dict(state)
        return callback
