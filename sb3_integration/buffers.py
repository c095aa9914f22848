"""Replay buffer that stores ADS episodes with placeholder rewards and relabels them at episode end.

:class:`ADSReplayBuffer` is an SB3 :class:`~stable_baselines3.common.buffers.NStepReplayBuffer`
(n-step returns, ``n_steps=1`` included) that understands the ``info["ads"]`` contract of
:class:`ads_wrappers.wrapper.ADSRewardWrapper` (see ``DESIGN.md``):

* while an episode runs, each of its transitions is stored with reward ``0`` and marked *pending*
  (separately for every env of a VecEnv);
* when :meth:`ADSReplayBuffer.add` receives the transition that ends an episode, it validates
  ``infos[e]["ads"]`` (:func:`ads_wrappers.contract.check_payload`; not again when the
  :class:`~sb3_integration.callback.ADSCallback` validated it one hook earlier and said so through
  :meth:`ADSReplayBuffer.payloads_checked`: a payload is validated once), scales its unscaled
  ``rewards`` (reward of transition t -> t+1) with the buffer's :class:`~ads_wrappers.scale.RewardScale`
  :attr:`~ADSReplayBuffer.scale` (the run's only holder of the reward scale: the first ended
  episode of any env fixes it) and writes them into the episode's slots (the transition being
  added included, across wrap-around), which become *ready*;
* :meth:`ADSReplayBuffer.sample` draws only ready slots;
* with a reward override (:meth:`ADSReplayBuffer.set_reward_override`, e.g. GAIfO's discriminator,
  :mod:`sb3_integration.gaifo`) an ended episode's rewards are ``fn(next_observations of its slots)``
  instead of the payload's ``rewards``; everything else is the same.

Why sampling ready slots is enough for n-step returns: the n-step window of a slot looks ahead at
later slots of the same env column and stops at the first ``done``/``timeout``.  A slot is ready
only once its whole episode has ended and been relabelled, so every later slot of that episode up
to its ``done`` is ready too (the buffer overwrites its oldest slots first, so the later part of an
episode always outlives the earlier part).  The window of a ready slot therefore never reaches a
pending reward nor crosses into another episode; :meth:`_get_samples` still checks that invariant
on every batch (a cheap ``batch x n`` gather).

Using it::

    model = TD3("MlpPolicy", vec_env, replay_buffer_class=ADSReplayBuffer,
                replay_buffer_kwargs=dict(n_steps=3))   # the SB3 way for custom buffers
    model.learn(total_timesteps, callback=ADSCallback(recognizer_kwargs=dict(rule="paper")))

``TD3(..., replay_buffer_class=ADSReplayBuffer, n_steps=3)`` also works when the
:class:`~sb3_integration.callback.ADSCallback` is used (SB3 warns that it ignores ``n_steps`` for
custom buffers; the callback copies ``model.n_steps`` into the buffer when the buffer was not given
``n_steps`` explicitly).  Without any of them the buffer uses 3-step returns, as in the paper.

Training before the first episode has ended: there is nothing to sample yet, and :meth:`sample`
raises :class:`NoReadyTransitionsError` (its message names the likely causes and fixes).
:class:`~sb3_integration.callback.ADSCallback` prevents that by skipping the gradient steps of any
rollout after which the buffer holds no ready transition, so ``learning_starts`` may be smaller than the first episode.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from ads_wrappers.contract import (
    INFO_KEY,
    MissingADSInfoError,
    check_payload,
    claim_key,
    claim_rewards,
    missing_ads_message,
)
from ads_wrappers.scale import RewardScale
from ads_wrappers.schedules import check_gamma

__all__ = [
    "ADS_DEFAULT_N_STEPS",
    "ADSReplayBuffer",
    "NoReadyTransitionsError",
    "PayloadOnRunningEpisodeError",
]

#: n-step return length of the paper (Table 1) and of SB3's NStepReplayBuffer default.
ADS_DEFAULT_N_STEPS = 3

# Below this fraction of ready slots, sample from the explicit list of ready slots; above it,
# rejection-sample uniformly over the filled part (both vectorised, both exactly uniform).
_DENSE_FRACTION = 0.5


class NoReadyTransitionsError(RuntimeError):
    """Raised by :meth:`ADSReplayBuffer.sample` before any episode has ended (nothing relabelled)."""


class PayloadOnRunningEpisodeError(ValueError):
    """``add()`` got the ``info["ads"]`` payload on a step whose ``done`` flag is False (e.g. ``done=terminated``)."""


class ADSReplayBuffer(NStepReplayBuffer):
    """N-step replay buffer whose rewards are written when each episode ends.

    :param buffer_size: max number of transitions (split across ``n_envs`` like SB3's buffers)
    :param observation_space: observation space (Box / Discrete / MultiDiscrete / MultiBinary;
        Dict spaces are not supported, as for SB3's n-step buffer)
    :param action_space: action space
    :param device: torch device of the sampled batches
    :param n_envs: number of parallel envs
    :param optimize_memory_usage: not supported (raises, as SB3's n-step buffer)
    :param handle_timeout_termination: bootstrap through time-limit truncations (SB3 semantics)
    :param n_steps: n-step return length; ``None`` -> :data:`ADS_DEFAULT_N_STEPS` (3), which
        :class:`~sb3_integration.callback.ADSCallback` replaces by ``model.n_steps`` when that is > 1
    :param gamma: discount used for n-step returns and for the bootstrap discount returned in
        ``samples.discounts`` (``gamma ** steps``); ADSCallback keeps it equal to ``model.gamma``
    :param reward_scale: a fixed scale for the unscaled ``info["ads"]["rewards"]``, or a
        :class:`~ads_wrappers.scale.RewardScale`; ``None`` -> ``RewardScale(reward_scale_target)``,
        fixed by the first ended episode (of any env) and then shared by all envs
    :param reward_scale_target: summed scaled reward magnitude of the first episode (auto scale)
    :param info_key: key of the relabelling payload in the final ``info`` of an episode
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_steps: int | None = None,
        gamma: float = 0.99,
        reward_scale: float | RewardScale | None = None,
        reward_scale_target: float = 10.0,
        info_key: str = INFO_KEY,
    ):
        if isinstance(observation_space, spaces.Dict):
            raise NotImplementedError(
                "ADSReplayBuffer does not support Dict observation spaces (SB3's n-step buffer does not "
                "either); flatten the observation, e.g. with gymnasium.wrappers.FlattenObservation."
            )
        self.n_steps_explicit = n_steps is not None
        n = ADS_DEFAULT_N_STEPS if n_steps is None else int(n_steps)
        if n < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        check_gamma(gamma)
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
            n_steps=n,
            gamma=float(gamma),
        )
        self.info_key = info_key
        #: the run's reward scale (its only holder): fitted by the first ended episode unless fixed
        self.scale = (
            reward_scale if isinstance(reward_scale, RewardScale) else RewardScale(reward_scale_target, reward_scale)
        )
        #: ``ready[slot, env]``: the slot holds a relabelled transition that may be sampled.
        self.ready = np.zeros((self.buffer_size, self.n_envs), dtype=bool)
        #: transitions of each env's running episode added so far (uncapped).
        self.episode_lengths = np.zeros(self.n_envs, dtype=np.int64)
        self.n_ready = 0
        self.n_relabelled_episodes = 0
        self.n_orphaned_transitions = 0
        self._reward_override: Callable[[np.ndarray], np.ndarray] | None = None
        self._checked_payloads: list[dict[str, Any]] = []  # validated by the caller for the next add()

    @property
    def gamma(self) -> float:
        """Discount of the n-step returns, read at sample time, in the open interval (0, 1)."""
        return self._gamma

    @gamma.setter
    def gamma(self, value: float) -> None:
        self._gamma = check_gamma(value, "ADSReplayBuffer.gamma")

    # ------------------------------------------------------------------ storage
    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        self.check_done_flags(done, infos)
        pos = self.pos
        row = self.ready[pos]
        if row.any():  # overwriting the oldest ready transitions
            self.n_ready -= int(row.sum())
            row[:] = False
        # Placeholder reward 0: the real reward is written when the episode ends.
        super().add(obs, next_obs, action, np.zeros(self.n_envs, dtype=np.float32), done, infos)
        self.episode_lengths += 1
        done = np.asarray(done).reshape(self.n_envs)
        checked, self._checked_payloads = getattr(self, "_checked_payloads", []), []
        if done.any():
            for e in np.flatnonzero(done):
                self._relabel_episode(int(e), pos, infos[e], checked)

    def payloads_checked(self, payloads: list[dict[str, Any]]) -> None:
        """The payloads of the next :meth:`add` that the caller has validated (``check_payload``), by identity:
        that ``add`` does not validate them again. :class:`~sb3_integration.callback.ADSCallback` calls it."""
        self._checked_payloads = list(payloads)

    def check_done_flags(self, done: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """Raise :class:`PayloadOnRunningEpisodeError` if an info carries the payload on a step not flagged done.

        The wrapper puts ``info["ads"]`` on the step that ends an episode, by termination *or* truncation;
        a ``done`` of ``terminated`` alone would drop every truncated episode's rewards without a word.
        """
        done = np.asarray(done).reshape(self.n_envs)
        if done.all():
            return
        for e in np.flatnonzero(~done):
            if infos[e] and self.info_key in infos[e]:
                raise PayloadOnRunningEpisodeError(
                    f"ADSReplayBuffer.add: env {e}'s info carries info[{self.info_key!r}] (its episode ended) but "
                    f"done[{e}] is False, so the episode's rewards would be dropped. Pass done = terminated or "
                    "truncated (what Stable-Baselines3's VecEnvs give; they also set info['TimeLimit.truncated'] "
                    "so that time limits are still bootstrapped)."
                )

    def _relabel_episode(self, e: int, last_pos: int, info: dict[str, Any] | None, checked: Sequence[Any] = ()) -> None:
        ads = info.get(self.info_key) if info else None
        if info is None or ads is None:
            raise MissingADSInfoError(missing_ads_message(e, self.info_key))
        raw = (ads if any(ads is p for p in checked) else check_payload(ads))["rewards"]
        override = getattr(self, "_reward_override", None)
        if override is None:
            self.scale.fit(raw)
        length = raw.shape[0]
        stored = int(min(self.episode_lengths[e], self.buffer_size))
        n_write = min(length, stored)
        # Slots of this env column written before the episode began (an episode abandoned by an env
        # reset, e.g. a new learn() call or a resumed run) stay pending forever: never sampled.
        self.n_orphaned_transitions += stored - n_write
        idx = (last_pos - n_write + 1 + np.arange(n_write)) % self.buffer_size
        if override is None:
            self.rewards[idx, e] = self.scale(raw[length - n_write :])
        else:  # learner-side rewards (e.g. GAIfO) of the frames each transition leads to
            frames = self.get_observations(idx, np.full(len(idx), e), next_obs=True)
            raw = np.asarray(override(frames), dtype=np.float32)
            if raw.shape != (n_write,):
                raise ValueError(f"the reward override returned shape {raw.shape} for {n_write} transitions")
            self.scale.fit(raw)
            self.rewards[idx, e] = self.scale(raw)
        self.n_ready += int(n_write - np.count_nonzero(self.ready[idx, e]))
        self.ready[idx, e] = True
        self.episode_lengths[e] = 0
        self.n_relabelled_episodes += 1
        claim_rewards(info.get(claim_key(self.info_key)), type(self).__name__)

    def set_reward_override(self, fn: Callable[[np.ndarray], np.ndarray] | None) -> None:
        """Compute each ended episode's rewards with ``fn`` instead of reading ``info["ads"]["rewards"]``.

        ``fn(next_observations (n, *obs_shape)) -> (n,)`` unscaled rewards of the episode's stored
        transitions (the frame each leads to, in order); they are scaled with :attr:`scale` and written
        into the slots exactly as the payload's rewards would be (the payload is still required and
        checked). ``None`` restores the payload's rewards. The override is not pickled with the buffer:
        set it again after loading (:class:`~sb3_integration.callback.ADSCallback` does, for its
        ``learner_reward``).
        """
        self._reward_override = fn

    def __getstate__(self) -> dict[str, Any]:
        """The buffer as data: its per-slot arrays cut to the filled slots (views, nothing copied), in their own
        dtypes; :meth:`__setstate__` restores the full capacity. A 1M-slot buffer after 6000 steps saves 6000."""
        state = self.__dict__.copy()
        state.pop("_reward_override", None)  # a learner-side object (holds the model): never pickled
        state.pop("_checked_payloads", None)  # the next add()'s hand-over only
        size = self.size()
        for name in self._slot_arrays:
            if isinstance(state.get(name), np.ndarray):
                state[name] = state[name][:size]
        return state

    def abandon_pending_episodes(self) -> None:
        """Forget the running episodes (their stored transitions stay unsampled until overwritten).

        Call it when the envs are reset without the episodes having ended (a resumed run);
        :func:`sb3_integration.persistence.load_run` does.  Not strictly required: an episode
        that ends relabels only its own last ``T`` slots anyway.
        """
        self.n_orphaned_transitions += int(np.minimum(self.episode_lengths, self.buffer_size).sum())
        self.episode_lengths[:] = 0

    #: per-slot arrays (leading axes ``(buffer_size, n_envs)``), re-laid out by :meth:`enlarge`
    _slot_arrays: tuple[str, ...] = (
        "observations",
        "next_observations",
        "actions",
        "rewards",
        "dones",
        "timeouts",
        "ready",
    )

    def enlarge(self, buffer_size: int) -> None:
        """More slots (``buffer_size // n_envs``, e.g. a resumed run given more frames); transitions kept in order.

        The stored transitions move to slots ``0 .. size - 1`` oldest first, the next ``add`` writes after them.

        :param buffer_size: new total capacity; a smaller one than the current changes nothing
        """
        slots = max(int(buffer_size) // self.n_envs, 1)
        size = self.size()
        if slots <= self.buffer_size:
            return
        order = (self.pos + np.arange(size)) % self.buffer_size if self.full else np.arange(size)
        for name in self._slot_arrays:
            old = getattr(self, name)
            new = np.zeros((slots, *old.shape[1:]), dtype=old.dtype)
            new[:size] = old[order]
            setattr(self, name, new)
        self.buffer_size, self.pos, self.full = slots, size, False

    @property
    def reward_scale(self) -> float | None:
        """The fitted or fixed scale (``None`` before the first episode); a view of :attr:`scale`."""
        return self.scale.value

    @reward_scale.setter
    def reward_scale(self, value: float) -> None:
        self.set_reward_scale(value, rescale_existing=False)

    def set_reward_scale(self, scale: float, rescale_existing: bool = True) -> None:
        """Fix the reward scale; already relabelled rewards are rescaled to match."""
        old, new = self.scale.value, RewardScale(self.scale.target, scale).value
        self.scale.value = new
        if rescale_existing and old is not None and new is not None and self.n_ready > 0:
            self.rewards[self.ready] *= np.float32(new / old)

    def __setstate__(self, state: dict[str, Any]) -> None:
        if "scale" not in state:  # a buffer pickled before RewardScale: a float (or None) reward_scale
            state["scale"] = RewardScale(10.0, state.pop("reward_scale", None))
        if "gamma" in state:  # a buffer pickled before gamma became a checked property
            state["_gamma"] = check_gamma(state.pop("gamma"), "ADSReplayBuffer.gamma")
        state = dict(state)
        n = int(state["buffer_size"])
        for name in self._slot_arrays:  # cut to the filled slots by __getstate__ (older pickles: full size)
            saved = state.get(name)
            if isinstance(saved, np.ndarray) and len(saved) < n:
                full = np.zeros((n, *saved.shape[1:]), dtype=saved.dtype)
                full[: len(saved)] = saved
                state[name] = full
        self.__dict__.update(state)
        self._reward_override = None  # never pickled (see set_reward_override)
        self._checked_payloads = []

    def reset(self) -> None:
        super().reset()
        self.ready[:] = False
        self.episode_lengths[:] = 0
        self.n_ready = 0

    # ------------------------------------------------------------------ statistics
    @property
    def n_pending(self) -> int:
        """Stored transitions that may not be sampled (running episodes and orphans)."""
        return self.size() * self.n_envs - self.n_ready

    def ready_mask(self) -> np.ndarray:
        """``(size, n_envs)`` bool view of the ready slots of the filled part of the buffer."""
        return self.ready[: self.size()]

    # ------------------------------------------------------------------ sampling
    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        slots, envs = self.sample_ready_indices(batch_size)
        return self._get_samples(slots, env=env, env_indices=envs)

    def sample_ready_indices(self, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
        """Uniformly sample ``batch_size`` (slot, env) pairs among the ready ones (with replacement)."""
        if self.n_ready <= 0:
            raise NoReadyTransitionsError(
                f"ADSReplayBuffer holds {self.size() * self.n_envs} transitions but none is relabelled yet, "
                "so nothing can be sampled. Likely causes: no episode has ended yet (learning_starts is "
                "shorter than an episode), or the env is not wrapped with ads_wrappers.ADSRewardWrapper "
                f"(then no episode ever carries info[{self.info_key!r}]). Fixes: wrap every env with "
                "ADSRewardWrapper(env, demos); train with callback=ADSCallback(...) (it skips gradient steps "
                "until an episode has ended) or set learning_starts to at least one episode length."
            )
        filled = self.size() * self.n_envs
        flat_ready = self.ready[: self.size()].reshape(-1)  # C-order view: flat = slot * n_envs + env
        if self.n_ready < _DENSE_FRACTION * filled:
            candidates = np.flatnonzero(flat_ready)
            flat = candidates[np.random.randint(0, candidates.size, size=batch_size)]
        else:
            frac = self.n_ready / filled
            chunks, have = [], 0
            while have < batch_size:
                draw = np.random.randint(0, filled, size=int((batch_size - have) / frac * 1.1) + 8)
                draw = draw[flat_ready[draw]]
                chunks.append(draw)
                have += draw.size
            flat = np.concatenate(chunks)[:batch_size]
        return flat // self.n_envs, flat % self.n_envs

    def _get_samples(
        self,
        batch_inds: np.ndarray,
        env: VecNormalize | None = None,
        env_indices: np.ndarray | None = None,
    ) -> ReplayBufferSamples:
        if env_indices is None:
            env_indices = np.random.randint(0, self.n_envs, size=batch_inds.shape)
        n = int(self.n_steps)
        gamma = float(self.gamma)
        steps = np.arange(n)
        window = (batch_inds[:, None] + steps[None, :]) % self.buffer_size  # [batch, n]
        cols = env_indices[:, None]
        ends = np.logical_or(self.dones[window, cols], self.timeouts[window, cols])
        # offset of the last transition used: the first episode end in the window, else n - 1
        last = np.where(ends.any(axis=1), ends.argmax(axis=1), n - 1)
        mask = steps[None, :] <= last[:, None]
        if not np.all(self.ready[window, cols] | ~mask):
            raise RuntimeError("ADSReplayBuffer invariant broken: an n-step window reaches a pending reward")

        rewards = self._normalize_reward(self.rewards[window, cols], env)
        powers = np.power(gamma, steps, dtype=np.float64)
        returns = (rewards * powers[None, :] * mask).sum(axis=1, keepdims=True).astype(np.float32)
        discounts = np.power(gamma, last + 1, dtype=np.float64)[:, None].astype(np.float32)

        last_slot = (batch_inds + last) % self.buffer_size
        obs, next_obs = self._gather_observations(batch_inds, last_slot, env_indices)
        next_obs = self._normalize_obs(next_obs, env)
        dones = self.dones[last_slot, env_indices] * (1.0 - self.timeouts[last_slot, env_indices])
        obs = self._normalize_obs(obs, env)
        return ReplayBufferSamples(
            observations=self.to_torch(obs),  # type: ignore[arg-type]
            actions=self.to_torch(self.actions[batch_inds, env_indices]),
            next_observations=self.to_torch(next_obs),  # type: ignore[arg-type]
            dones=self.to_torch(dones[:, None].astype(np.float32)),
            rewards=self.to_torch(returns),
            discounts=self.to_torch(discounts),
        )

    def get_observations(self, slots: np.ndarray, env_indices: np.ndarray, next_obs: bool = False) -> np.ndarray:
        """The stored ``obs`` (or ``next_obs``) of the given (slot, env) pairs.

        The one way to read stored observations outside sampling (storage subclasses such as
        ``ADSFrameReplayBuffer`` keep none in ``observations`` / ``next_observations``).
        """
        source = self.next_observations if next_obs else self.observations
        return source[np.asarray(slots), np.asarray(env_indices)]

    def _gather_observations(
        self, batch_inds: np.ndarray, last_slots: np.ndarray, env_indices: np.ndarray
    ) -> tuple[Any, Any]:
        """Storage hook: ``(obs of batch_inds, next_obs of last_slots)`` of the given env columns (arrays here,
        tensors in :class:`~sb3_integration.frame_buffer.ADSFrameReplayBuffer`)."""
        return self.observations[batch_inds, env_indices], self.next_observations[last_slots, env_indices]
