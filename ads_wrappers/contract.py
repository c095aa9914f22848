"""The ``info["ads"]`` contract between :class:`~ads_wrappers.wrapper.ADSRewardWrapper` and a learner.

On the step that ends an episode (``terminated or truncated``) the wrapper puts one plain, picklable
``dict`` under ``info[INFO_KEY]``; no other step carries it. Its keys (``T`` = transitions of the
episode, ``N`` = demos, ``L`` = longest demo length):

==================  ===================  ==========================================================
key                 type                 meaning
==================  ===================  ==========================================================
``rewards``         float32 ``(T,)``     *unscaled* proxy reward of transition ``t -> t+1`` (the OT
                                         reward of frame ``t+1``; the reset frame gets none)
``demo_index``      int                  index of the matched (closest) demo
``demo_scores``     float64 ``(N,)``     total OT reward of the episode against each demo
``costs``           float64 ``(N,T+1,L)`` episode-frame x demo-frame costs, ``inf`` beyond each
                                         demo's length
``demo_lengths``    int64 ``(N,)``       true length of each demo
``episode_length``  int                  ``T``
==================  ===================  ==========================================================

The rewards are unscaled: the learner owns the reward scale (:class:`~ads_wrappers.scale.RewardScale`;
in Stable-Baselines3 the ``ADSReplayBuffer`` holds it). :func:`check_payload` validates a payload
and names the problem and the fix.

Claims: until a consumer has registered with it, the wrapper also puts a token (a plain string) under
``info[claim_key(INFO_KEY)]`` on the step that ends its first episode. A consumer that reads the payload in
the wrapper's process (e.g. ``ADSReplayBuffer`` under a ``DummyVecEnv``) passes it to
:func:`claim_rewards`, which registers the consumer with that wrapper; a token from another process
(``SubprocVecEnv`` workers) claims nothing.
"""

from __future__ import annotations

import uuid
import weakref
from typing import Any, TypedDict, cast

import numpy as np

__all__ = [
    "INFO_KEY",
    "PAYLOAD_KEYS",
    "ADSPayload",
    "MissingADSInfoError",
    "PayloadError",
    "check_payload",
    "claim_key",
    "claim_rewards",
    "make_payload",
    "missing_ads_message",
    "offer_claim",
]

#: key of the payload in the final ``info`` of an episode
INFO_KEY = "ads"


class ADSPayload(TypedDict):
    """Typed view of ``info["ads"]`` (see the module docstring for the table)."""

    rewards: np.ndarray
    demo_index: int
    demo_scores: np.ndarray
    costs: np.ndarray
    demo_lengths: np.ndarray
    episode_length: int


PAYLOAD_KEYS = tuple(ADSPayload.__annotations__)


class PayloadError(ValueError):
    """An ``info["ads"]`` payload breaks the contract of :mod:`ads_wrappers.contract`."""


class MissingADSInfoError(RuntimeError):
    """An episode ended without the ``info["ads"]`` relabelling payload."""


def missing_ads_message(env_index: int, info_key: str = INFO_KEY) -> str:
    """The error text for an episode of env ``env_index`` that ended without ``info[info_key]``."""
    return (
        f"An episode of env {env_index} ended but its final info has no {info_key!r} entry, so its "
        "transitions cannot be relabelled. Wrap every environment (inside the VecEnv, each worker) "
        "with ads_wrappers.ADSRewardWrapper(env, demos, ...), e.g. "
        "make_vec_env(make_env, n_envs, wrapper_class=lambda e: ADSRewardWrapper(e, demos)), "
        f"and keep its info_key equal to the consumer's info_key ({info_key!r})."
    )


def _array(payload: dict[str, Any], key: str, dtype: type, ndim: int) -> np.ndarray:
    value = payload[key]
    if not isinstance(value, np.ndarray) or value.dtype != dtype or value.ndim != ndim:
        got = f"{type(value).__name__} {getattr(value, 'dtype', '')} {getattr(value, 'shape', '')}".strip()
        raise PayloadError(
            f"info[{INFO_KEY!r}][{key!r}] must be a {ndim}-D numpy {np.dtype(dtype).name} array, got {got}: "
            f"build the payload with ads_wrappers.contract.make_payload (it converts), or fix the producer."
        )
    return value


