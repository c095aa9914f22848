"""RL Baselines3 Zoo hooks: OT rewards + ADS from a Zoo hyperparameter YAML (the optional ``zoo`` extra).

``python -m rl_zoo3.train --algo td3 --env ENV -conf examples/zoo/ads_td3.yml --gym-packages sb3_integration.zoo``
resolves the YAML's strings with the Zoo's own hooks:

* ``env_wrapper: [{sb3_integration.zoo.ADSZooWrapper: {demos: demos.npz, ...}}]`` -> :class:`ADSZooWrapper`,
  an :class:`~ads_wrappers.ADSRewardWrapper` whose demos are a :class:`~ads_wrappers.demos.DemoSet`
  ``.npz`` path (read once per process; the demo features are shared by every wrapper on the same file);
* ``replay_buffer_class: importlib.import_module('sb3_integration.zoo').ADSZooReplayBuffer``: the Zoo
  ``eval()``\\ s this key in its own module, where ``importlib`` is imported (a plain dotted name is not
  resolved there); ``replay_buffer_kwargs: {n_steps: 3}`` as usual;
* ``callback: [{sb3_integration.zoo.ADSZooCallback: {rule: reference, alpha: 0.2, lam: 0.9, ...}}]`` ->
  :class:`ADSZooCallback`, an :class:`~sb3_integration.callback.ADSCallback` built from plain YAML
  values that makes its own ADS evaluation env for the reference rule and writes ``ads_summary.json``
  into the Zoo's run directory when training ends.

Importing this module (``--gym-packages sb3_integration.zoo``) registers ``ADS/MetaWorld-v0``
(``env_kwargs: {task: reach-v3, ...}``, :func:`ads_wrappers.envs.make_metaworld_env`) and
``ADS/PointMass-v0``. ``--gym-packages sb3_integration.zoo_tune`` also adds ADS's ``alpha`` and ``lam``
to the Zoo's Optuna samplers (:func:`register_ads_tuning`).
"""

from __future__ import annotations

import os
import weakref
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecEnvWrapper,
    VecNormalize,
    VecTransposeImage,
    sync_envs_normalization,
)

from ads_wrappers.atomic import atomic_write_json
from ads_wrappers.costs import Metric
from ads_wrappers.demos import DemoSet
from ads_wrappers.ot import OTRewarder
from ads_wrappers.wrapper import ADSRewardWrapper, OnUnclaimed
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.callback import ADSCallback
from sb3_integration.evaluation import EvalResult
from sb3_integration.methods import parse_method

__all__ = [
    "ADS_KNOBS",
    "ADSZooCallback",
    "ADSZooReplayBuffer",
    "ADSZooWrapper",
    "SUMMARY_FILE",
    "register_ads_tuning",
    "register_envs",
]

#: the run's ADS summary (k, gamma, counters: for reading, never resumed from; a checkpoint's is ads_state.json)
SUMMARY_FILE = "ads_summary.json"
#: ADS's own tunable knobs: Optuna parameter name -> (recognizer keyword, low, high, log scale)
ADS_KNOBS: dict[str, tuple[str, float, float, bool]] = {
    "ads_alpha": ("alpha", 0.05, 0.5, True),
    "ads_lam": ("lam", 0.7, 0.98, False),
}

_DEMOS: dict[tuple[str, int], DemoSet] = {}
_REWARDERS: dict[tuple[Any, ...], OTRewarder] = {}  # (file, mtime), metric, epsilon, n_iters -> shared features
_LIVE: weakref.WeakSet[ADSZooWrapper] = weakref.WeakSet()


def _load_demos(path: str | os.PathLike[str]) -> tuple[DemoSet, tuple[str, int]]:
    """The DemoSet at ``path``, read once per process and file version."""
    resolved = Path(path).expanduser().resolve()
    if not resolved.is_file():
        raise FileNotFoundError(
            f"ADSZooWrapper: demos file {str(path)!r} not found (resolved against the working directory "
            f"{os.getcwd()}): record one with ads-demos / DemoSet.save(), or give an absolute path."
        )
    key = (str(resolved), resolved.stat().st_mtime_ns)
    if key not in _DEMOS:
        _DEMOS[key] = DemoSet.load(resolved)
    return _DEMOS[key], key


