"""Longest strictly increasing subsequence (LIS): single sequences, batches, and prefix tables.

The progress recognizer of ADS measures how well an agent episode follows a demo by the LIS of
``p_i = argmin_j C(i, j)``, the nearest-demo-frame index of every agent frame, computed on the
first ``k`` frames of both (``C[:k, :k]``). All functions here are exact; the batched ones use
patience sorting with one vectorised binary search per position over the whole batch, so a
batch of ``B`` sequences of length ``n`` costs ``O(n * B log(B n))`` instead of ``B`` Python loops.
"""

from __future__ import annotations

from bisect import bisect_left
from collections.abc import Sequence

import numpy as np


def lis_length(seq: Sequence[int] | np.ndarray) -> int:
    """Length of the longest strictly increasing subsequence, in ``O(n log n)``.

    >>> lis_length([1, 2, 4, 2, 6, 5, 7])
    5
    """
    tails: list = []
    for x in seq:
        pos = bisect_left(tails, x)
        if pos == len(tails):
            tails.append(x)
        else:
            tails[pos] = x
    return len(tails)


def batched_lis_length(seqs: np.ndarray, lengths: np.ndarray | None = None) -> np.ndarray:
    """LIS length of every row of a ``(B, n)`` integer array, only its first ``lengths[b]`` entries.

    Each row's patience-sorting tails live in one flat array, offset so that rows stay apart and
    the whole array stays sorted: one ``np.searchsorted`` per position serves the whole batch.

    :param seqs: ``(B, n)`` non-negative integers (values below ``2**40``)
    :param lengths: ``(B,)`` number of leading entries of each row to use (default: all ``n``)
    :return: ``(B,)`` int64 LIS lengths
    """
    seqs = np.asarray(seqs, dtype=np.int64)
    if seqs.ndim != 2:
        raise ValueError(f"Expected a (B, n) array of sequences, got shape {seqs.shape}.")
    batch, n = seqs.shape
    if lengths is None:
        lengths = np.full(batch, n)
    lengths = np.asarray(lengths, dtype=np.int64)
    if batch == 0 or n == 0:
        return np.zeros(batch, dtype=np.int64)
    if seqs.min() < 0:
        raise ValueError("Sequences must hold non-negative integers (frame indices).")
    big = int(seqs.max()) + 2  # larger than every value: the "empty tail" sentinel of a row
    stride = big + 1
    width = n + 1
    offsets = np.arange(batch, dtype=np.int64) * stride
    tails = (offsets[:, None] + big).repeat(width, axis=1).ravel()  # all tails empty
    size = np.zeros(batch, dtype=np.int64)
    rows = np.arange(batch, dtype=np.int64)
    base = rows * width
    for i in range(n):
        active = lengths > i
        x = seqs[:, i] + offsets
        # first tail >= x inside each row; the row's tails are sorted and all below the next row's
        pos = np.searchsorted(tails, x, side="left") - base
        pos = np.minimum(pos, width - 1)
        sel = active
        tails[base[sel] + pos[sel]] = x[sel]
        size[sel] = np.maximum(size[sel], pos[sel] + 1)
    return size


def prefix_argmin(cost: np.ndarray) -> np.ndarray:
    """``out[..., i, k] = argmin_{j <= k} cost[..., i, j]`` (first index on ties), for every k.

    :param cost: ``(..., n, m)`` costs
    :return: ``(..., n, m)`` int64 running arg-minima along the last axis
    """
    cost = np.asarray(cost)
    running = np.minimum.accumulate(cost, axis=-1)
    new_min = np.empty(cost.shape, dtype=bool)
    new_min[..., 0] = True
    new_min[..., 1:] = cost[..., 1:] < running[..., :-1]
    idx = np.where(new_min, np.arange(cost.shape[-1]), 0)
    return np.maximum.accumulate(idx, axis=-1)


def prefix_lis_table(cost: np.ndarray, prefixes: np.ndarray) -> np.ndarray:
    """LIS scores of square prefixes: ``out[b, q] = LIS(argmin_j cost[b, :k, :k])`` for ``k = prefixes[q]``.

    :param cost: ``(B, n, m)`` cost matrices (agent frames x demo frames)
    :param prefixes: ``(Q,)`` prefix lengths, each in ``[1, min(n, m)]``
    :return: ``(B, Q)`` int64 scores
    """
    cost = np.asarray(cost)
    prefixes = np.asarray(prefixes, dtype=np.int64)
    batch, n, m = cost.shape
    if prefixes.size and (prefixes.min() < 1 or prefixes.max() > min(n, m)):
        raise ValueError(f"Prefix lengths must lie in [1, {min(n, m)}], got {prefixes.min()}..{prefixes.max()}.")
    kmax = int(prefixes.max(initial=0))
    if kmax == 0:
        return np.zeros((batch, 0), dtype=np.int64)
    pam = prefix_argmin(cost[:, :kmax, :kmax])  # (B, kmax, kmax): [b, i, k-1] = argmin over j < k
    seqs = pam[:, :, prefixes - 1].transpose(0, 2, 1).reshape(batch * len(prefixes), kmax)  # (B*Q, kmax)
    lengths = np.tile(prefixes, batch)
    return batched_lis_length(seqs, lengths).reshape(batch, len(prefixes))
