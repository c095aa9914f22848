"""What the DrQ TD3 and SAC algorithms share: augmentation of each batch, TD target, twin-Q loss."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch.nn import functional as F

from sb3_integration.drq.augment import RandomShift
from sb3_integration.drq.encoder import DrQEncoder
from sb3_integration.drq.networks import DrQCritic
from sb3_integration.drq.policies import DrQSACPolicy, DrQTD3Policy


def _discounts(replay_data: ReplayBufferSamples, gamma: float) -> th.Tensor | float:
    """The batch's per-sample discounts if it has them, else ``gamma``; never cached.

    n-step buffers return ``gamma ** steps`` per sample, computed at sampling time from the
    buffer's current gamma.
    """
    return replay_data.discounts if replay_data.discounts is not None else gamma


def _min_q(q_values: tuple[th.Tensor, ...]) -> th.Tensor:
    """Element-wise minimum over the Q heads, shape ``(N, 1)``."""
    return th.min(th.cat(q_values, dim=1), dim=1, keepdim=True)[0]


def _optimizer_step(optimizer: th.optim.Optimizer, loss: th.Tensor) -> float:
    """One gradient step on ``loss``; returns its value for logging."""
    value = loss.item()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return value


class _DrQAlgorithmMixin(OffPolicyAlgorithm):
    """What :class:`DrQTD3` and :class:`DrQSAC` share (put before SB3's algorithm class).

    The ``image_pad`` option and the :class:`RandomShift` module (not saved), the policy type
    check, and the pieces of the train step that do not depend on the algorithm: augmenting a
    batch, the TD target with the current discount, the twin-Q regression loss.

    ``reference_update=False`` (the default) runs the fast update: the random shift as an exact crop
    (:func:`~sb3_integration.drq.augment.crop_shift`), the encoders' convolutions in channels-last memory
    format (oneDNN's faster kernels on a CPU; the same sums in another order) and Adam's multi-tensor step
    (the same bits). ``True`` keeps the update as it was before (``grid_sample`` shift, contiguous
    convolutions, for-loop Adam unless asked otherwise) for equivalence checks and benchmarks;
    ``tests/test_drq.py`` checks that both learn the same parameters up to float rounding.
    """

    _drq_name: ClassVar[str]
    _drq_policy_class: ClassVar[type[DrQTD3Policy] | type[DrQSACPolicy]]
    critic: DrQCritic
    critic_target: DrQCritic

    def __init__(
        self,
        policy: str | type[DrQTD3Policy] | type[DrQSACPolicy],
        env: Any,
        *args: Any,
        image_pad: int = 4,
        reference_update: bool = False,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        # TD3 / SAC take _init_setup_model, OffPolicyAlgorithm does not.
        super().__init__(policy, env, *args, _init_setup_model=False, **kwargs)  # type: ignore[call-arg]
        self.image_pad = int(image_pad)
        self.reference_update = bool(reference_update)
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        """SB3's setup, a check that the policy is this algorithm's DrQ policy, the augmentation; for
        the fast update, the encoders' weights in channels-last memory format."""
        super()._setup_model()
        policy = self.policy
        if not isinstance(policy, self._drq_policy_class):
            raise TypeError(f"{self._drq_name} needs a {self._drq_policy_class.__name__}, got {type(policy).__name__}")
        fast = not getattr(self, "reference_update", False)
        self.augmentation = RandomShift(getattr(self, "image_pad", 4), exact=fast)
        if fast:  # in place: the optimiser keeps the same Parameter objects (only their strides change)
            for encoder in (self.critic.features_extractor, self.critic_target.features_extractor):
                if isinstance(encoder, DrQEncoder):
                    encoder.to_channels_last()

    def _prepare_optimizers(self, optimizers: list[th.optim.Optimizer]) -> None:
        """Fast update: Adam's (and SGD's) multi-tensor step where the user chose no implementation;
        the same arithmetic element by element, so the same bits. Set at every ``train`` call, so a
        model loaded from an older checkpoint (whose optimiser state says ``None``) gets it too."""
        if getattr(self, "reference_update", False):
            return
        for optimizer in optimizers:
            for group in optimizer.param_groups:
                if "foreach" in group and group["foreach"] is None and not group.get("fused"):
                    group["foreach"] = True

    def _excluded_save_params(self) -> list[str]:
        """The augmentation is rebuilt from ``image_pad`` on load, not saved."""
        return [*super()._excluded_save_params(), "augmentation"]

    def _sample_batch(self, batch_size: int) -> ReplayBufferSamples:
        """A replay batch, as SB3's train loops sample it."""
        assert self.replay_buffer is not None
        return self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)

    def _augment(self, obs: th.Tensor) -> th.Tensor:
        """A fresh random shift of a batch of observations (float); non-images pass through."""
        return self.augmentation(obs)

    def _augment_batch(self, replay_data: ReplayBufferSamples) -> tuple[th.Tensor, th.Tensor]:
        """Independent random shifts for obs and next_obs (DrQ-v2); uint8 -> float here."""
        return self._augment(replay_data.observations), self._augment(replay_data.next_observations)

    def _td_target(self, replay_data: ReplayBufferSamples, next_q_values: th.Tensor) -> th.Tensor:
        """``r + (1 - done) * discount * next_q``; reads the discount (``self.gamma``) now."""
        discounts = _discounts(replay_data, self.gamma)
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values

    def _critic_loss(self, features: th.Tensor, actions: th.Tensor, target_q_values: th.Tensor) -> th.Tensor:
        """``sum_i MSE(Q_i(features, actions), y)``: the gradient reaches the encoder through ``features``."""
        current_q_values = self.critic.forward_features(features, actions)
        loss = sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
        assert isinstance(loss, th.Tensor)
        return loss
