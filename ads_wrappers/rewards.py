"""Reward sources: an episode's cost matrices against every demo -> per-frame proxy rewards.

A method of the paper is a *reward source* times a *discount / horizon schedule*
(:mod:`ads_wrappers.schedules`). A reward source sees a whole episode at once, as the float64
cost matrices ``costs (N, n, L)`` of its ``n = T + 1`` frames (reset frame first) against each of
the ``N`` demos (``+inf`` in the columns past demo ``i``'s length ``demo_lengths[i]``), and returns
a :class:`RewardResult`: the reward of every frame against the matched demo, the matched demo's
index and each demo's score (the total reward against it). Every source matches the demo with the
largest score (the first one on ties, ``np.argmax``). :class:`~ads_wrappers.wrapper.ADSRewardWrapper`
drops the reset frame's reward and fills ``info["ads"]``.

Sources here:

* :class:`OTReward`: optimal-transport rewards (Section 2.2 of the paper), the reference numbers;
* :class:`GoalReward`: ``r_t = -c(o_t, o^e_T)``, the cost to the matched demo's last frame (App. C.2);
* :class:`LISReward`: 1 for frames whose nearest-demo index is in the longest increasing
  subsequence, else 0 (App. C.3);
* :class:`NoReward` (``"none"``): zeros, no Sinkhorn, for methods whose rewards the learner computes
  (GAIfO, :mod:`sb3_integration.gaifo`): the wrapper still computes the costs the recognizer needs;
* :class:`EnvReward` (``"env"``): the environment's own rewards, the reference every method imitating
  from observations is measured against (it needs the env's reward, which the demos do not have).

A new source subclasses :class:`RewardSource`, implements :meth:`RewardSource.frame_rewards` (per
demo), and is registered with :func:`register_reward` so that ``reward="<name>"`` finds it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from bisect import bisect_left
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ads_wrappers.sinkhorn import sinkhorn_stabilized

__all__ = [
    "REWARD_SOURCES",
    "GoalReward",
    "LISReward",
    "EnvReward",
    "NoReward",
    "OTReward",
    "RewardResult",
    "RewardSource",
    "lis_members",
    "make_reward_source",
    "register_reward",
]


@dataclass
class RewardResult:
    """Rewards of one episode.

    :param frame_rewards: float64 ``(n,)`` reward of every frame (reset frame first) against the matched demo
    :param demo_index: the matched demo (largest score)
    :param demo_scores: float64 ``(N,)`` total reward of the episode against each demo
    """

    frame_rewards: np.ndarray
    demo_index: int
    demo_scores: np.ndarray


def check_costs(costs: np.ndarray, demo_lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(costs, demo_lengths)`` as float64 ``(N, n, L)`` and int64 ``(N,)``, checked against each other."""
    costs = np.asarray(costs, dtype=np.float64)
    lengths = np.asarray(demo_lengths, dtype=np.int64).reshape(-1)
    if costs.ndim != 3 or costs.shape[0] != len(lengths) or costs.shape[1] < 1:
        raise ValueError(
            f"Expected costs (N, n, L) with N = len(demo_lengths) = {len(lengths)} and n >= 1 frames, got "
            f"{costs.shape}: pass info['ads']['costs'] and info['ads']['demo_lengths'] of the same episode."
        )
    if len(lengths) == 0 or lengths.min() < 1 or lengths.max() > costs.shape[2]:
        raise ValueError(f"demo_lengths {lengths.tolist()} must lie in [1, L = {costs.shape[2]}].")
    return costs, lengths


def pad_mask(demo_lengths: np.ndarray, width: int) -> np.ndarray:
    """Boolean ``(N, 1, width)``: True in the columns past each demo's length."""
    return (np.arange(width)[None, :] >= np.asarray(demo_lengths)[:, None])[:, None, :]