def _monitor_dir(env: gym.Env) -> str | None:
    """The directory of the Monitor file inside ``env`` (the Zoo's run directory), if any."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, Monitor) and env.results_writer is not None:
            return os.path.dirname(os.path.abspath(env.results_writer.file_handler.name))
        env = env.env
    return None


def _recreatable_spec(env: gym.Env) -> EnvSpec | None:
    """The spec ``gym.make`` rebuilds ``env`` from, below wrappers it cannot recreate (e.g. SB3's Monitor)."""
    while True:
        spec = env.spec
        if spec is not None and all(w.kwargs is not None for w in spec.additional_wrappers):
            return spec
        if not isinstance(env, gym.Wrapper):
            return spec
        env = env.env


class ADSZooWrapper(ADSRewardWrapper):
    """:class:`~ads_wrappers.ADSRewardWrapper` for a Zoo ``env_wrapper`` entry: demos given as a ``.npz`` path.

    :param env: the env the Zoo made (Monitor-wrapped: Monitor sees the env's own reward)
    :param demos: path of a :class:`~ads_wrappers.demos.DemoSet` ``.npz`` (relative to the working
        directory), or a DemoSet
    :param metric: cost metric, ``"auto"`` (euclidean on state vectors), ``"euclidean"`` or ``"cosine"``
    :param reward: reward source (``"ot"``, ``"goal"``, ``"lis"``, ...)
    :param epsilon: Sinkhorn regularisation
    :param n_iters: Sinkhorn iterations
    :param on_unclaimed: ``"warn"``, ``"raise"`` or ``"ignore"`` (see ADSRewardWrapper)
    """

    def __init__(
        self,
        env: gym.Env,
        demos: str | os.PathLike[str] | DemoSet,
        metric: Metric | Literal["auto"] = "auto",
        reward: str = "ot",
        epsilon: float = 0.01,
        n_iters: int = 100,
        on_unclaimed: OnUnclaimed = "warn",
    ) -> None:
        if isinstance(demos, DemoSet):
            demo_set, rewarder_key = demos, None  # in-memory demos: no shared features
        else:
            demo_set, key = _load_demos(demos)
            rewarder_key = (key, metric, float(epsilon), int(n_iters))
        super().__init__(
            env,
            demo_set,
            metric=metric,
            epsilon=epsilon,
            n_iters=n_iters,
            reward=reward,
            on_unclaimed=on_unclaimed,
            rewarder=None if rewarder_key is None else _REWARDERS.get(rewarder_key),
        )
        if rewarder_key is not None:
            _REWARDERS.setdefault(rewarder_key, self.rewarder)
        #: the keyword arguments to build the same wrapper around another env (the ADS evaluation env)
        self.zoo_kwargs: dict[str, Any] = dict(
            demos=demos, metric=metric, reward=reward, epsilon=epsilon, n_iters=n_iters, on_unclaimed=on_unclaimed
        )
        #: the spec of the wrapped env (``gym.make(spec)`` rebuilds it with the Zoo's ``env_kwargs``)
        self.zoo_env_spec = _recreatable_spec(env)
        #: the Zoo's run directory (its Monitor file's directory), or None (e.g. Optuna trials)
        self.run_dir = _monitor_dir(env)
        _LIVE.add(self)


class ADSZooReplayBuffer(ADSReplayBuffer):
    """:class:`~sb3_integration.buffers.ADSReplayBuffer` that also carries ADS settings sampled by Optuna.

    :param ads_overrides: recognizer keywords (``alpha``, ``lam``) that :class:`ADSZooCallback` applies
        over its own; the Zoo's Optuna sampler puts them here (:func:`register_ads_tuning`), the one
        per-model channel from a sampled trial to a callback
    :param kwargs: those of :class:`~sb3_integration.buffers.ADSReplayBuffer`
    """

    def __init__(self, *args: Any, ads_overrides: dict[str, float] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.ads_overrides = dict(ads_overrides or {})


_EVAL_ENV_LATER = object()  # ADSCallback wants an eval env for the reference rule: built in _init_callback


class ADSZooCallback(ADSCallback):
    """:class:`~sb3_integration.callback.ADSCallback` from plain YAML values, with its own ADS evaluation env.

    With the reference rule (updated from deterministic evaluation episodes) it builds one
    ADS-wrapped evaluation env from the training env's spec (the Zoo's ``env_kwargs`` included) and
    the training wrapper's settings (observation normalisation synced from the Zoo's ``VecNormalize``).
    The paper rule needs none: it updates from training episodes. The Zoo's own ``EvalCallback`` is
    separate: it scores the env's own reward (Monitor sits inside the ADS wrapper); the callback marks
    every ADS wrapper of this process as consumed, so its eval env does not warn about unread payloads.

    :param rule: ``"reference"`` (authors' code, evaluation rollouts) or ``"paper"`` (training episodes)
    :param alpha: ADS's alpha (``gamma = alpha ** (1 / k)``)
    :param lam: ADS's lambda (the LIS acceptance ratio)
    :param eval_freq: steps between ADS evaluations (reference rule; measurements only with the paper rule)
    :param n_eval_episodes: deterministic episodes per ADS evaluation
    :param schedule: a schedule name of the method registry (``ads``, ``exp500k``, ``trunc-k``, ``gamma0.95``, ...:
        :mod:`sb3_integration.methods`) or a schedule spec dict (:mod:`ads_wrappers.schedules`); default ADS's gamma
    :param fixed_gamma: a constant discount instead (the OT baseline); k is still tracked
    :param frames_per_step: env frames per agent step (action repeat), for schedules in frames
    :param success_key: info key of the env's success flag
    :param save_path: directory for ``ads_summary.json`` (default: the Zoo's run directory)
    :param verbose: 1 prints every change of k
    :param recognizer_kwargs: other keywords of :class:`~ads_wrappers.progress.ProgressRecognizer`
    """

    def __init__(
        self,
        rule: str = "reference",
        alpha: float = 0.2,
        lam: float = 0.9,
        eval_freq: int = 10_000,
        n_eval_episodes: int = 10,
        schedule: str | dict[str, Any] | None = None,
        fixed_gamma: float | None = None,
        frames_per_step: int = 1,
        success_key: str = "success",
        save_path: str | None = None,
        verbose: int = 0,
        **recognizer_kwargs: Any,
    ) -> None:
        recognizer_kwargs.update(rule=str(rule), alpha=float(alpha), lam=float(lam))
        super().__init__(
            eval_env=_EVAL_ENV_LATER if rule == "reference" else None,  # type: ignore[arg-type]
            eval_freq=int(eval_freq),
            n_eval_episodes=int(n_eval_episodes),
            schedule=parse_method(f"ot-{schedule}").schedule if isinstance(schedule, str) else schedule,
            fixed_gamma=None if fixed_gamma is None else float(fixed_gamma),
            frames_per_step=int(frames_per_step),
            success_key=success_key,
            recognizer_kwargs=recognizer_kwargs,
            verbose=int(verbose),
        )
        self.evaluation.env = None
        self._wants_eval_env = rule == "reference"
        self.save_path = save_path

    def _init_callback(self) -> None:
        super()._init_callback()
        overrides = getattr(self.model.replay_buffer, "ads_overrides", {})
        if overrides and self.recognizer is None:
            self.discount.recognizer_kwargs.update(overrides)
            if self.verbose >= 1:
                print(f"ADS: tuned settings {overrides}")
        if self._wants_eval_env and self.evaluation.env is None:
            self.evaluation.env = self._make_eval_env()
        for wrapper in list(_LIVE):  # e.g. the Zoo's EvalCallback env, which reads the env's own reward
            wrapper.register_consumer("ADSZooCallback (process)")

    def _make_eval_env(self) -> VecEnv:
        """One ADS-wrapped env like the training envs, behind the training VecEnv's wrappers it needs."""
        train = self.model.get_env()
        assert train is not None, "SB3 sets the model's env before the callback starts"
        spec = train.get_attr("zoo_env_spec", indices=0)[0]
        kwargs = train.get_attr("zoo_kwargs", indices=0)[0]
        if spec is None:
            raise ValueError("ADSZooCallback: the training env has no spec to rebuild an evaluation env from.")
        vec: VecEnv = DummyVecEnv([lambda: ADSZooWrapper(Monitor(gym.make(spec)), **kwargs)])
        for wrapper in reversed(_vec_wrappers(train)):
            if isinstance(wrapper, VecNormalize):
                vec = VecNormalize(vec, training=False, norm_obs=wrapper.norm_obs, norm_reward=False)
            elif isinstance(wrapper, VecTransposeImage):
                vec = VecTransposeImage(vec)
            else:
                raise ValueError(
                    f"ADSZooCallback(rule='reference') cannot mirror the training env's {type(wrapper).__name__} on "
                    "its evaluation env: use rule='paper' (updated from training episodes, no evaluation env)."
                )
        if self.model.seed is not None:
            vec.seed(int(self.model.seed) + 10_000)
        return vec

    def evaluate(self, final: bool = False) -> EvalResult:
        """ADS's evaluation (``ADSCallback.evaluate``) after syncing observation normalisation."""
        train = self.model.get_env()
        if train is not None and isinstance(self.evaluation.vec, VecNormalize):
            sync_envs_normalization(train, self.evaluation.vec)
        return super().evaluate(final)

    def _on_training_end(self) -> None:
        super()._on_training_end()
        train = self.model.get_env()
        directory = self.save_path or (_first(train.get_attr("run_dir", indices=0)) if train is not None else None)
        if directory is not None:
            path = Path(directory) / SUMMARY_FILE
            atomic_write_json(path, self.summary(), sort_keys=True)

    def summary(self) -> dict[str, Any]:
        """k, gamma, counters, last evaluation and what the replay buffer holds (``ads_summary.json``)."""
        buf = self._buffer
        ready = buf.rewards[buf.ready]
        discount, evaluation = self.discount, self.evaluation
        return {
            "k": discount.k,
            "gamma": discount.gamma,
            "demo_horizon": discount.demo_horizon,
            "recognizer_kwargs": discount.recognizer_kwargs,
            "update_mode": self.update_mode,
            "n_updates": discount.n_updates,
            "n_evals": evaluation.n_evals,
            "n_train_episodes": self.n_train_episodes,
            "last_eval": evaluation.last_eval,
            "num_timesteps": int(self.model.num_timesteps),
            "buffer": {
                "n_ready": int(buf.n_ready),
                "n_relabelled_episodes": int(buf.n_relabelled_episodes),
                "reward_scale": buf.reward_scale,
                "ready_reward_sum": float(ready.sum()),
                "ready_nonzero_rewards": int(np.count_nonzero(ready)),
                "gamma": float(buf.gamma),
            },
        }


def _first(values: Sequence[Any]) -> Any:
    return values[0] if values else None


def _vec_wrappers(env: VecEnv) -> list[VecEnvWrapper]:
    """The VecEnv wrappers of ``env``, outermost first."""
    wrappers = []
    while isinstance(env, VecEnvWrapper):
        wrappers.append(env)
        env = env.venv
    return wrappers


# ---------------------------------------------------------------------- Optuna through the Zoo
def _with_ads_knobs(sampler: Callable[..., dict[str, Any]]) -> Callable[..., dict[str, Any]]:
    def sample(trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
        params = sampler(trial, n_actions, n_envs, additional_args)
        overrides = {key: trial.suggest_float(name, lo, hi, log=log) for name, (key, lo, hi, log) in ADS_KNOBS.items()}
        buffer_kwargs = dict(params.get("replay_buffer_kwargs") or additional_args.get("her_kwargs") or {})
        buffer_kwargs["ads_overrides"] = overrides
        params["replay_buffer_kwargs"] = buffer_kwargs
        return params

    sample.ads_knobs = True  # type: ignore[attr-defined]
    return sample


def _without_ads_knobs(converter: Callable[[dict[str, Any]], dict[str, Any]]) -> Callable[..., dict[str, Any]]:
    def convert(params: dict[str, Any]) -> dict[str, Any]:
        params = dict(params)
        overrides = {ADS_KNOBS[n][0]: params.pop(n) for n in list(params) if n in ADS_KNOBS}
        converted = converter(params)
        if overrides:
            converted["replay_buffer_kwargs"] = {"ads_overrides": overrides}
        return converted

    convert.ads_knobs = True  # type: ignore[attr-defined]
    return convert


def register_ads_tuning(algos: Sequence[str] = ("td3", "sac", "tqc", "ddpg")) -> None:
    """Add ADS's ``alpha`` and ``lam`` (:data:`ADS_KNOBS`) to the Zoo's Optuna samplers of ``algos``.

    Each trial's values travel in ``replay_buffer_kwargs["ads_overrides"]`` (the YAML's other buffer
    keywords kept) to :class:`ADSZooReplayBuffer`, where :class:`ADSZooCallback` reads them. The
    converter (``--trial-id`` / best trial) maps them back the same way. Idempotent.
    """
    try:
        from rl_zoo3 import hyperparams_opt
    except ImportError as err:
        raise ImportError('Tuning through the RL Zoo needs the "zoo" extra: pip install "ads-imitation[zoo]".') from err

    for algo in algos:
        sampler = hyperparams_opt.HYPERPARAMS_SAMPLER[algo]
        if not getattr(sampler, "ads_knobs", False):
            hyperparams_opt.HYPERPARAMS_SAMPLER[algo] = _with_ads_knobs(sampler)
        converter = hyperparams_opt.HYPERPARAMS_CONVERTER[algo]
        if not getattr(converter, "ads_knobs", False):
            hyperparams_opt.HYPERPARAMS_CONVERTER[algo] = _without_ads_knobs(converter)


# ---------------------------------------------------------------------- env ids for the Zoo
def register_envs() -> None:
    """Register ``ADS/MetaWorld-v0`` and ``ADS/PointMass-v0`` (idempotent; Meta-World imported on make)."""
    if "ADS/MetaWorld-v0" not in gym.registry:
        gym.register("ADS/MetaWorld-v0", entry_point="ads_wrappers.envs.metaworld:make_metaworld_env")
    if "ADS/PointMass-v0" not in gym.registry:
        gym.register("ADS/PointMass-v0", entry_point="ads_wrappers.envs.pointmass:PointMass")


register_envs()
