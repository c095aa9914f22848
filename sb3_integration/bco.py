"""BCO(alpha): behavioural cloning from observation (Torabi, Warnell & Stone, IJCAI 2018), as an SB3 algorithm.

The ADS paper's inverse-model baseline (Sec. 5.1 "Baselines", App. A.2). The authors' public ADS code
has none, so this follows the BCO paper:

1. **Pre-demonstration phase**: ``pre_demo_steps`` (I_pre) agent steps with uniformly random actions.
2. Then, at every update: fit the **inverse dynamics model** ``M(o, o') -> a`` on *all* the agent's
   own transitions ``(o, a, o')`` stored so far; **infer** the expert's missing action for every
   consecutive pair ``(o_t, o_{t+1})`` of the demos; **clone** a deterministic tanh-bounded policy
   ``pi(o_t) -> a_t`` on these pairs (mean-squared error, i.e. the maximum-likelihood fit of a
   fixed-variance Gaussian).
3. **BCO(alpha)**: run the current policy for ``alpha * I_pre`` steps, add them to the agent's
   data, and update again (step 2); repeat until the budget is spent. ``alpha = 0`` is plain BCO
   (one update after I_pre steps, then the policy is only run).

:class:`BCO` is an :class:`~stable_baselines3.common.off_policy_algorithm.OffPolicyAlgorithm`, so
everything else of the library works unchanged: ``collect_rollouts`` and its replay buffer (an
:class:`~sb3_integration.buffers.ADSReplayBuffer` in ``examples.train``) hold the agent's data,
:class:`~sb3_integration.callback.ADSCallback` evaluates and logs (its gamma is only logged: BCO
uses no rewards and no discount), ``save``/``load`` and ``examples.train``'s ``eval.csv`` and
checkpoints. Rewards are ignored: every stored slot of the buffer is used, relabelled or not.

Schedule, in ``num_timesteps`` (agent steps summed over the envs): update ``j = 0, 1, ...`` happens
when ``num_timesteps`` reaches ``I_pre + j * alpha_steps`` (``alpha_steps = round(alpha * I_pre)``);
rollouts are cut at these points (and at the end of the budget), so update ``j`` sees exactly
``I_pre + j * alpha_steps`` transitions (rounded up to whole VecEnv steps). The update runs in
``train()`` (called by SB3 after each rollout), or, when SB3 skipped that call (``ADSCallback``
sets ``gradient_steps = 0`` while no episode has ended, i.e. when I_pre is shorter than an
episode; or a run resumed from a checkpoint saved at an update point), at the start of the next
rollout. Until the first update the actions are random.

Hyperparameters (defaults) and their sources
============================  ===========  ===============================================================
keyword                       default      source
============================  ===========  ===============================================================
``pre_demo_steps`` (I_pre)    2000         our choice: the library's ``learning_starts`` (DrQ-v2's 4000
                                           seed frames / action repeat 2); the BCO paper leaves it to the
                                           domain
``alpha``                     0.5          our choice (BCO paper: alpha trades post-demonstration
                                           interaction against performance; the ADS paper does not say)
``inverse_epochs``            10           our choice (passes over all agent data per update)
``policy_epochs``             20           our choice (passes over all inferred demo pairs per update)
``learning_rate``             1e-4         ADS paper Table 1 (the learning rate of all its learners);
                                           Adam as there
``batch_size``                256          the library's CPU state preset
``net_arch``                  [256, 256]   policy MLP: the library's CPU state preset (ReLU)
``inverse_net_arch``          [256, 256]   inverse-model MLP: same
``exploration_noise``         0.0          BCO paper: the current policy is run as is; an optional
                                           Gaussian N(0, sigma) on the [-1, 1]-scaled actions
============================  ===========  ===============================================================

Images (``uint8`` ``(C, H, W)`` observations) go through a :class:`~sb3_integration.drq.DrQEncoder`
(DrQ-v2's encoder, as the paper's learners) with a linear + LayerNorm trunk to 50 features (DrQ-v2's
``feature_dim``); policy and inverse model have their own encoders. The inverse model sees
``[f(o), f(o'), f(o') - f(o)]``. Both networks are warm-started at every update (trained further,
not re-initialised), with their own Adam optimisers.

The demos (a :class:`~ads_wrappers.demos.DemoSet`'s ``observations``: per demo ``T + 1`` agent
observations) are given to the constructor (``demos=``) or :meth:`BCO.set_demos`; they are not
saved with the model: call :meth:`BCO.set_demos` after :meth:`BCO.load`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import PyTorchObs, RolloutReturn, Schedule, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from ads_wrappers.frames import frames_to_steps
from sb3_integration.buffers import ADSReplayBuffer
from sb3_integration.drq import DrQEncoder

__all__ = ["BCO", "BCOPolicy", "InverseDynamicsModel", "bco_preset"]

FEATURE_DIM = 50  # DrQ-v2's feature_dim


def _mlp(in_dim: int, out_dim: int, net_arch: Sequence[int], activation: type[nn.Module]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for size in net_arch:
        layers += [nn.Linear(in_dim, int(size)), activation()]
        in_dim = int(size)
    layers += [nn.Linear(in_dim, out_dim), nn.Tanh()]
    return nn.Sequential(*layers)


class _Features(nn.Module):
    """Vector observations: flattened floats; images: DrQEncoder + linear/LayerNorm/tanh trunk (DrQ-v2)."""

    def __init__(self, observation_space: spaces.Box, features_dim: int = FEATURE_DIM):
        super().__init__()
        self.image = (
            is_image_space(observation_space, check_channels=False, normalized_image=False)
            and len(observation_space.shape) == 3
        )
        if self.image:
            self.encoder = DrQEncoder(observation_space)
            self.trunk = nn.Sequential(
                nn.Linear(self.encoder.features_dim, features_dim), nn.LayerNorm(features_dim), nn.Tanh()
            )
            self.features_dim = features_dim
        else:
            self.features_dim = int(np.prod(observation_space.shape))

    def forward(self, obs: th.Tensor) -> th.Tensor:
        obs = obs.float()
        if self.image:
            return self.trunk(self.encoder(obs))
        return obs.flatten(1)


class InverseDynamicsModel(nn.Module):
    """``M(o, o') -> a`` in ``[-1, 1]`` (the scaled action): an MLP on ``[f(o), f(o'), f(o') - f(o)]``."""

    def __init__(
        self,
        observation_space: spaces.Box,
        action_dim: int,
        net_arch: Sequence[int] = (256, 256),
        activation_fn: type[nn.Module] = nn.ReLU,
    ):
        super().__init__()
        self.features = _Features(observation_space)
        self.net = _mlp(3 * self.features.features_dim, action_dim, net_arch, activation_fn)

    def forward(self, obs: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        f, f_next = self.features(obs), self.features(next_obs)
        return self.net(th.cat([f, f_next, f_next - f], dim=1))


class BCOPolicy(BasePolicy):
    """BCO's deterministic tanh-bounded policy ``pi(o) -> a`` plus its inverse dynamics model.

    :param net_arch: policy MLP hidden sizes
    :param inverse_net_arch: inverse-model MLP hidden sizes
    :param activation_fn: hidden activation of both
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: Sequence[int] | None = None,
        inverse_net_arch: Sequence[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        if not isinstance(action_space, spaces.Box):
            raise TypeError(f"BCO needs a continuous (Box) action space, got {action_space}")
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
            normalize_images=False,
        )
        self.net_arch = list(net_arch if net_arch is not None else [256, 256])
        self.inverse_net_arch = list(inverse_net_arch if inverse_net_arch is not None else [256, 256])
        self.activation_fn = activation_fn
        action_dim = int(np.prod(action_space.shape))
        self.actor_features = _Features(observation_space)
        self.actor = _mlp(self.actor_features.features_dim, action_dim, self.net_arch, activation_fn)
        self.inverse = InverseDynamicsModel(observation_space, action_dim, self.inverse_net_arch, activation_fn)
        lr = lr_schedule(1)
        actor_params = list(self.actor_features.parameters()) + list(self.actor.parameters())
        # every torch optimiser takes lr; type[Optimizer] (SB3's annotation) does not say so
        self.actor_optimizer = optimizer_class(actor_params, lr=lr, **self.optimizer_kwargs)  # type: ignore[call-arg]
        inverse_params = self.inverse.parameters()
        self.inverse_optimizer = optimizer_class(inverse_params, lr=lr, **self.optimizer_kwargs)  # type: ignore[call-arg]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            inverse_net_arch=self.inverse_net_arch,
            activation_fn=self.activation_fn,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        return data

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        """The scaled action in ``[-1, 1]`` (deterministic whatever ``deterministic`` says)."""
        return self.actor(self.actor_features(observation))

    def infer_actions(self, obs: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        """The inverse model's scaled actions for the pairs ``(obs[i], next_obs[i])``."""
        return self.inverse(obs, next_obs)


class BCO(OffPolicyAlgorithm):
    """BCO(alpha) (Torabi et al. 2018); see the module docstring for the algorithm and the defaults' sources.

    :param policy: :class:`BCOPolicy` (or ``"MlpPolicy"`` / ``"CnnPolicy"``, the same class)
    :param env: the training env (Box actions)
    :param demos: the expert's agent observations, one ``(T + 1, *obs_shape)`` array per demo (or
        :meth:`set_demos` later)
    :param pre_demo_steps: I_pre, random-action agent steps before the first update
    :param alpha: post-demonstration interaction per update, as a fraction of I_pre (0: plain BCO)
    :param inverse_epochs: passes over all the agent's transitions per update
    :param policy_epochs: passes over all the inferred demo pairs per update
    :param exploration_noise: std of optional Gaussian noise on the policy's scaled actions while it
        collects data (0: none, as the BCO paper)
    :param learning_rate: Adam learning rate of both networks
    :param batch_size: minibatch size of both fits
    :param buffer_size: transitions kept per env (the agent's data; default: all of a 1M-step run)
    """

    policy_aliases = {"MlpPolicy": BCOPolicy, "CnnPolicy": BCOPolicy}  # noqa: RUF012 (SB3's class attribute)
    policy: BCOPolicy

    def __init__(
        self,
        policy: str | type[BCOPolicy] = BCOPolicy,
        env: Any = None,
        demos: Sequence[np.ndarray] | None = None,
        pre_demo_steps: int = 2000,
        alpha: float = 0.5,
        inverse_epochs: int = 10,
        policy_epochs: int = 20,
        exploration_noise: float = 0.0,
        learning_rate: float | Schedule = 1e-4,
        batch_size: int = 256,
        buffer_size: int = 1_000_000,
        replay_buffer_class: type | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        device: th.device | str = "auto",
        seed: int | None = None,
        _init_setup_model: bool = True,
    ):
        if int(pre_demo_steps) < 1:
            raise ValueError(f"pre_demo_steps (I_pre) must be >= 1, got {pre_demo_steps}")
        if not alpha >= 0:
            raise ValueError(f"alpha must be >= 0, got {alpha}")
        if int(inverse_epochs) < 1 or int(policy_epochs) < 1:
            raise ValueError("inverse_epochs and policy_epochs must be >= 1")
        if not exploration_noise >= 0:
            raise ValueError(f"exploration_noise must be >= 0, got {exploration_noise}")
        self.pre_demo_steps = int(pre_demo_steps)
        self.alpha = float(alpha)
        self.alpha_steps = round(self.alpha * self.pre_demo_steps)
        self.inverse_epochs = int(inverse_epochs)
        self.policy_epochs = int(policy_epochs)
        self.exploration_noise = float(exploration_noise)
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size=buffer_size,
            learning_starts=0,  # the pre-demonstration phase is BCO's own (random until the first update)
            batch_size=batch_size,
            gamma=0.99,  # unused (no rewards); ADSCallback may overwrite it for its logs
            train_freq=(max(1, self.alpha_steps), "step"),  # informative: collect_rollouts cuts at update points
            gradient_steps=1,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            sde_support=False,
            supported_action_spaces=(spaces.Box,),
        )
        self.n_bco_updates = 0  # updates done
        self.last_update_sizes: dict[str, int] = {}
        self._demo_obs: np.ndarray | None = None
        self._demo_next_obs: np.ndarray | None = None
        if _init_setup_model:
            self._setup_model()
        if demos is not None:
            self.set_demos(demos)

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        super()._setup_model()
        if getattr(self.replay_buffer, "optimize_memory_usage", False):
            raise ValueError("BCO reads the buffer's next_observations: use optimize_memory_usage=False")
        if self.exploration_noise > 0 and self.action_noise is None:
            n = int(np.prod(self.action_space.shape or ()))
            self.action_noise = NormalActionNoise(np.zeros(n), self.exploration_noise * np.ones(n))

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_demo_obs", "_demo_next_obs"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.actor_optimizer", "policy.inverse_optimizer"], []

    def set_demos(self, demos: Sequence[np.ndarray]) -> None:
        """The expert's agent observations: one ``(T + 1, *obs_shape)`` array per demo (``T >= 1``)."""
        shape = tuple(self.observation_space.shape or ())
        firsts, nexts = [], []
        for i, demo in enumerate(demos):
            demo = np.asarray(demo)
            if demo.ndim != len(shape) + 1 or tuple(demo.shape[1:]) != shape or len(demo) < 2:
                raise ValueError(
                    f"demo {i} has shape {demo.shape}: expected (T + 1, {', '.join(map(str, shape))}) with T >= 1 "
                    "(the agent's observations, as a DemoSet's observations)"
                )
            firsts.append(demo[:-1])
            nexts.append(demo[1:])
        if not firsts:
            raise ValueError("BCO needs at least one demo")
        self._demo_obs = np.concatenate(firsts)
        self._demo_next_obs = np.concatenate(nexts)

    @property
    def n_demo_pairs(self) -> int:
        return 0 if self._demo_obs is None else len(self._demo_obs)

    # ------------------------------------------------------------------ schedule
    def next_update_step(self) -> int | None:
        """``num_timesteps`` at which the next update is due (``None``: plain BCO after its one update)."""
        if self.n_bco_updates > 0 and self.alpha_steps == 0:
            return None
        return self.pre_demo_steps + self.n_bco_updates * self.alpha_steps

    def _update_due(self) -> bool:
        step = self.next_update_step()
        return step is not None and self.num_timesteps >= step

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        # Random actions until the first update (the pre-demonstration phase), then the policy.
        warmup = self.num_timesteps + 1 if self.n_bco_updates == 0 else 0
        return super()._sample_action(warmup, action_noise, n_envs)

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: ActionNoise | None = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        if self._update_due():  # SB3 skipped train() (gated while no episode had ended) or a resumed run
            self._bco_update()
        target = int(self._total_timesteps)
        step = self.next_update_step()
        if step is not None:
            target = min(target, step)
        steps = max(1, math.ceil((target - self.num_timesteps) / env.num_envs))
        freq = TrainFreq(steps, TrainFrequencyUnit.STEP)
        return super().collect_rollouts(env, callback, freq, replay_buffer, action_noise, learning_starts, log_interval)

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """BCO's update when one is due (SB3 calls this after every rollout); else nothing."""
        if self._update_due():
            self._bco_update()

    # ------------------------------------------------------------------ the update
    def agent_transitions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All stored ``(obs, scaled action, next_obs)`` of the buffer, flattened over the env columns."""
        buf = self.replay_buffer
        assert buf is not None, "the replay buffer is built by _setup_model"
        n = buf.buffer_size if buf.full else buf.pos
        shape = tuple(self.observation_space.shape or ())

        def flat(x: np.ndarray) -> np.ndarray:
            return x[:n].reshape(-1, *x.shape[2:])

        obs, next_obs, actions = flat(buf.observations), flat(buf.next_observations), flat(buf.actions)
        return obs.reshape(-1, *shape), actions.reshape(len(obs), -1), next_obs.reshape(-1, *shape)

    def _fit(
        self, optimizer: th.optim.Optimizer, loss_fn: Callable[..., th.Tensor], arrays: list[np.ndarray], epochs: int
    ) -> float:
        n = len(arrays[0])
        last = float("nan")
        for _ in range(epochs):
            order = th.randperm(n).numpy()
            total, count = 0.0, 0
            for start in range(0, n, self.batch_size):
                idx = order[start : start + self.batch_size]
                batch = [th.as_tensor(a[idx], device=self.device) for a in arrays]
                loss = loss_fn(*batch)
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                total, count = total + float(loss.item()) * len(idx), count + len(idx)
            last = total / max(count, 1)
        return last

    @th.no_grad()
    def infer_demo_actions(self) -> np.ndarray:
        """The inverse model's scaled actions for every demo pair ``(o_t, o_{t+1})``."""
        if self._demo_obs is None or self._demo_next_obs is None:
            raise ValueError("BCO has no demos: pass demos= or call set_demos(demo_set.observations)")
        self.policy.set_training_mode(False)
        out = []
        for start in range(0, len(self._demo_obs), 1024):
            obs = th.as_tensor(self._demo_obs[start : start + 1024], device=self.device)
            nxt = th.as_tensor(self._demo_next_obs[start : start + 1024], device=self.device)
            out.append(self.policy.infer_actions(obs, nxt).cpu().numpy())
        return np.concatenate(out).astype(np.float32)

    def fit_inverse_model(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray, epochs: int) -> float:
        """Fit the inverse model on ``(obs, scaled actions, next_obs)`` (MSE); returns the last epoch's loss."""
        self.policy.set_training_mode(True)
        mse = nn.MSELoss()
        return self._fit(
            self.policy.inverse_optimizer,
            lambda o, a, o2: mse(self.policy.infer_actions(o, o2), a.float()),
            [obs, np.asarray(actions, dtype=np.float32), next_obs],
            epochs,
        )

    def fit_policy(self, obs: np.ndarray, actions: np.ndarray, epochs: int) -> float:
        """Behavioural cloning on ``(obs, scaled actions)`` (MSE); returns the last epoch's loss."""
        self.policy.set_training_mode(True)
        mse = nn.MSELoss()
        return self._fit(
            self.policy.actor_optimizer,
            lambda o, a: mse(self.policy._predict(o), a.float()),
            [obs, np.asarray(actions, dtype=np.float32)],
            epochs,
        )

    def _bco_update(self) -> None:
        """Fit the inverse model on all agent data, re-infer the demo actions, fit the policy."""
        if self._demo_obs is None:
            raise ValueError("BCO has no demos: pass demos= or call set_demos(demo_set.observations)")
        self._update_learning_rate([self.policy.actor_optimizer, self.policy.inverse_optimizer])
        obs, actions, next_obs = self.agent_transitions()
        inverse_loss = self.fit_inverse_model(obs, actions, next_obs, self.inverse_epochs)
        inferred = self.infer_demo_actions()
        policy_loss = self.fit_policy(self._demo_obs, inferred, self.policy_epochs)
        self.policy.set_training_mode(False)
        self.n_bco_updates += 1
        self._n_updates += 1
        self.last_update_sizes = {"agent_transitions": len(obs), "demo_pairs": len(inferred)}
        self.logger.record("train/n_updates", self._n_updates)
        self.logger.record("bco/inverse_loss", inverse_loss)
        self.logger.record("bco/policy_loss", policy_loss)
        self.logger.record("bco/agent_transitions", len(obs))
        self.logger.record("bco/demo_pairs", len(inferred))


