"""Stop a run that diverged, before a NaN policy is evaluated or saved as if it were a result.

A learner whose weights went non-finite (a learning rate too large, an exploding critic) still
acts: its actions are NaN, MuJoCo clamps them with a warning, and an evaluation can even report
success. :class:`DivergenceGuard` makes that loud: it raises :class:`DivergedError` at the first
step whose actions are not finite, at the first rollout whose logged ``train/*`` losses are not
finite, and when the policy's parameters are not finite at a check (every ``check_freq`` steps,
and when training ends). Place it *first* in a ``CallbackList`` so that it runs before an
evaluation or a checkpoint of the same step.

Example::

    >>> import numpy as np
    >>> guard = DivergenceGuard(check_freq=1000)
    >>> guard.check_freq
    1000
    >>> first_non_finite({"actor.w": np.array([1.0, np.nan])})
    'actor.w'
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["DivergedError", "DivergenceGuard", "first_non_finite"]


class DivergedError(RuntimeError):
    """Training diverged: non-finite actions, losses or weights."""


def first_non_finite(named: Mapping[str, Any] | Iterable[tuple[str, Any]]) -> str | None:
    """The name of the first tensor / array / number that holds a NaN or an infinity, else ``None``."""
    items = named.items() if isinstance(named, Mapping) else named
    for name, value in items:
        if isinstance(value, th.Tensor):
            if not bool(th.isfinite(value).all()):
                return name
        elif not np.all(np.isfinite(np.asarray(value, dtype=np.float64))):
            return name
    return None


class DivergenceGuard(BaseCallback):
    """Raise :class:`DivergedError` when the learner's actions, losses or parameters stop being finite.

    :param check_freq: check the parameters every this many calls of ``on_step`` (actions are
        checked at every step, losses at every rollout end, parameters also when training ends)
    """

    def __init__(self, check_freq: int = 1000, verbose: int = 0) -> None:
        super().__init__(verbose=verbose)
        if int(check_freq) < 1:
            raise ValueError(f"check_freq must be >= 1, got {check_freq}")
        self.check_freq = int(check_freq)

    def _fail(self, what: str) -> None:
        raise DivergedError(
            f"training diverged at step {self.model.num_timesteps}: {what} is not finite (NaN or inf). "
            "Nothing from this point is a result: lower the learning rate (--lr), check the rewards and "
            "observations for NaN or huge values, and start the run again."
        )

    def _check_parameters(self) -> None:
        name = first_non_finite(self.model.policy.named_parameters())
        if name is not None:
            self._fail(f"the policy's parameter {name}")

    def _on_step(self) -> bool:
        actions = self.locals.get("actions")
        if actions is not None and not np.all(np.isfinite(actions)):
            self._fail("the action the policy chose")
        if self.n_calls % self.check_freq == 0:
            self._check_parameters()
        return True

    def _on_rollout_end(self) -> None:
        losses = {k: v for k, v in self.model.logger.name_to_value.items() if k.startswith("train/")}
        name = first_non_finite(losses)
        if name is not None:
            self._fail(f"the logged {name}")

    def _on_training_end(self) -> None:
        self._check_parameters()
