"""Pixel replay buffer that stores every rendered frame once and rebuilds the frame stacks at sample time.

:class:`ADSFrameReplayBuffer` is an :class:`~sb3_integration.buffers.ADSReplayBuffer` (same placeholder
rewards, relabelling at episode end, ready-only sampling, n-step windows, live gamma) for observations
that are channels-first uint8 frame stacks ``(C * k, H, W)`` (oldest frame first), e.g. Meta-World's
``(9, 84, 84)``.  SB3's buffers store ``obs`` and ``next_obs`` whole (``2 k`` frames per transition);
this one stores about one frame per transition.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from ads_wrappers.contract import INFO_KEY
from ads_wrappers.scale import RewardScale
from sb3_integration.buffers import ADSReplayBuffer

__all__ = ["ADSFrameReplayBuffer", "NotAFrameStackError"]


class NotAFrameStackError(ValueError):
    """The observations are not frame stacks that shift by one frame per step."""


class ADSFrameReplayBuffer(ADSReplayBuffer):
    """:class:`~sb3_integration.buffers.ADSReplayBuffer` for frame-stacked pixels, each frame stored once.

    Layout, per env column ``e``: a ring ``frames[:, e]`` of ``frame_capacity`` frames ``(C, H, W)``
    indexed by a running frame id (position ``id % frame_capacity``), and per transition slot ``t``
    the id ``frame_ids[t, e]`` of the newest frame of its ``next_obs``.  The frames of a column form
    chains: a chain starts with the ``k`` frames of an observation that does not continue the
    column's last ``next_obs`` (an episode's reset observation, e.g. its reset frame repeated ``k``
    times), and every transition appends the newest frame of its ``next_obs``.  So for
    ``i = frame_ids[t, e]``::

        obs[t, e]      = concat(frames[i - k : i,     e])   # ids i-k .. i-1, oldest first
        next_obs[t, e] = concat(frames[i - k + 1 : i + 1, e])

    Stored: ``T + k`` frames per episode of ``T`` transitions instead of ``2 k T``.  The rebuilt
    stacks are exactly the stored observations, whatever the env's padding (reset frame repeated,
    zeros, ...), because a new chain starts whenever ``obs`` differs from the column's last
    ``next_obs`` (an episode start, an env reset without ``done``).  ``add`` checks that
    ``next_obs`` is ``obs`` shifted by one frame (raises :class:`NotAFrameStackError` otherwise).

    The ring keeps every frame that a stored slot needs (ids from ``frame_ids[oldest slot] - k``
    on); when the chain starts need more than ``frame_capacity - buffer_size`` spare frames (episodes
    shorter than 32 steps on average), it grows (one copy, with a warning).

    SB3's ``observations`` / ``next_observations`` arrays exist with a zero-size last axis (nothing
    allocated); use :meth:`get_observations` to read stored stacks.  Pickling (``save_replay_buffer``)
    writes only the filled slots and the frames they need; unpickling restores the full capacity.

    :param buffer_size: max number of transitions (split across ``n_envs`` like SB3's buffers)
    :param observation_space: ``Box`` of dtype uint8 and shape ``(frame_channels * k, H, W)``
    :param action_space: action space
    :param device: torch device of the sampled batches
    :param n_envs: number of parallel envs
    :param optimize_memory_usage: not supported (raises, as SB3's n-step buffer)
    :param handle_timeout_termination: bootstrap through time-limit truncations (SB3 semantics)
    :param n_steps: n-step return length (see :class:`~sb3_integration.buffers.ADSReplayBuffer`)
    :param gamma: discount of the n-step returns, read at sample time
    :param reward_scale: fixed scale or :class:`~ads_wrappers.scale.RewardScale` (auto when ``None``)
    :param reward_scale_target: summed scaled reward magnitude of the first episode (auto scale)
    :param info_key: key of the relabelling payload in the final ``info`` of an episode
    :param frame_channels: channels of one frame (3 for RGB)
    :param frame_capacity: frames per env column; ``None`` -> slots + ``k * (slots // 32 + 2)``
    """

    #: state saved in another shape than it is held: the frame ring, as the segments its slots need
    _packed_state: tuple[str, ...] = ("frames",)
    #: per-slot arrays: re-laid out by :meth:`enlarge`, trimmed to the filled slots when pickled
    _slot_arrays = (*ADSReplayBuffer._slot_arrays, "frame_ids")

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
        frame_channels: int = 3,
        frame_capacity: int | None = None,
    ):
        self.frame_stack, self.frame_shape = _frame_layout(observation_space, frame_channels)
        # SB3 would allocate (buffer_size, n_envs, *obs_shape) twice: give it a zero-size space instead.
        empty = spaces.Box(0, 255, shape=(0,), dtype=np.uint8)
        super().__init__(
            buffer_size,
            empty,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
            n_steps=n_steps,
            gamma=gamma,
            reward_scale=reward_scale,
            reward_scale_target=reward_scale_target,
            info_key=info_key,
        )
        self.observation_space = observation_space
        self.obs_shape = tuple(observation_space.shape or ())
        k = self.frame_stack
        default = self._default_capacity(self.buffer_size)
        self.frame_capacity = int(default if frame_capacity is None else frame_capacity)
        if self.frame_capacity < self.buffer_size + k + 1:
            raise ValueError(
                f"frame_capacity must be at least buffer slots + frame_stack + 1 = {self.buffer_size + k + 1}, "
                f"got {frame_capacity}"
            )
        self.frames = np.zeros((self.frame_capacity, self.n_envs, *self.frame_shape), dtype=np.uint8)
        #: ``frame_ids[t, e]``: id of the newest frame of ``next_obs`` of slot t (see the class docstring)
        self.frame_ids = np.zeros((self.buffer_size, self.n_envs), dtype=np.int64)
        #: frames written so far per env column (the next frame id)
        self.n_frames = np.zeros(self.n_envs, dtype=np.int64)
        self.n_chains = 0
        self._empty_obs = np.zeros((self.n_envs, 0), dtype=np.uint8)

    def _default_capacity(self, slots: int) -> int:
        return slots + self.frame_stack * (slots // 32 + 2)  # room for the chain starts of episodes >= 32 steps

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
        self.check_done_flags(done, infos)  # before any frame is stored
        obs = np.asarray(obs).reshape((self.n_envs, *self.obs_shape))
        next_obs = np.asarray(next_obs).reshape((self.n_envs, *self.obs_shape))
        self._store_frames(obs, next_obs)
        super().add(self._empty_obs, self._empty_obs, action, reward, done, infos)

    def _store_frames(self, obs: np.ndarray, next_obs: np.ndarray) -> None:
        k, c = self.frame_stack, self.frame_shape[0]
        if not np.array_equal(next_obs[:, :-c], obs[:, c:]):
            bad = [e for e in range(self.n_envs) if not np.array_equal(next_obs[e, :-c], obs[e, c:])]
            raise NotAFrameStackError(
                f"env {bad[0]}: next_obs is not obs shifted by one frame (next_obs[:-{c}] != obs[{c}:]), so "
                f"ADSFrameReplayBuffer cannot store it as one new frame. It needs frame stacks of shape "
                f"(channels * k, H, W), oldest frame first, one new frame per step (e.g. Meta-World pixels); "
                "use ADSReplayBuffer for other observations."
            )
        pos = self.pos
        starts = np.array(
            [self.n_frames[e] < k or not np.array_equal(obs[e], self._last_stack(e)) for e in range(self.n_envs)]
        )
        new_ids = self.n_frames + np.where(starts, k, 0)  # id of each column's newest next_obs frame
        will_be_full = self.full or pos == self.buffer_size - 1
        oldest = (pos + 1) % self.buffer_size if will_be_full else 0
        oldest_ids = new_ids if oldest == pos else self.frame_ids[oldest]
        needed = new_ids + 1 - (oldest_ids - k)  # frames the stored slots need after this add
        if needed.max() > self.frame_capacity:
            self._grow(int(needed.max()), oldest_ids - k)
        cap = self.frame_capacity
        for e in np.flatnonzero(starts):
            ids = self.n_frames[e] + np.arange(k)
            self.frames[ids % cap, e] = obs[e].reshape(k, *self.frame_shape)
        self.frames[new_ids % cap, np.arange(self.n_envs)] = next_obs[:, -c:]
        self.frame_ids[pos] = new_ids
        self.n_frames = new_ids + 1
        self.n_chains += int(starts.sum())

    def _last_stack(self, e: int) -> np.ndarray:
        """The column's last ``next_obs`` (its ``k`` newest frames)."""
        ids = self.n_frames[e] - self.frame_stack + np.arange(self.frame_stack)
        return self.frames[ids % self.frame_capacity, e].reshape(self.obs_shape)

    def _grow(self, needed: int, first_ids: np.ndarray) -> None:
        """Enlarge the frame ring to hold ``needed`` frames per column (keeping ids >= ``first_ids``)."""
        new_cap = max(needed, int(self.frame_capacity * 1.25) + 1)
        warnings.warn(
            f"ADSFrameReplayBuffer: the episodes are short, so their first stacks need more than the "
            f"{self.frame_capacity - self.buffer_size} spare frames; growing the frame ring from "
            f"{self.frame_capacity} to {new_cap} frames per env (one copy). Pass a larger "
            "frame_capacity in replay_buffer_kwargs to avoid it.",
            stacklevel=3,
        )
        self._move_frames(new_cap, first_ids)

    def _move_frames(self, new_cap: int, first_ids: np.ndarray) -> None:
        """Copy the frames with ids in ``[first_ids[e], n_frames[e])`` into a new ring of ``new_cap`` frames."""
        frames = np.zeros((new_cap, self.n_envs, *self.frame_shape), dtype=np.uint8)
        for e in range(self.n_envs):
            ids = np.arange(max(0, int(first_ids[e])), int(self.n_frames[e]))
            frames[ids % new_cap, e] = self.frames[ids % self.frame_capacity, e]
        self.frames, self.frame_capacity = frames, new_cap

    def enlarge(self, buffer_size: int) -> None:
        """More slots (``buffer_size // n_envs``; e.g. a resumed run given more frames), transitions kept in order.

        :param buffer_size: new total capacity (never smaller than the current one)
        """
        old = self.buffer_size
        first = np.array([self._live_frame_range(e)[0] for e in range(self.n_envs)])
        super().enlarge(buffer_size)
        if self.buffer_size > old:  # the frame ids stay; only their ring positions change
            new_cap = max(self._default_capacity(self.buffer_size), self.frame_capacity + self.buffer_size - old)
            self._move_frames(new_cap, first)

    def reset(self) -> None:
        super().reset()
        self.frame_ids[:] = 0
        self.n_frames[:] = 0
        self.n_chains = 0

    # ------------------------------------------------------------------ reading
    def get_observations(self, slots: np.ndarray, env_indices: np.ndarray, next_obs: bool = False) -> np.ndarray:
        """Rebuild the stored ``obs`` (or ``next_obs``) stacks of the given (slot, env) pairs.

        :param slots: slot indices
        :param env_indices: env column of each slot
        :param next_obs: rebuild ``next_obs`` instead of ``obs``
        :return: uint8 array ``(len(slots), C * k, H, W)``
        """
        return self._gather(np.asarray(slots), np.asarray(env_indices), next_obs).numpy()

    def _gather(self, slots: np.ndarray, env_indices: np.ndarray, next_obs: bool) -> th.Tensor:
        # One torch index_select of whole frames (rows of the (frame_capacity * n_envs, C*H*W) view of the
        # ring) into a new CPU tensor: no NumPy fancy-index copy followed by a second copy in to_torch.
        k = self.frame_stack
        offsets = np.arange(k) + (1 - k if next_obs else -k)
        ids = self.frame_ids[slots, env_indices][:, None] + offsets[None, :]  # (batch, k), oldest first
        rows = (ids % self.frame_capacity) * self.n_envs + env_indices[:, None]
        frames = th.from_numpy(self.frames.reshape(self.frame_capacity * self.n_envs, -1))
        stacks = th.index_select(frames, 0, th.from_numpy(rows.reshape(-1)))
        return stacks.view(len(slots), *self.obs_shape)

    def _gather_observations(
        self, batch_inds: np.ndarray, last_slots: np.ndarray, env_indices: np.ndarray
    ) -> tuple[th.Tensor, th.Tensor]:
        return self._gather(batch_inds, env_indices, False), self._gather(last_slots, env_indices, True)

    @staticmethod
    def _normalize_obs(obs: Any, env: Any = None) -> Any:
        if env is None:
            return obs
        return ADSReplayBuffer._normalize_obs(obs.numpy() if isinstance(obs, th.Tensor) else obs, env)

    def to_torch(self, array: Any, copy: bool = True) -> th.Tensor:
        """As SB3's, but gathered stacks (already fresh tensors) are only moved to the device."""
        if isinstance(array, th.Tensor):
            return array.to(self.device)
        return super().to_torch(array, copy=copy)

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays the buffer allocated (frames, per-slot arrays and flags)."""
        arrays = [getattr(self, name) for name in self._slot_arrays] + [self.frames]
        return int(sum(a.nbytes for a in arrays))

    # ------------------------------------------------------------------ pickling
    def _live_frame_range(self, e: int) -> tuple[int, int]:
        """``[first, end)`` ids of the frames column ``e``'s stored slots need."""
        if self.size() == 0:
            return 0, 0
        oldest = self.pos if self.full else 0
        return max(0, int(self.frame_ids[oldest, e]) - self.frame_stack), int(self.n_frames[e])

    def __getstate__(self) -> dict[str, Any]:
        """Only the filled slots and the frames they need (views: nothing is copied before pickling)."""
        state = self.__dict__.copy()
        size = self.size()
        for name in self._slot_arrays:
            state[name] = state[name][:size]
        cap = self.frame_capacity
        segments = []
        for e in range(self.n_envs):
            first, end = self._live_frame_range(e)
            a, m = first % cap, end - first  # ring position of the first needed frame, frames needed
            segments.append((e, first, self.frames[a : min(cap, a + m), e]))
            if a + m > cap:  # the needed frames wrap around the ring
                segments.append((e, first + cap - a, self.frames[: a + m - cap, e]))
        state["frames"] = segments
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        n, size = state["buffer_size"], len(state["actions"])
        for name in self._slot_arrays:
            saved = state[name]
            full = np.zeros((n, *saved.shape[1:]), dtype=saved.dtype)
            full[:size] = saved
            state[name] = full
        cap = state["frame_capacity"]
        frames = np.zeros((cap, state["n_envs"], *state["frame_shape"]), dtype=np.uint8)
        for e, lo, piece in state["frames"]:
            frames[(lo + np.arange(len(piece))) % cap, e] = piece
        state["frames"] = frames
        super().__setstate__(state)


def _frame_layout(space: spaces.Space, channels: int) -> tuple[int, tuple[int, int, int]]:
    """``(k, (channels, H, W))`` of a ``(channels * k, H, W)`` uint8 Box, else a ValueError naming the fix."""
    shape = getattr(space, "shape", None)
    if (
        not isinstance(space, spaces.Box)
        or space.dtype != np.uint8
        or shape is None
        or len(shape) != 3
        or shape[0] % channels != 0
        or shape[0] == 0
    ):
        raise ValueError(
            f"ADSFrameReplayBuffer stores channels-first uint8 frame stacks of shape ({channels} * k, H, W) "
            f"(frame_channels={channels}); got {space}. Use ADSReplayBuffer for other observations "
            "(state vectors, Dict spaces), or pass frame_channels for frames with another channel count."
        )
    return shape[0] // channels, (channels, shape[1], shape[2])
