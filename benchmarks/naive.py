"""Slow, obvious references that the benchmarks time our implementations against.

They are written the straightforward way (one POT call per demo, Python double loops, the O(n^2)
LIS dynamic programme of the authors' code), so that speed-ups are measured against what one
would write without the batched kernels. The tests keep their own, independent references.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import ot as pot
import torch

from ads_wrappers.costs import pairwise_costs


def quadratic_lis(seq: Sequence[int]) -> int:
    """Longest strictly increasing subsequence by the O(n^2) dynamic programme of the reference code."""
    if len(seq) == 0:
        return 0
    best = [1] * len(seq)
    for i in range(len(seq)):
        for j in range(i):
            if seq[j] < seq[i]:
                best[i] = max(best[i], best[j] + 1)
    return max(best)


def naive_score(cost: np.ndarray, k: int) -> int:
    """LIS of the nearest-column indices of the square prefix ``cost[:k, :k]``."""
    return quadratic_lis(list(np.argmin(cost[:k, :k], axis=1)))


def naive_reference_table(demo_costs: np.ndarray) -> np.ndarray:
    """Median over ordered demo pairs of the LIS score of every prefix length: O(N^2 T^3).

    :param demo_costs: ``(N, N, T, T)`` costs, ``demo_costs[a, b]`` between demos ``a`` and ``b``
    """
    n, _, t, _ = demo_costs.shape
    return np.array(
        [
            np.median([naive_score(demo_costs[a, b], k) for a in range(n) for b in range(n) if a != b])
            for k in range(1, t + 1)
        ]
    )


def naive_update(k: int, horizon: int, ref: np.ndarray, costs: list[np.ndarray], lam: float = 0.9) -> int:
    """The reference code's update: up to 5 increments, 90th percentile over (episode, demo) pairs."""
    for _ in range(5):
        scores = [naive_score(c[d], k) for c in costs for d in range(c.shape[0])]
        if np.percentile(scores, 90) >= int(lam * ref[k - 1]) and k < horizon:
            k += 1
        else:
            break
    return k


def per_demo_pot_relabel(episode: torch.Tensor, demos: list[torch.Tensor], metric: str) -> tuple[int, np.ndarray]:
    """One float64 cost matrix (the library's :func:`~ads_wrappers.costs.pairwise_costs`) and one POT
    ``ot.sinkhorn`` call per demo; rewards of the best demo."""
    best, best_rewards = -1, None
    for k, demo in enumerate(demos):
        c = pairwise_costs(episode, demo, metric)
        n, m = c.shape
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            plan = pot.sinkhorn(np.full(n, 1 / n), np.full(m, 1 / m), c, 0.01, numItermax=100, stopThr=0.0)
        r = -(c * plan).sum(1)
        if best_rewards is None or r.sum() > best_rewards.sum():
            best, best_rewards = k, r
    return best, best_rewards