class RewardSource(ABC):
    """Maps an episode's costs against all demos to per-frame rewards (whole episodes at a time).

    Subclasses implement :meth:`frame_rewards`; :meth:`__call__` checks the input, picks the demo with
    the largest total reward and returns a :class:`RewardResult`.
    """

    #: registry name (``reward="<name>"``)
    name: str = ""
    #: the episode's rewards are the env's own (the wrapper passes them in place of :attr:`RewardResult.frame_rewards`)
    uses_env_rewards: bool = False

    @abstractmethod
    def frame_rewards(self, costs: np.ndarray, demo_lengths: np.ndarray) -> np.ndarray:
        """float64 ``(N, n)`` reward of every frame against every demo.

        :param costs: float64 ``(N, n, L)``, ``+inf`` past each demo's length
        :param demo_lengths: int64 ``(N,)`` true demo lengths
        """

    def __call__(self, costs: np.ndarray, demo_lengths: np.ndarray) -> RewardResult:
        """Rewards of an episode against the demo with the largest total reward.

        :param costs: float64 ``(N, n, L)`` episode x demo costs, ``+inf`` past each demo's length
        :param demo_lengths: ``(N,)`` true demo lengths
        """
        costs, lengths = check_costs(costs, demo_lengths)
        per_demo = np.asarray(self.frame_rewards(costs, lengths), dtype=np.float64)
        if per_demo.shape != costs.shape[:2]:
            name = type(self).__name__
            raise ValueError(f"{name}.frame_rewards returned shape {per_demo.shape}, expected {costs.shape[:2]}.")
        scores = per_demo.sum(-1)
        best = int(np.argmax(scores))
        return RewardResult(frame_rewards=per_demo[best], demo_index=best, demo_scores=scores)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class OTReward(RewardSource):
    r"""Optimal-transport rewards: :math:`r_i = -\sum_j C_{ij} P_{ij}` with the entropic plan ``P``.

    The batched, stabilised Sinkhorn (:func:`~ads_wrappers.sinkhorn.sinkhorn_stabilized`; uniform
    marginals over the episode's frames and each demo's valid columns), run on ``device`` in ``dtype``.
    :meth:`OTRewarder.compute <ads_wrappers.ot.OTRewarder.compute>` is this source on its costs: one pipeline.

    :param epsilon: entropic regularisation (reference 0.01)
    :param n_iters: Sinkhorn iterations (reference 100)
    :param device: torch device of the Sinkhorn iterations
    :param dtype: floating type of the iterations (the costs are cast to it, losslessly when the
        costs were computed in it)
    """

    name = "ot"

    def __init__(
        self,
        epsilon: float = 0.01,
        n_iters: int = 100,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
    ) -> None:
        if epsilon <= 0 or n_iters < 1:
            raise ValueError(f"Need epsilon > 0 and n_iters >= 1, got epsilon={epsilon}, n_iters={n_iters}.")
        self.epsilon, self.n_iters = float(epsilon), int(n_iters)
        self.device, self.dtype = torch.device(device), dtype

    @torch.no_grad()
    def frame_rewards(self, costs: np.ndarray, demo_lengths: np.ndarray) -> np.ndarray:
        c = costs.copy()
        np.copyto(c, 0.0, where=np.broadcast_to(pad_mask(demo_lengths, c.shape[2]), c.shape))  # Sinkhorn masks them
        if self.dtype != torch.float64:
            c = c.astype(np.float32)
        ct = torch.from_numpy(c).to(self.device)
        lengths = torch.from_numpy(np.asarray(demo_lengths, dtype=np.int64)).to(self.device)
        plan = sinkhorn_stabilized(ct, self.epsilon, self.n_iters, lengths).cpu().numpy()
        return -np.einsum("bij,bij->bi", c, plan)

    def __repr__(self) -> str:
        return f"OTReward(epsilon={self.epsilon}, n_iters={self.n_iters})"


class GoalReward(RewardSource):
    """Goal-only rewards ``r_t = -c(o_t, o^e_T)``: minus the cost to each demo's last frame (App. C.2).

    A demo's score is the sum over the episode's frames; the matched demo has the largest one.
    """

    name = "goal"

    def frame_rewards(self, costs: np.ndarray, demo_lengths: np.ndarray) -> np.ndarray:
        last = np.asarray(demo_lengths, dtype=np.int64) - 1
        return -costs[np.arange(len(last)), :, last]  # (N, n)


