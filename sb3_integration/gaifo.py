"""GAIfO (Torabi, Warnell, Stone 2018) as a learner-side reward: a discriminator on single observations.

As the authors' code does it (docs/paper_vs_reference.md; paper Sec. 5.1 and App. A.2, GAIfO+ADS
App. C.1):

* the discriminator ``D`` sees **single observations** (the paper: "we replace the input of the
  discriminator with the observation o_i, as it has already stacked 3 consecutive RGB images"),
  never actions, through the *learner's* features, without training them:

  - DrQ pixel learners (:mod:`sb3_integration.drq`, a :class:`~sb3_integration.drq.DrQCritic`):
    ``critic.trunk(critic.encode(obs))``, the critic's encoder + trunk features (``Linear ->
    LayerNorm -> Tanh``), computed under ``no_grad`` (the discriminator never updates them);
  - every other policy (e.g. SB3's ``MlpPolicy`` on state observations): the **raw observation**
    flattened to a float vector (SB3's MLP policies have no shared trunk to borrow);

* one discriminator step = an expert batch of ``batch_size`` (256) random demo frames against as
  many agent observations drawn uniformly from the replay buffer's *ready* slots, binary
  cross-entropy (expert 1, agent 0) plus a gradient penalty of weight 10 on random interpolates
  between expert and agent features (WGAN-GP style, on the discriminator's input);
* :class:`~sb3_integration.callback.ADSCallback` (``learner_reward=``) runs **one discriminator
  step per learner gradient step**, at the end of each rollout, before the learner's steps;
* the reward of a frame is ``log D - log(1 - D)``, i.e. the discriminator's logit, computed for a
  whole episode when it ends (the replay buffer's reward override,
  :meth:`~sb3_integration.buffers.ADSReplayBuffer.set_reward_override`), like the OT rewards. The
  buffer's reward scale must be fixed to 1 for GAIfO (the registry does it): an auto scale fitted to
  the first episode's near-zero logits would blow up every later reward.

The discriminator is an MLP with two hidden ReLU layers (the authors' ROT-based ``Discriminator(in_dim,
hid_dim)``); by default 1024 wide, Table 1's hidden dimension, trained with Adam at 1e-4, Table 1's
learning rate (the one every network of the DrQ-v2 learner uses). ``examples.train`` uses the learner's
MLP width instead (256 on the CPU preset).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_integration.drq import DrQCritic

__all__ = ["Discriminator", "GAIfOReward", "gaifo_reward", "gradient_penalty"]


class Discriminator(nn.Module):
    """MLP ``in_dim -> hidden... -> 1`` with ReLU; outputs the logit of "this observation is the expert's".

    :param in_dim: size of the feature vector
    :param hidden: hidden layer sizes (default two of 1024, Table 1's hidden dimension)
    """

    def __init__(self, in_dim: int, hidden: Sequence[int] = (1024, 1024)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        last = int(in_dim)
        for size in hidden:
            layers += [nn.Linear(last, int(size)), nn.ReLU()]
            last = int(size)
        layers.append(nn.Linear(last, 1))
        self.net = nn.Sequential(*layers)
        self.in_dim, self.hidden = int(in_dim), tuple(int(h) for h in hidden)

    def forward(self, features: th.Tensor) -> th.Tensor:
        """Logits ``(B,)`` of ``features (B, in_dim)``."""
        return self.net(features).squeeze(-1)


def gradient_penalty(
    discriminator: nn.Module,
    expert: th.Tensor,
    agent: th.Tensor,
    weight: float = 10.0,
    alpha: th.Tensor | None = None,
) -> th.Tensor:
    """``weight * mean_i (||grad_x D(x_i)||_2 - 1)^2`` at ``x_i = a_i expert_i + (1 - a_i) agent_i`` (WGAN-GP).

    :param discriminator: maps ``(B, d)`` features to ``(B,)`` logits
    :param expert: ``(B, d)`` expert features
    :param agent: ``(B, d)`` agent features
    :param weight: penalty weight (10 in the reference)
    :param alpha: ``(B,)`` interpolation weights; ``None`` draws them uniformly in ``[0, 1)``
    :return: scalar penalty, differentiable with respect to the discriminator's parameters
    """
    if alpha is None:
        alpha = th.rand(expert.shape[0], device=expert.device, dtype=expert.dtype)
    alpha = alpha.reshape(-1, *([1] * (expert.dim() - 1)))
    mix = (alpha * expert.detach() + (1 - alpha) * agent.detach()).requires_grad_(True)
    out = discriminator(mix)
    (grad,) = th.autograd.grad(out.sum(), mix, create_graph=True)  # per-sample grads: D acts row-wise
    return weight * ((grad.flatten(1).norm(2, dim=1) - 1) ** 2).mean()


class GAIfOReward:
    """Learner-side GAIfO rewards: a discriminator trained against the replay buffer, logits as rewards.

    Features (see the module docstring): DrQ learners -> the critic's encoder + trunk output under
    ``no_grad``; any other policy (SB3's ``MlpPolicy`` on state observations) -> the raw state vector,
    flattened, as float32.

    :param expert_observations: the demos' agent observations, a sequence of ``(T_i + 1, *obs_shape)``
        arrays (or one ``(M, *obs_shape)`` array of frames); also settable in :meth:`attach`
    :param hidden: the discriminator's hidden sizes
    :param learning_rate: Adam learning rate (1e-4, Table 1)
    :param batch_size: expert frames (and as many agent observations) per discriminator step (256)
    :param gp_weight: gradient-penalty weight (10)
    :param reward_batch: frames per forward pass when computing an episode's rewards
    """

    def __init__(
        self,
        expert_observations: Sequence[np.ndarray] | np.ndarray | None = None,
        *,
        hidden: Sequence[int] = (1024, 1024),
        learning_rate: float = 1e-4,
        batch_size: int = 256,
        gp_weight: float = 10.0,
        reward_batch: int = 1024,
    ) -> None:
        if int(batch_size) < 1 or not learning_rate > 0 or gp_weight < 0:
            raise ValueError(
                f"need batch_size >= 1, learning_rate > 0, gp_weight >= 0 ({batch_size}, {learning_rate}, {gp_weight})"
            )
        self.hidden = tuple(int(h) for h in hidden)
        self.learning_rate, self.batch_size = float(learning_rate), int(batch_size)
        self.gp_weight, self.reward_batch = float(gp_weight), int(reward_batch)
        self.expert: np.ndarray | None = None
        if expert_observations is not None:
            self.set_expert_observations(expert_observations)
        self.model: Any = None
        self.discriminator: Discriminator | None = None
        self.optimizer: th.optim.Optimizer | None = None
        self.n_steps = 0  # discriminator steps taken
        self.last_loss: dict[str, float] = {}
        self._pending_state: dict[str, Any] | None = None

    # ------------------------------------------------------------------ setup
    def set_expert_observations(self, expert_observations: Sequence[np.ndarray] | np.ndarray) -> None:
        """The demo frames (every frame of every demo, reset frames included) the discriminator calls expert."""
        if isinstance(expert_observations, np.ndarray):
            frames = expert_observations
        else:
            frames = np.concatenate([np.asarray(d) for d in expert_observations], axis=0)
        if frames.shape[0] < 1:
            raise ValueError("GAIfOReward needs at least one expert frame")
        self.expert = np.ascontiguousarray(frames)

    @property
    def uses_critic_features(self) -> bool:
        """Whether the features are a DrQ critic's encoder + trunk output (else the raw observation)."""
        return self.model is not None and isinstance(getattr(self.model.policy, "critic", None), DrQCritic)

    def attach(self, model: Any, expert_observations: Sequence[np.ndarray] | np.ndarray | None = None) -> None:
        """Bind to ``model`` (its policy gives the features, its replay buffer the agent batches); builds
        the discriminator and its optimiser on ``model.device`` (then loads a state given before)."""
        if expert_observations is not None:
            self.set_expert_observations(expert_observations)
        if self.expert is None:
            raise ValueError("GAIfOReward.attach: no expert observations (pass the demos' agent observations)")
        shape = tuple(model.observation_space.shape)
        if tuple(self.expert.shape[1:]) != shape:
            raise ValueError(f"expert frames have shape {self.expert.shape[1:]}, the model's observations {shape}")
        self.model = model
        in_dim = int(self.features(self.expert[:1]).shape[1])
        if self.discriminator is None or self.discriminator.in_dim != in_dim:
            self.discriminator = Discriminator(in_dim, self.hidden).to(model.device)
            self.optimizer = th.optim.Adam(self.discriminator.parameters(), lr=self.learning_rate)
        if self._pending_state is not None:
            state, self._pending_state = self._pending_state, None
            self.load_state_dict(state)

    # ------------------------------------------------------------------ features and rewards
    def features(self, observations: np.ndarray | th.Tensor) -> th.Tensor:
        """float32 ``(B, d)`` features of ``observations (B, *obs_shape)``, with no gradient to the learner."""
        if self.model is None:
            raise RuntimeError("GAIfOReward: call attach(model) first")
        obs = th.as_tensor(
            np.asarray(observations) if not isinstance(observations, th.Tensor) else observations,
            device=self.model.device,
        )
        with th.no_grad():
            critic = getattr(self.model.policy, "critic", None)
            if isinstance(critic, DrQCritic):
                feats = critic.trunk(critic.encode(obs))
            else:
                feats = obs.reshape(obs.shape[0], -1)
        return feats.float().detach()

    def rewards(self, next_observations: np.ndarray) -> np.ndarray:
        """float32 ``(T,)`` rewards ``log D - log(1 - D)`` (the logits) of ``next_observations (T, *obs_shape)``."""
        if self.discriminator is None:
            raise RuntimeError("GAIfOReward: call attach(model) first")
        obs = np.asarray(next_observations)
        out = []
        with th.no_grad():
            for start in range(0, obs.shape[0], self.reward_batch):
                out.append(self.discriminator(self.features(obs[start : start + self.reward_batch])).cpu())
        if not out:
            return np.zeros(0, dtype=np.float32)
        return th.cat(out).numpy().astype(np.float32)

    # ------------------------------------------------------------------ training
    def _agent_observations(self, n: int) -> np.ndarray:
        buffer = self.model.replay_buffer
        slots, envs = buffer.sample_ready_indices(n)
        return buffer.get_observations(slots, envs, next_obs=True)  # the frames that the rewards score

    def train_step(self, expert_obs: np.ndarray, agent_obs: np.ndarray) -> dict[str, float]:
        """One Adam step on BCE(expert -> 1, agent -> 0) + gradient penalty, on these observations."""
        discriminator, optimizer = self.discriminator, self.optimizer
        if discriminator is None or optimizer is None:
            raise RuntimeError("GAIfOReward: call attach(model) first")
        expert, agent = self.features(expert_obs), self.features(agent_obs)
        d_expert, d_agent = discriminator(expert), discriminator(agent)
        bce = F.binary_cross_entropy_with_logits(d_expert, th.ones_like(d_expert)) + F.binary_cross_entropy_with_logits(
            d_agent, th.zeros_like(d_agent)
        )
        penalty = gradient_penalty(discriminator, expert, agent, self.gp_weight)
        loss = bce + penalty
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        self.n_steps += 1
        self.last_loss = {"bce": bce.item(), "gradient_penalty": penalty.item()}
        return dict(self.last_loss)

    def train_steps(self, n: int) -> int:
        """``n`` discriminator steps (expert batch vs as many ready agent observations); returns the steps taken
        (0 while the replay buffer holds no ready transition)."""
        if self.discriminator is None or self.expert is None:
            raise RuntimeError("GAIfOReward: call attach(model) first")
        if n <= 0 or self.model.replay_buffer.n_ready == 0:
            return 0
        for _ in range(int(n)):
            expert = self.expert[np.random.randint(0, self.expert.shape[0], size=self.batch_size)]
            self.train_step(expert, self._agent_observations(self.batch_size))
        return int(n)

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        """Discriminator and optimiser state, step counter and settings (``None`` weights before attach)."""
        if self.discriminator is None and self._pending_state is not None:
            return self._pending_state
        return {
            "discriminator": None if self.discriminator is None else self.discriminator.state_dict(),
            "optimizer": None if self.optimizer is None else self.optimizer.state_dict(),
            "n_steps": self.n_steps,
            "hidden": list(self.hidden),
            "learning_rate": self.learning_rate,
            "batch_size": self.batch_size,
            "gp_weight": self.gp_weight,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (kept until :meth:`attach` when the discriminator is not built yet)."""
        if self.discriminator is None:
            self._pending_state = state
            return
        if state.get("discriminator") is not None:
            self.discriminator.load_state_dict(state["discriminator"])
        if state.get("optimizer") is not None and self.optimizer is not None:
            self.optimizer.load_state_dict(state["optimizer"])
        self.n_steps = int(state.get("n_steps", 0))

    def __repr__(self) -> str:
        return (
            f"GAIfOReward(hidden={self.hidden}, learning_rate={self.learning_rate}, batch_size={self.batch_size}, "
            f"gp_weight={self.gp_weight})"
        )


def gaifo_reward(expert_observations: Sequence[np.ndarray], hidden: Sequence[int] | None = None) -> GAIfOReward:
    """The method registry's GAIfO factory: a :class:`GAIfOReward` on the demos' agent observations, its
    discriminator as wide as the learner's MLP (``hidden``; Table 1's 1024 when ``None``)."""
    if hidden:
        return GAIfOReward(list(expert_observations), hidden=tuple(hidden))
    return GAIfOReward(list(expert_observations))