def bco_preset(
    total_steps: int,
    action_repeat: int = 1,
    *,
    buffer_size: int | None = None,
    learning_starts: int | None = None,
    hidden: Sequence[int] | None = None,
    lr: float | None = None,
    batch_size: int | None = None,
) -> dict[str, Any]:
    """:class:`BCO`'s keyword arguments for a run of ``total_steps`` agent steps (sources: the module docstring).

    :param buffer_size: the agent data kept (default: all of it, ``total_steps``)
    :param learning_starts: I_pre in environment *frames* (default 4000, as the RL learners' seed frames)
    :param hidden: policy and inverse-model MLP sizes (default 256, 256)
    :param lr: Adam's learning rate (default 1e-4); ``batch_size`` default 256
    """
    frames = learning_starts if learning_starts is not None else 4000
    net_arch = list(hidden or [256, 256])
    return {
        "pre_demo_steps": max(1, frames_to_steps(frames, action_repeat)),
        "alpha": 0.5,
        "learning_rate": lr if lr is not None else 1e-4,
        "batch_size": batch_size if batch_size is not None else 256,
        "buffer_size": buffer_size if buffer_size is not None else total_steps,
        "policy_kwargs": {"net_arch": net_arch, "inverse_net_arch": net_arch},
        "replay_buffer_class": ADSReplayBuffer,
        "replay_buffer_kwargs": {"n_steps": 1},
    }
