"""Float64 pairwise costs between feature vectors: the one source of every cost in the library.

Every OT cost (:class:`~ads_wrappers.ot.OTRewarder`, the reward sources) and every nearest-neighbour
decision of the progress recognizer is read from :func:`pairwise_costs` (or, on another device,
:func:`torch_pairwise_costs`, same formulas): ``"euclidean"`` (L2 distance) or ``"cosine"``
(``1 - cos``, in ``[0, 2]``), computed in float64 from (float32) features.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from threadpoolctl import ThreadpoolController

_BLAS = ThreadpoolController()
Metric = Literal["cosine", "euclidean"]
METRICS: tuple[str, ...] = ("cosine", "euclidean")


def check_metric(metric: str) -> None:
    """Raise a ``ValueError`` naming the valid choices unless ``metric`` is one of :data:`METRICS`."""
    if metric not in METRICS:
        raise ValueError(f"Unknown cost metric {metric!r}: use one of {METRICS}.")


def one_blas_thread():
    """A context in which BLAS (NumPy's matrix products) runs on one thread."""
    return _BLAS.limit(limits=1, user_api="blas")


_SMALL_GEMM_FLOPS = 1e8  # below it (about 1-2 ms on one core) threads cost more than they give
_DIRECT_MAX_DIM = 512  # Euclidean costs of vectors up to this size come from explicit differences
_CHUNK_ELEMENTS = 1 << 21  # float64 temporaries of the explicit differences are kept below 16 MB


def cpu_matmul(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``x @ y`` on the CPU in the inputs' precision: small products on one NumPy/BLAS thread, large
    ones in torch (whose threads pay off only when there is enough work to share)."""
    if 2.0 * x.shape[0] * x.shape[1] * y.shape[1] < _SMALL_GEMM_FLOPS:
        with one_blas_thread():
            return x @ y
    return (torch.from_numpy(np.ascontiguousarray(x)) @ torch.from_numpy(np.ascontiguousarray(y))).numpy()


def unit_rows(x: np.ndarray) -> np.ndarray:
    """Rows of ``x`` scaled to unit L2 norm (float64; all-zero rows stay zero)."""
    x = np.asarray(x, dtype=np.float64)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


_BLOCK_ELEMENTS = 1 << 23  # float64 row blocks of wide features (pixels, ResNet maps) stay below 64 MB


def _row_blocks(n: int, d: int) -> range:
    return range(0, n, max(1, _BLOCK_ELEMENTS // max(1, d)))


def _squared_norms(a: np.ndarray) -> np.ndarray:
    """Float64 ``|a_i|^2`` of every row, converting one block of rows at a time."""
    out = np.empty(len(a), dtype=np.float64)
    step = _row_blocks(len(a), a.shape[1]).step
    for s in range(0, len(a), step):
        block = np.asarray(a[s : s + step], dtype=np.float64)
        out[s : s + step] = np.einsum("ij,ij->i", block, block)
    return out


def _wide_costs(x: np.ndarray, y: np.ndarray, metric: Metric) -> np.ndarray:
    """Float64 costs of wide features from float64 products, one block of rows at a time.

    With :math:`G = x y^T` (float64 accumulation of float64 copies of each block),
    euclidean is :math:`\\sqrt{\\max(|x_i|^2 + |y_j|^2 - 2 G_{ij}, 0)}` and cosine
    :math:`\\max(1 - G_{ij} / (|x_i| |y_j|), 0)` (norms floored at 1e-12). No float64 copy of a
    whole input is made: 640 demo frames of a 224 px view (150528 values) are 0.4 GB in float32
    and would be 0.8 GB more in float64.
    """
    n, m, d = len(x), len(y), x.shape[1]
    xx, yy = _squared_norms(x), _squared_norms(y)
    gram = np.empty((n, m), dtype=np.float64)
    rows = _row_blocks(max(n, m), d).step
    for i in range(0, n, rows):
        xb = np.asarray(x[i : i + rows], dtype=np.float64)
        for j in range(0, m, rows):
            yb = np.asarray(y[j : j + rows], dtype=np.float64)
            gram[i : i + rows, j : j + rows] = cpu_matmul(xb, yb.T)
    if metric == "cosine":
        norms = np.maximum(np.sqrt(xx), 1e-12)[:, None] * np.maximum(np.sqrt(yy), 1e-12)[None, :]
        return np.maximum(1.0 - gram / norms, 0.0)
    return np.sqrt(np.maximum(xx[:, None] + yy[None, :] - 2.0 * gram, 0.0))


def pairwise_costs(x: np.ndarray | torch.Tensor, y: np.ndarray | torch.Tensor, metric: Metric) -> np.ndarray:
    """``(n, m)`` costs between the rows of ``x (n, d)`` and ``y (m, d)``, in float64.

    Every nearest-neighbour decision of the library (the progress recognizer's arg-mins) and every
    OT cost is read from these values, so they are computed in float64 from the (float32) features:

    * up to 512 dimensions (state observations), ``"euclidean"`` is
      ``sqrt(sum_k (x_ik - y_jk)^2)`` from explicit differences (no cancellation: the same value as a
      float64 brute force) and ``"cosine"`` is ``max(1 - x_hat . y_hat, 0)`` with rows normalised in
      float64;
    * above that (raw pixels, ResNet features), both come from float64 products ``x . y`` and norms,
      computed block by block so that no float64 copy of a whole input is held.

    :param x: ``(n, d)`` features (any float type)
    :param y: ``(m, d)`` features
    :param metric: ``"cosine"`` or ``"euclidean"``
    :return: float64 costs
    """
    check_metric(metric)
    x = np.asarray(x).reshape(len(x), -1)
    y = np.asarray(y).reshape(len(y), -1)
    if x.shape[1] != y.shape[1]:
        raise ValueError(
            f"Feature dimensions differ: {x.shape[1]} vs {y.shape[1]}. Encode episode and demos with the same encoder."
        )
    n, d = x.shape
    m = len(y)
    if d > _DIRECT_MAX_DIM:
        return _wide_costs(x, y, metric)
    x, y = x.astype(np.float64, copy=False), y.astype(np.float64, copy=False)
    if metric == "cosine":
        return np.maximum(1.0 - cpu_matmul(unit_rows(x), unit_rows(y).T), 0.0)
    out = np.empty((n, m), dtype=np.float64)
    rows = max(1, _CHUNK_ELEMENTS // max(1, m * d))
    for start in range(0, n, rows):
        diff = x[start : start + rows, None, :] - y[None, :, :]
        np.sqrt(np.einsum("ijk,ijk->ij", diff, diff), out=out[start : start + rows])
    return out


def torch_pairwise_costs(x: torch.Tensor, y: torch.Tensor, metric: Metric) -> torch.Tensor:
    """:func:`pairwise_costs` on ``x``'s device (e.g. CUDA), float64, same formulas and blocking."""
    check_metric(metric)
    x, y = x.reshape(len(x), -1), y.reshape(len(y), -1)
    d = x.shape[1]
    if d <= _DIRECT_MAX_DIM:
        x, y = x.double(), y.double()
        if metric == "cosine":
            xn = torch.nn.functional.normalize(x, dim=-1, eps=1e-12)
            yn = torch.nn.functional.normalize(y, dim=-1, eps=1e-12)
            return (1.0 - xn @ yn.t()).clamp_(min=0.0)
        return (x[:, None, :] - y[None, :, :]).pow_(2).sum(-1).sqrt_()
    rows = _row_blocks(max(len(x), len(y)), d).step
    xx = torch.cat([x[s : s + rows].double().pow(2).sum(-1) for s in range(0, len(x), rows)])
    yy = torch.cat([y[s : s + rows].double().pow(2).sum(-1) for s in range(0, len(y), rows)])
    gram = torch.empty((len(x), len(y)), dtype=torch.float64, device=x.device)
    for i in range(0, len(x), rows):
        xb = x[i : i + rows].double()
        for j in range(0, len(y), rows):
            gram[i : i + rows, j : j + rows] = xb @ y[j : j + rows].double().t()
    if metric == "cosine":
        norms = xx.sqrt().clamp(min=1e-12)[:, None] * yy.sqrt().clamp(min=1e-12)[None, :]
        return (1.0 - gram / norms).clamp_(min=0.0)
    return (xx[:, None] + yy[None, :] - 2.0 * gram).clamp_(min=0.0).sqrt_()
