"""The learner's gradient steps around a rollout: a gate while nothing is relabelled, and a learner-side reward.

* :class:`GradientStepGate` sets ``model.gradient_steps = 0`` for one rollout when the replay buffer holds no
  relabelled transition yet (no episode has ended), so ``learning_starts`` may be shorter than the first
  episode; the user's value comes back at the next rollout start.
* :func:`planned_gradient_steps` is SB3's rule in ``OffPolicyAlgorithm.learn``: the gradient steps taken
  after the rollout that just ended.
* :class:`LearnerRewardHost` hosts a reward the learner computes itself (e.g.
  :class:`~sb3_integration.gaifo.GAIfOReward`): attached to the model and installed as the replay
  buffer's reward override, it takes as many training steps as the learner is about to take.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Protocol

import numpy as np

__all__ = ["GradientStepGate", "LearnerReward", "LearnerRewardHost", "planned_gradient_steps"]


def planned_gradient_steps(model: Any, rollout_steps: int) -> int:
    """The gradient steps SB3 takes after the rollout that just ended (``rollout_steps`` env steps)."""
    if model.gradient_steps == 0 or not (0 < model.num_timesteps and model.num_timesteps > model.learning_starts):
        return 0
    return int(model.gradient_steps) if model.gradient_steps >= 0 else int(rollout_steps)


class GradientStepGate:
    """``model.gradient_steps = 0`` for a rollout that ends with nothing relabelled in the replay buffer."""

    def __init__(self) -> None:
        self.saved: int | None = None  # the user's model.gradient_steps while gated

    @property
    def gated(self) -> bool:
        return self.saved is not None

    def open(self, model: Any) -> None:
        """At a rollout start: give the model its own ``gradient_steps`` back."""
        if self.saved is not None:
            model.gradient_steps = self.saved
            self.saved = None

    def close_if_empty(self, model: Any) -> None:
        """At a rollout end: gate the coming gradient steps if no transition is ready."""
        if model.replay_buffer.n_ready == 0 and self.saved is None:
            self.saved = model.gradient_steps
            model.gradient_steps = 0

    @contextmanager
    def ungated(self, model: Any) -> Iterator[None]:
        """Within the block ``model.gradient_steps`` has the user's value even while gated (to save it)."""
        saved = self.saved
        if saved is None:
            yield
            return
        model.gradient_steps = saved
        try:
            yield
        finally:
            model.gradient_steps = 0


class LearnerReward(Protocol):
    """What :class:`LearnerRewardHost` calls on a learner-side reward (:class:`~sb3_integration.gaifo.GAIfOReward`
    is one). An attribute ``model`` (the model it is attached to), when present, saves a second ``attach``."""

    def attach(self, model: Any) -> None: ...

    def rewards(self, next_observations: np.ndarray) -> np.ndarray: ...

    def train_steps(self, n: int) -> int: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class LearnerRewardHost:
    """A :class:`LearnerReward` bound to a model and trained alongside it.

    :param reward: the learner-side reward, or ``None`` (the buffer writes the wrapper's rewards)
    """

    def __init__(self, reward: LearnerReward | None = None) -> None:
        self.reward = reward
        self.pending_state: dict[str, Any] | None = None
        self.n_steps = 0  # reward.train_steps taken through this host

    def attach(self, model: Any) -> None:
        """Attach to ``model`` (once), restore a pending state, install the buffer's reward override."""
        if self.reward is None:
            if self.pending_state is not None:
                raise ValueError(
                    "ADSCallback: the saved run has a learner-side reward (e.g. GAIfO's discriminator) but this "
                    "callback has none: pass learner_reward=... (load_run: callback_kwargs=dict(learner_reward=...))."
                )
            return
        if getattr(self.reward, "model", None) is not model:
            self.reward.attach(model)
        if self.pending_state is not None:
            self.reward.load_state_dict(self.pending_state)
            self.pending_state = None
        model.replay_buffer.set_reward_override(self.reward.rewards)

    def train(self, n_gradient_steps: int) -> None:
        """As many reward training steps as the learner's coming gradient steps allow."""
        if self.reward is not None:
            self.n_steps += int(self.reward.train_steps(n_gradient_steps))

    def state_dict(self) -> dict[str, Any] | None:
        if self.pending_state is not None:
            return self.pending_state
        return None if self.reward is None else self.reward.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore now if attached, else when attached."""
        if self.reward is not None and getattr(self.reward, "model", None) is not None:
            self.reward.load_state_dict(state)
        else:
            self.pending_state = state