def lis_members(seq: Sequence[int] | np.ndarray) -> np.ndarray:
    """Boolean mask of one longest strictly increasing subsequence of ``seq``.

    Among all longest strictly increasing subsequences it picks the one whose *positions* are
    lexicographically smallest (the earliest possible first element, then the earliest possible
    second one, ...). ``O(n log n)``: ``ahead[i]``, the length of the longest strictly increasing
    subsequence starting at ``i``, comes from patience sorting on the reversed, negated sequence;
    then one forward scan takes every ``i`` with ``ahead[i]`` equal to the length still needed and
    a value above the last one taken (such an ``i`` always completes a longest subsequence, and no
    earlier one can).

    >>> lis_members([3, 1, 2, 0, 4]).astype(int).tolist()  # LIS 1, 2, 4 (length 3)
    [0, 1, 1, 0, 1]
    >>> lis_members([1, 0, 2]).astype(int).tolist()  # 1, 2 and 0, 2 tie: the earlier positions win
    [1, 0, 1]
    """
    values = np.asarray(seq).reshape(-1).tolist()
    n = len(values)
    ahead = [0] * n
    tails: list = []
    for i in range(n - 1, -1, -1):  # LIS starting at i = longest strictly decreasing run ending at i, reversed
        x = -values[i]
        pos = bisect_left(tails, x)
        if pos == len(tails):
            tails.append(x)
        else:
            tails[pos] = x
        ahead[i] = pos + 1
    need, last = len(tails), None
    mask = np.zeros(n, dtype=bool)
    for i in range(n):
        if need and ahead[i] == need and (last is None or values[i] > last):
            mask[i] = True
            need -= 1
            last = values[i]
    return mask


class LISReward(RewardSource):
    """LIS rewards (App. C.3): ``r_i = 1`` if frame ``i``'s nearest-demo index is in the LIS, else 0.

    With ``p_i = argmin_j C[i, j]`` over demo ``d``'s valid columns (the first index on ties), the
    frames of one longest strictly increasing subsequence of ``p`` get 1, the others 0; the sum is
    ``LIS(p)``, so maximising the return maximises the LIS. Between several longest subsequences the
    one with the lexicographically smallest positions is taken (:func:`lis_members`). A demo's score
    is its LIS length; the matched demo has the largest (the first on ties).
    """

    name = "lis"

    def frame_rewards(self, costs: np.ndarray, demo_lengths: np.ndarray) -> np.ndarray:
        nearest = np.argmin(costs, axis=2)  # inf-padded columns are never the minimum
        return np.stack([lis_members(p) for p in nearest]).astype(np.float64)


class NoReward(RewardSource):
    """Zero rewards (no Sinkhorn): the wrapper's payload still carries the costs, the learner makes the rewards.

    For learner-side rewards such as GAIfO's discriminator (:mod:`sb3_integration.gaifo`), whose
    :class:`~sb3_integration.buffers.ADSReplayBuffer` override replaces ``info["ads"]["rewards"]``.
    Every demo scores 0, so the matched demo is the first one.
    """

    name = "none"

    def frame_rewards(self, costs: np.ndarray, demo_lengths: np.ndarray) -> np.ndarray:
        return np.zeros(costs.shape[:2], dtype=np.float64)


class EnvReward(NoReward):
    """The environment's own rewards: the wrapper writes the episode's ``info["env_reward"]`` values into
    ``info["ads"]["rewards"]``, so the learner trains on the task's reward through the same pipeline.

    No demo enters the reward; the costs against the demos are still computed, for the progress
    recognizer (which then measures how far along the demos the agent gets). Every demo scores 0.
    """

    name = "env"
    uses_env_rewards = True


#: reward sources by name (``ADSRewardWrapper(reward=name)``); a factory gets the wrapper's OT settings
REWARD_SOURCES: dict[str, Callable[..., RewardSource]] = {}


def register_reward(name: str, factory: Callable[..., RewardSource]) -> None:
    """Make ``reward=name`` build ``factory(epsilon=..., n_iters=..., device=..., dtype=...)``.

    :param name: registry name, e.g. ``"goal"``
    :param factory: callable accepting (and free to ignore) the wrapper's OT keyword arguments
    """
    REWARD_SOURCES[str(name)] = factory


register_reward("ot", OTReward)
register_reward("goal", lambda **_: GoalReward())
register_reward("lis", lambda **_: LISReward())
register_reward("none", lambda **_: NoReward())
register_reward("env", lambda **_: EnvReward())


def make_reward_source(reward: str | RewardSource, **ot_kwargs: Any) -> RewardSource:
    """The reward source ``reward`` names (or ``reward`` itself).

    :param reward: a registered name (``"ot"``, ``"goal"``, ``"lis"``, ``"none"``, ``"env"``) or a :class:`RewardSource`
    :param ot_kwargs: ``epsilon``, ``n_iters``, ``device``, ``dtype`` for sources that use them
    """
    if isinstance(reward, RewardSource):
        return reward
    if reward not in REWARD_SOURCES:
        raise ValueError(
            f"Unknown reward {reward!r}: use one of {sorted(REWARD_SOURCES)} or pass a RewardSource instance "
            "(ads_wrappers.rewards.register_reward adds a name)."
        )
    return REWARD_SOURCES[reward](**ot_kwargs)