def check_payload(payload: Any) -> ADSPayload:
    """Validate an ``info["ads"]`` payload and return it unchanged.

    :param payload: the payload of an episode's final ``info``
    :raises PayloadError: on a missing or unknown key, a wrong dtype or shape, NaN, or a length that
        disagrees with ``episode_length``
    """
    if not isinstance(payload, dict):
        raise PayloadError(f"info[{INFO_KEY!r}] must be a dict, got {type(payload).__name__}.")
    missing = [k for k in PAYLOAD_KEYS if k not in payload]
    unknown = sorted(set(payload) - set(PAYLOAD_KEYS))
    if missing or unknown:
        raise PayloadError(
            f"info[{INFO_KEY!r}] has missing keys {missing} and unknown keys {unknown}; expected exactly "
            f"{list(PAYLOAD_KEYS)} (rewards are unscaled: the learner applies its RewardScale)."
        )
    length = payload["episode_length"]
    if not isinstance(length, int | np.integer) or length < 1:
        raise PayloadError(f"info[{INFO_KEY!r}]['episode_length'] must be a positive int, got {length!r}.")
    rewards = _array(payload, "rewards", np.float32, 1)
    scores = _array(payload, "demo_scores", np.float64, 1)
    costs = _array(payload, "costs", np.float64, 3)
    lengths = _array(payload, "demo_lengths", np.int64, 1)
    if rewards.shape[0] != length:
        raise PayloadError(
            f"info[{INFO_KEY!r}]['rewards'] has {rewards.shape[0]} entries but episode_length is {length}: "
            "one reward per transition (the reset frame gets none)."
        )
    n = len(lengths)
    if costs.shape[:2] != (n, length + 1) or scores.shape != (n,) or n == 0:
        raise PayloadError(
            f"info[{INFO_KEY!r}]: costs {costs.shape}, demo_scores {scores.shape} and demo_lengths {lengths.shape} "
            f"disagree: expected costs (N, episode_length + 1 = {length + 1}, L) and N = len(demo_lengths) >= 1."
        )
    if lengths.min() < 1 or lengths.max() > costs.shape[2]:
        raise PayloadError(
            f"info[{INFO_KEY!r}]['demo_lengths'] {lengths.tolist()} must lie in [1, L = {costs.shape[2]}]."
        )
    if np.isnan(rewards).any() or np.isnan(scores).any() or np.isnan(costs).any():
        raise PayloadError(
            f"info[{INFO_KEY!r}] holds NaN (rewards, demo_scores or costs): fix the frames or the encoder "
            "that produced them (the wrapper refuses non-finite frames and features)."
        )
    index = payload["demo_index"]
    if not isinstance(index, int | np.integer) or not 0 <= index < n:
        raise PayloadError(f"info[{INFO_KEY!r}]['demo_index'] must be an int in [0, {n}), got {index!r}.")
    return cast(ADSPayload, payload)  # each field checked above


def make_payload(
    rewards: np.ndarray,
    demo_index: int,
    demo_scores: np.ndarray,
    costs: np.ndarray,
    demo_lengths: np.ndarray,
) -> ADSPayload:
    """Build a payload, converting to the contract's dtypes (``episode_length = len(rewards)``).

    It is not validated here: the consumer validates it once, where it reads it (:func:`check_payload`; in
    Stable-Baselines3 the ``ADSCallback``'s episode accounting, or the ``ADSReplayBuffer`` without one).

    :param rewards: unscaled reward of each transition
    :param demo_index: matched demo
    :param demo_scores: per-demo total OT reward
    :param costs: per-demo cost matrices, ``inf``-padded
    :param demo_lengths: true demo lengths
    """
    rewards = np.asarray(rewards, dtype=np.float32).reshape(-1)
    payload = {
        "rewards": rewards,
        "demo_index": int(demo_index),
        "demo_scores": np.asarray(demo_scores, dtype=np.float64),
        "costs": np.asarray(costs, dtype=np.float64),
        "demo_lengths": np.asarray(demo_lengths, dtype=np.int64),
        "episode_length": int(rewards.shape[0]),
    }
    return payload  # type: ignore[return-value]


# tokens of the wrappers of this process that wait for a consumer (weak: a dropped wrapper leaves)
_CLAIMANTS: weakref.WeakValueDictionary[str, Any] = weakref.WeakValueDictionary()


def claim_key(info_key: str = INFO_KEY) -> str:
    """Key of the claim token in the final ``info`` of a wrapper's first episode (``"ads_claim"``)."""
    return f"{info_key}_claim"


def offer_claim(wrapper: Any) -> str:
    """A fresh token through which a consumer in this process can register with ``wrapper``."""
    token = uuid.uuid4().hex
    _CLAIMANTS[token] = wrapper
    return token


def claim_rewards(token: Any, name: str) -> bool:
    """Register ``name`` as a consumer with the wrapper that issued ``token``, if it lives in this process.

    :param token: ``info.get(claim_key(info_key))`` of an episode's final info (``None`` is ignored)
    :param name: who consumes the payload, e.g. ``"ADSReplayBuffer"``
    :return: whether a wrapper was found
    """
    wrapper = _CLAIMANTS.get(token) if isinstance(token, str) else None
    if wrapper is None:
        return False
    wrapper.register_consumer(name)
    return True
