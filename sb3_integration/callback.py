"""ADSCallback: hosts the progress recognizer, sets the discount live, logs ``ads/*``.

Use it with an off-policy SB3 / sb3-contrib algorithm whose replay buffer is an
:class:`~sb3_integration.buffers.ADSReplayBuffer` and whose envs are wrapped with
``ads_wrappers.ADSRewardWrapper``::

    model = TD3("MlpPolicy", venv, replay_buffer_class=ADSReplayBuffer,
                replay_buffer_kwargs=dict(n_steps=3))
    model.learn(1_000_000, callback=ADSCallback())                       # Algorithm 1 (paper)
    model.learn(1_000_000, callback=ADSCallback(update_mode="eval", eval_env=wrapped_eval_env))

What it does

* ``update_mode="episodes"`` (Algorithm 1 of the paper): every finished training episode's
  ``info["ads"]["costs"]`` is fed to the recognizer (the episodes that end on the same VecEnv
  step are passed together, as one list).
* ``update_mode="eval"`` (the authors' code): every ``eval_freq`` steps, ``n_eval_episodes``
  deterministic episodes are run on ``eval_env`` and the recognizer is updated from all their
  costs at once.  Steps are ``model.num_timesteps`` (agent steps summed over the envs of the
  VecEnv).  Action repeat is not counted: with an env that repeats each action ``r`` times, the
  reference's "every 10k frames" is ``eval_freq=10_000 // r``.
* After every update, ``gamma = recognizer.gamma`` (or ``fixed_gamma``) is written to
  ``model.gamma`` *and* ``model.replay_buffer.gamma``: the buffer's n-step returns and the
  bootstrap discounts it returns (``gamma ** n``) change at the very next gradient step.
* The reward scale: the first finished episode's ``info["ads"]["reward_scale"]`` becomes the
  buffer's shared scale and is broadcast to every training/eval env wrapper
  (``env_method("set_reward_scale", s)``), so that all envs agree.
* Gradient steps are skipped (``model.gradient_steps`` is set to 0 for that rollout only) while the
  replay buffer holds no relabelled transition, so ``learning_starts`` may be shorter than the
  first episode.
* Logs (SB3 logger): ``ads/gamma``, ``ads/progress_k``, ``ads/match_score``, ``ads/ref_score``,
  ``ads/proxy_reward_mean`` (mean proxy return per training episode, shared scale),
  ``ads/reward_scale``, ``ads/env_reward_mean`` (mean per-episode sum of ``info["env_reward"]``)
  and ``ads/env_success_rate`` when the env reports ``info["success"]`` (an episode succeeds
  when the flag is on for more than 3 of its steps).  In ``"eval"`` mode the last two describe the
  last evaluation; in ``"episodes"`` mode the last ``stats_window`` training episodes.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_integration.buffers import ADSReplayBuffer, MissingADSInfoError, _check_gamma, missing_ads_message

__all__ = ["ADSCallback"]

_UPDATE_MODES = ("episodes", "eval")


class ADSCallback(BaseCallback):
    """Automatic Discount Scheduling for SB3 off-policy algorithms.

    :param recognizer: a ``ProgressRecognizer`` (anything with ``k``, ``gamma``, ``update(costs)``,
        ``last_agent_score``, ``last_ref_score``, ``state_dict()``, ``load_state_dict()``); ``None``
        -> built at training start by the training env's wrapper, ``make_recognizer(**recognizer_kwargs)``
    :param update_mode: ``"episodes"`` (paper) or ``"eval"`` (reference code)
    :param eval_env: ADS-wrapped env or VecEnv for ``"eval"`` mode
    :param eval_freq: evaluation period in ``model.num_timesteps``
    :param n_eval_episodes: deterministic episodes per evaluation
    :param fixed_gamma: keep this discount (e.g. 0.99 for the OT baseline); k is still tracked and logged
    :param recognizer_kwargs: keyword arguments of ``make_recognizer`` (lam, alpha, rule, ...)
    :param info_key: key of the ADS payload in the final info of an episode
    :param success_key: info key of the env's success flag
    :param success_min_steps: an episode succeeds when the flag is on for more than this many steps
    :param stats_window: training episodes averaged in the logged statistics
    :param verbose: 1 prints every change of k
    """

    def __init__(
        self,
        recognizer: Any = None,
        *,
        update_mode: str = "episodes",
        eval_env: gym.Env | VecEnv | None = None,
        eval_freq: int = 10_000,
        n_eval_episodes: int = 10,
        fixed_gamma: float | None = None,
        recognizer_kwargs: dict[str, Any] | None = None,
        info_key: str = "ads",
        success_key: str = "success",
        success_min_steps: int = 3,
        stats_window: int = 100,
        verbose: int = 0,
    ):
        super().__init__(verbose=verbose)
        if update_mode not in _UPDATE_MODES:
            raise ValueError(f"update_mode must be one of {_UPDATE_MODES}, got {update_mode!r}")
        if update_mode == "eval" and eval_env is None:
            raise ValueError("update_mode='eval' needs eval_env (an ADSRewardWrapper-wrapped env or VecEnv)")
        if int(eval_freq) <= 0 or int(n_eval_episodes) <= 0:
            raise ValueError("eval_freq and n_eval_episodes must be positive")
        if fixed_gamma is not None:
            fixed_gamma = _check_gamma(fixed_gamma)
        self.recognizer = recognizer
        self.update_mode = update_mode
        self.eval_env = eval_env
        self.eval_freq = int(eval_freq)
        self.n_eval_episodes = int(n_eval_episodes)
        self.fixed_gamma = fixed_gamma
        self.recognizer_kwargs = dict(recognizer_kwargs or {})
        self.info_key = info_key
        self.success_key = success_key
        self.success_min_steps = int(success_min_steps)
        self.stats_window = int(stats_window)

        self.gamma: float | None = None
        self.next_eval_step: int | None = None
        self.n_updates = 0
        self.n_train_episodes = 0
        self.n_evals = 0
        self.last_eval: dict[str, float] = {}
        self._reward_scale: float | None = None  # restored scale, for a fresh buffer
        self._broadcast_scale_value: float | None = None
        self._saved_gradient_steps: int | None = None
        self._pending_recognizer_state: dict[str, Any] | None = None
        self._eval_vec: VecEnv | None = None
        self._proxy_returns: deque[float] = deque(maxlen=self.stats_window)
        self._env_returns: deque[float] = deque(maxlen=self.stats_window)
        self._successes: deque[float] = deque(maxlen=self.stats_window)
        self._ep_success_steps = np.zeros(0)
        self._ep_env_return = np.zeros(0)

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
        """Bind to ``model`` now (``learn`` does it too): recognizer, gamma, reward scale.

        Used by :func:`sb3_integration.persistence.load_run` so that a loaded model already has the
        restored gamma and its envs the restored reward scale before ``learn`` is called.
        """
        self.model = model
        self._check_model(model)
        self._ensure_recognizer(model.get_env())
        self._setup_eval_env()
        buf = model.replay_buffer
        if buf.reward_scale is None and self._reward_scale is not None:
            buf.set_reward_scale(self._reward_scale)
        self._broadcast_scale(force=True)
        self._apply_gamma()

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

    def _on_training_start(self) -> None:
        env = self.training_env
        self._ensure_recognizer(env)
        self._setup_eval_env()
        self._ep_success_steps = np.zeros(env.num_envs, dtype=np.int64)
        self._ep_env_return = np.zeros(env.num_envs, dtype=np.float64)
        if self.update_mode == "eval" and self.next_eval_step is None:
            self.next_eval_step = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        buf = self.model.replay_buffer
        if buf.reward_scale is None and self._reward_scale is not None:
            buf.set_reward_scale(self._reward_scale)
        self._broadcast_scale(force=True)
        self._apply_gamma()
        self._record()

    # ------------------------------------------------------------------ gamma and scale
    def current_gamma(self) -> float:
        return float(self.fixed_gamma if self.fixed_gamma is not None else self.recognizer.gamma)

    def _apply_gamma(self) -> None:
        try:
            gamma = _check_gamma(self.current_gamma())
        except ValueError as err:
            raise ValueError(f"ADSCallback: invalid discount from the recognizer (k={self.k}): {err}") from err
        self.gamma = gamma
        self.model.gamma = gamma
        self.model.replay_buffer.gamma = gamma

    @property
    def k(self) -> int | None:
        return None if self.recognizer is None else int(self.recognizer.k)

    @property
    def reward_scale(self) -> float | None:
        try:
            scale = self.model.replay_buffer.reward_scale
        except AttributeError:
            scale = None
        return scale if scale is not None else self._reward_scale

    def _broadcast_scale(self, force: bool = False) -> None:
        scale = self.model.replay_buffer.reward_scale
        if scale is None or (scale == self._broadcast_scale_value and not force):
            return
        envs = [self.model.get_env(), self._eval_vec]
        for env in envs:
            if env is not None:
                env.env_method("set_reward_scale", float(scale))
        self._broadcast_scale_value = float(scale)
        self._reward_scale = float(scale)

    # ------------------------------------------------------------------ training loop hooks
    def _on_rollout_start(self) -> None:
        if self._saved_gradient_steps is not None:
            self.model.gradient_steps = self._saved_gradient_steps
            self._saved_gradient_steps = None

    def _on_rollout_end(self) -> None:
        # Nothing relabelled yet (no episode ended): skip this round of gradient steps.
        if self.model.replay_buffer.n_ready == 0 and self._saved_gradient_steps is None:
            self._saved_gradient_steps = self.model.gradient_steps
            self.model.gradient_steps = 0

    def _on_training_end(self) -> None:
        self._on_rollout_start()

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        dones = self.locals["dones"]
        success_key = self.success_key
        for e, info in enumerate(infos):
            if info.get(success_key):
                self._ep_success_steps[e] += 1
            self._ep_env_return[e] += info.get("env_reward", 0.0)
        if np.any(dones):
            costs = []
            for e in np.flatnonzero(dones):
                e = int(e)
                info = infos[e]
                ads = info.get(self.info_key)
                if ads is None:
                    raise MissingADSInfoError(missing_ads_message(e, self.info_key))
                buf = self.model.replay_buffer
                if buf.reward_scale is None:
                    # the buffer would adopt it at add(), right after this hook; adopt it now to broadcast
                    buf.set_reward_scale(float(ads["reward_scale"]))
                self._proxy_returns.append(float(np.sum(ads["raw_rewards"])) * buf.reward_scale)
                self._env_returns.append(float(self._ep_env_return[e]))
                if success_key in info:
                    self._successes.append(float(self._ep_success_steps[e] > self.success_min_steps))
                self._ep_success_steps[e] = 0
                self._ep_env_return[e] = 0.0
                self.n_train_episodes += 1
                costs.append(ads["costs"])
            self._broadcast_scale()
            if self.update_mode == "episodes":
                self._update_recognizer(costs)
            self._record()
        if self.update_mode == "eval" and self.num_timesteps >= self.next_eval_step:
            self.evaluate()
            while self.next_eval_step <= self.num_timesteps:
                self.next_eval_step += self.eval_freq
        return True

    def _update_recognizer(self, costs: list[np.ndarray]) -> None:
        old_k = self.k
        self.recognizer.update(costs)
        self.n_updates += 1
        self._apply_gamma()
        if self.verbose >= 1 and self.k != old_k:
            print(f"ADS: k {old_k} -> {self.k}, gamma {self.gamma:.4f} at step {self.num_timesteps}")

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> dict[str, float]:
        """Run ``n_eval_episodes`` deterministic episodes on the eval env and update the recognizer."""
        if self._eval_vec is None:
            raise ValueError("evaluate() needs eval_env")
        env = self._eval_vec
        n_envs = env.num_envs
        targets = np.array([(self.n_eval_episodes + i) // n_envs for i in range(n_envs)])
        counts = np.zeros(n_envs, dtype=np.int64)
        success_steps = np.zeros(n_envs, dtype=np.int64)
        env_ret = np.zeros(n_envs)
        costs, successes, env_returns, proxy_returns = [], [], [], []
        scale = self.reward_scale
        obs = env.reset()
        while np.any(counts < targets):
            actions, _ = self.model.predict(obs, deterministic=True)
            obs, _, dones, infos = env.step(actions)
            for e in range(n_envs):
                if counts[e] >= targets[e]:
                    continue
                info = infos[e]
                if info.get(self.success_key):
                    success_steps[e] += 1
                env_ret[e] += info.get("env_reward", 0.0)
                if dones[e]:
                    ads = info.get(self.info_key)
                    if ads is None:
                        raise MissingADSInfoError("eval_env: " + missing_ads_message(e, self.info_key))
                    costs.append(ads["costs"])
                    s = scale if scale is not None else float(ads["reward_scale"])
                    proxy_returns.append(float(np.sum(ads["raw_rewards"])) * s)
                    env_returns.append(float(env_ret[e]))
                    if self.success_key in info:
                        successes.append(float(success_steps[e] > self.success_min_steps))
                    counts[e] += 1
                    success_steps[e] = 0
                    env_ret[e] = 0.0
        self._update_recognizer(costs)
        self.n_evals += 1
        self.last_eval = {
            "env_reward_mean": float(np.mean(env_returns)),
            "proxy_reward_mean": float(np.mean(proxy_returns)),
        }
        if successes:
            self.last_eval["env_success_rate"] = float(np.mean(successes))
        self._record()
        return dict(self.last_eval)

    # ------------------------------------------------------------------ logging
    def _record(self) -> None:
        record = self.logger.record
        record("ads/gamma", self.gamma)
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
            "recognizer_kwargs": dict(self.recognizer_kwargs),
            "info_key": self.info_key,
            "success_key": self.success_key,
            "success_min_steps": self.success_min_steps,
            "stats_window": self.stats_window,
            "verbose": self.verbose,
        }

    def state_dict(self) -> dict[str, Any]:
        rec_state = self.recognizer.state_dict() if self.recognizer is not None else self._pending_recognizer_state
        return {
            "version": 1,
            "config": self.config(),
            "recognizer": rec_state,
            "recognizer_class": None if self.recognizer is None else type(self.recognizer).__qualname__,
            "gamma": self.gamma,
            "k": self.k,
            "reward_scale": self.reward_scale,
            "next_eval_step": self.next_eval_step,
            "n_updates": self.n_updates,
            "n_train_episodes": self.n_train_episodes,
            "n_evals": self.n_evals,
            "last_eval": dict(self.last_eval),
            "proxy_returns": list(self._proxy_returns),
            "env_returns": list(self._env_returns),
            "successes": list(self._successes),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore counters and the recognizer state (applied now, or when the recognizer is built)."""
        if state.get("recognizer") is not None:
            if self.recognizer is not None:
                self.recognizer.load_state_dict(state["recognizer"])
            else:
                self._pending_recognizer_state = state["recognizer"]
        self.gamma = state.get("gamma")
        self._reward_scale = state.get("reward_scale")
        self.next_eval_step = state.get("next_eval_step")
        self.n_updates = int(state.get("n_updates", 0))
        self.n_train_episodes = int(state.get("n_train_episodes", 0))
        self.n_evals = int(state.get("n_evals", 0))
        self.last_eval = dict(state.get("last_eval", {}))
        self._proxy_returns.extend(state.get("proxy_returns", []))
        self._env_returns.extend(state.get("env_returns", []))
        self._successes.extend(state.get("successes", []))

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
