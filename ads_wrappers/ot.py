"""Cost matrices, batched log-domain Sinkhorn and optimal-transport proxy rewards.

For an agent episode :math:`x_1..x_n` and an expert demo :math:`y_1..y_m` with cost
:math:`C_{ij} = c(x_i, y_j)`, entropic OT with uniform marginals :math:`a = 1/n`,
:math:`b = 1/m` finds the plan

.. math::
    P = \\operatorname{diag}(u)\\, K \\operatorname{diag}(v), \\quad K = e^{-C/\\varepsilon},

by alternating :math:`v \\leftarrow b / K^T u` and :math:`u \\leftarrow a / K v` (Sinkhorn-Knopp,
the same iteration order and initialisation :math:`u = 1/n` as POT's ``ot.sinkhorn``). With
:math:`\\varepsilon = 0.01` the kernel :math:`K` underflows (``exp(-200)`` for a cosine cost of 2),
so the iteration runs on log-potentials with log-sum-exp. The reward of frame :math:`i` is
:math:`r_i = -s \\sum_j C_{ij} P_{ij}` against the demo whose total reward is largest.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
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


def cost_matrix(x: torch.Tensor, y: torch.Tensor, metric: Metric = "cosine") -> torch.Tensor:
    """Pairwise costs between two sets of feature vectors, batched.

    :param x: features of shape ``(..., n, d)``
    :param y: features of shape ``(..., m, d)``; leading dimensions broadcast with ``x``
    :param metric: ``"cosine"`` (``1 - cos``, in ``[0, 2]``) or ``"euclidean"`` (L2 distance)
    :return: costs of shape ``(..., n, m)``
    """
    check_metric(metric)
    if x.shape[-1] != y.shape[-1]:
        raise ValueError(
            f"Feature dimensions differ: {x.shape[-1]} (episode) vs {y.shape[-1]} (demos). "
            "Encode episode and demos with the same encoder."
        )
    if metric == "cosine":
        xn = torch.nn.functional.normalize(x, dim=-1, eps=1e-12)
        yn = torch.nn.functional.normalize(y, dim=-1, eps=1e-12)
        return (1.0 - xn @ yn.transpose(-1, -2)).clamp_(min=0.0)
    sq = (x * x).sum(-1, keepdim=True) + (y * y).sum(-1).unsqueeze(-2) - 2.0 * (x @ y.transpose(-1, -2))
    return sq.clamp_(min=0.0).sqrt_()


class _NumpySinkhorn:
    """The array operations of :func:`_sinkhorn` in NumPy, for CPU tensors.

    On CPU the iteration runs in NumPy (with single-threaded BLAS, set by :func:`sinkhorn_log`):
    its arrays are small, and multi-threaded kernels on them are dominated by thread contention
    (10x slower on a busy 2-core machine, measured), while the large cost products stay in torch.
    Large temporaries are updated in place (fresh ones cost page faults).

    :param dtype: floating type of the costs (``torch.float32`` or ``torch.float64``)
    """

    def __init__(self, dtype: torch.dtype) -> None:
        self.dtype = np.float64 if dtype == torch.float64 else np.float32

    @staticmethod
    def asarray(x: torch.Tensor) -> np.ndarray:
        return x.numpy()

    @staticmethod
    def to_torch(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(x)

    @staticmethod
    def where(cond: np.ndarray, x, y) -> np.ndarray:
        return np.where(cond, x, y)

    @staticmethod
    def exp(x: np.ndarray) -> np.ndarray:
        return np.exp(x)

    @staticmethod
    def log(x: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.log(x)

    def ones(self, shape: tuple[int, ...]) -> np.ndarray:
        return np.ones(shape, dtype=self.dtype)

    @staticmethod
    def amax(x: np.ndarray, axis: int) -> np.ndarray:
        """Maximum along ``axis`` (kept as a size-1 axis), 0 where a whole slice is ``-inf``."""
        mx = np.max(x, axis=axis, keepdims=True)
        return np.where(mx > -np.inf, mx, 0.0)

    def lse(self, x: np.ndarray, axis: int) -> np.ndarray:
        """``log(sum(exp(x), axis))``, shifted by the maximum."""
        mx = self.amax(x, axis)
        return np.log(np.sum(np.exp(x - mx), axis=axis)) + np.squeeze(mx, axis)

    @staticmethod
    def log_kernel(cost: torch.Tensor, valid: np.ndarray, epsilon: float) -> np.ndarray:
        """``-cost / epsilon``, ``-inf`` in padded columns."""
        log_k = np.multiply(cost.numpy(), -1.0 / epsilon)
        if not valid.all():
            np.copyto(log_k, -np.inf, where=~valid[:, None, :])
        return log_k

    def first_iteration(
        self, log_k: np.ndarray, valid: np.ndarray, log_a: float, log_b: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Iteration 1 from ``u = a`` in the log domain: ``f``, ``g`` and the kernel ``n K~`` (one buffer)."""
        col_max = self.amax(log_k, 1)
        buf = np.subtract(log_k, col_max)
        np.exp(buf, out=buf)
        g = np.where(valid, log_b - log_a - (np.log(buf.sum(1, keepdims=True)) + col_max)[:, 0, :], -np.inf)
        np.add(log_k, g[:, None, :], out=buf)
        row_max = self.amax(buf, 2)
        buf -= row_max
        np.exp(buf, out=buf)
        row_sum = buf.sum(2, keepdims=True)
        buf *= 1.0 / row_sum
        return log_a - (np.log(row_sum) + row_max)[:, :, 0], g, buf

    @staticmethod
    def transposed_kernel(kernel: np.ndarray, valid: np.ndarray, lengths: np.ndarray, n: int) -> np.ndarray:
        """``L_b K~^T`` (C-contiguous for BLAS) from ``kernel = n K~``, a row of ones per padded column."""
        out = np.empty((kernel.shape[0], kernel.shape[2], kernel.shape[1]), dtype=kernel.dtype)
        np.multiply(kernel.transpose(0, 2, 1), lengths[:, :, None] / n, out=out)
        if not valid.all():
            np.copyto(out, 1.0, where=~valid[:, :, None])
        return out

    @staticmethod
    def plan_from_scaling(kernel: np.ndarray, u: np.ndarray, v: np.ndarray, valid: np.ndarray, n: int) -> np.ndarray:
        """``diag(u) K~ diag(v)`` from ``kernel = n K~``, in place (the kernel is not needed after)."""
        v = np.where(valid[:, :, None], v, 0.0)
        kernel *= u * (1.0 / n)
        kernel *= v.transpose(0, 2, 1)
        return kernel

    @staticmethod
    def scaling_steps(kernel: np.ndarray, kernel_t: np.ndarray, u: np.ndarray, steps: int):
        """``steps`` iterations of ``v = 1 / (kernel_t u)``, ``u = 1 / (kernel v)``."""
        v = None
        for _ in range(steps):
            v = np.reciprocal(np.matmul(kernel_t, u))
            u = np.reciprocal(np.matmul(kernel, v))
        return u, v

    @staticmethod
    def all_in(x: np.ndarray, lo: float, hi: float) -> bool:
        """Whether every entry lies in ``(lo, hi)`` (False for NaN)."""
        return bool(lo < x.min() and x.max() < hi)


class _TorchSinkhorn:
    """The array operations of :func:`_sinkhorn` in torch, on any device (the interface of
    :class:`_NumpySinkhorn`).

    :param dtype: floating type of the costs
    :param device: device of the costs
    """

    def __init__(self, dtype: torch.dtype, device: torch.device) -> None:
        self.dtype, self.device = dtype, device

    @staticmethod
    def asarray(x: torch.Tensor) -> torch.Tensor:
        return x

    @staticmethod
    def to_torch(x: torch.Tensor) -> torch.Tensor:
        return x

    @staticmethod
    def where(cond: torch.Tensor, x, y) -> torch.Tensor:
        return torch.where(cond, x, y)

    @staticmethod
    def exp(x: torch.Tensor) -> torch.Tensor:
        return torch.exp(x)

    @staticmethod
    def log(x: torch.Tensor) -> torch.Tensor:
        return torch.log(x)

    def ones(self, shape: tuple[int, ...]) -> torch.Tensor:
        return torch.ones(shape, dtype=self.dtype, device=self.device)

    @staticmethod
    def amax(x: torch.Tensor, axis: int) -> torch.Tensor:
        """Maximum along ``axis`` (kept as a size-1 axis), 0 where a whole slice is ``-inf``."""
        mx = torch.amax(x, dim=axis, keepdim=True)
        return torch.where(mx > -np.inf, mx, 0.0)

    @staticmethod
    def lse(x: torch.Tensor, axis: int) -> torch.Tensor:
        """``log(sum(exp(x), axis))``."""
        return torch.logsumexp(x, dim=axis)

    @staticmethod
    def log_kernel(cost: torch.Tensor, valid: torch.Tensor, epsilon: float) -> torch.Tensor:
        """``-cost / epsilon``, ``-inf`` in padded columns."""
        return torch.where(valid[:, None, :], -cost / epsilon, -torch.inf)

    def first_iteration(
        self, log_k: torch.Tensor, valid: torch.Tensor, log_a: float, log_b: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Iteration 1 from ``u = a`` in the log domain: ``f``, ``g`` and the kernel ``n K~``."""
        col_max = self.amax(log_k, 1)
        col_lse = (torch.log(torch.exp(log_k - col_max).sum(1, keepdim=True)) + col_max)[:, 0, :]
        g = torch.where(valid, log_b - log_a - col_lse, -torch.inf)
        shifted = log_k + g[:, None, :]
        row_max = self.amax(shifted, 2)
        e2 = torch.exp(shifted - row_max)
        row_sum = e2.sum(2, keepdim=True)
        return log_a - (torch.log(row_sum) + row_max)[:, :, 0], g, e2.mul_(1.0 / row_sum)

    @staticmethod
    def transposed_kernel(kernel: torch.Tensor, valid: torch.Tensor, lengths: torch.Tensor, n: int) -> torch.Tensor:
        """``L_b K~^T`` (contiguous) from ``kernel = n K~``, a row of ones per padded column."""
        return torch.where(valid[:, :, None], kernel.transpose(1, 2) * (lengths[:, :, None] / n), 1.0).contiguous()

    @staticmethod
    def plan_from_scaling(
        kernel: torch.Tensor, u: torch.Tensor, v: torch.Tensor, valid: torch.Tensor, n: int
    ) -> torch.Tensor:
        """``diag(u) K~ diag(v)`` from ``kernel = n K~``."""
        v = torch.where(valid[:, :, None], v, 0.0)
        return kernel * (u * (1.0 / n)) * v.transpose(1, 2)

    @staticmethod
    def scaling_steps(kernel: torch.Tensor, kernel_t: torch.Tensor, u: torch.Tensor, steps: int):
        """``steps`` iterations of ``v = 1 / (kernel_t u)``, ``u = 1 / (kernel v)``."""
        v = None
        for _ in range(steps):
            v = torch.bmm(kernel_t, u).reciprocal_()
            u = torch.bmm(kernel, v).reciprocal_()
        return u, v

    @staticmethod
    def all_in(x: torch.Tensor, lo: float, hi: float) -> bool:
        """Whether every entry lies in ``(lo, hi)`` (False for NaN)."""
        return bool(lo < x.min().item() and x.max().item() < hi)


def _sinkhorn_backend(like: torch.Tensor, backend: str) -> _NumpySinkhorn | _TorchSinkhorn:
    """The backend for costs ``like``: ``"auto"`` is NumPy on CPU, torch elsewhere."""
    if backend not in ("auto", "numpy", "torch"):
        raise ValueError(f"Unknown Sinkhorn backend {backend!r}: use 'auto', 'numpy' or 'torch'.")
    if backend == "numpy" and like.device.type != "cpu":
        raise ValueError("The NumPy Sinkhorn backend needs CPU tensors; use backend='torch' on a GPU.")
    if backend == "numpy" or (backend == "auto" and like.device.type == "cpu"):
        return _NumpySinkhorn(like.dtype)
    return _TorchSinkhorn(like.dtype, like.device)


_SMALL_GEMM_FLOPS = 1e8  # below it (about 1-2 ms on one core) threads cost more than they give
_DIRECT_MAX_DIM = 512  # Euclidean costs of vectors up to this size come from explicit differences
_CHUNK_ELEMENTS = 1 << 21  # float64 temporaries of the explicit differences are kept below 16 MB


def cpu_matmul(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``x @ y`` on the CPU in the inputs' precision: small products on one NumPy/BLAS thread, large
    ones in torch (whose threads pay off only when there is enough work to share)."""
    if 2.0 * x.shape[0] * x.shape[1] * y.shape[1] < _SMALL_GEMM_FLOPS:
        with _BLAS.limit(limits=1, user_api="blas"):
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


def sinkhorn_log(
    cost: torch.Tensor,
    epsilon: float = 0.01,
    n_iters: int = 100,
    col_lengths: torch.Tensor | None = None,
    check_every: int = 10,
    backend: str = "auto",
) -> torch.Tensor:
    """Entropic OT plans with uniform marginals, numerically stable for any ``cost / epsilon``, batched.

    Runs exactly ``n_iters`` Sinkhorn-Knopp iterations (``v`` then ``u``, starting from ``u = 1/n``),
    so the result equals POT's ``ot.sinkhorn(a, b, C, epsilon, numItermax=n_iters, stopThr=0)`` in
    exact arithmetic, on log-potentials with absorption so that nothing under- or overflows; the
    maths (stabilisation, first iteration, padded columns) is in the docstring of :func:`_sinkhorn`.

    :param cost: costs of shape ``(B, n, m)`` or ``(n, m)``; padded columns may hold ``inf``
    :param epsilon: entropic regularisation (> 0)
    :param n_iters: number of Sinkhorn iterations (>= 1)
    :param col_lengths: optional ``(B,)`` number of valid (leading) columns of each cost matrix,
        for demos of different lengths padded to ``m``; the column marginal is uniform over them
    :param check_every: iterations between range checks of the scaling vectors
    :param backend: ``"numpy"`` (CPU only), ``"torch"`` (any device) or ``"auto"`` (NumPy on CPU)
    :return: transport plans of the same shape and type as ``cost``
    """
    if epsilon <= 0:
        raise ValueError(f"epsilon must be > 0, got {epsilon}.")
    if n_iters < 1:
        raise ValueError(f"n_iters must be >= 1, got {n_iters}.")
    squeeze = cost.dim() == 2
    if squeeze:
        cost = cost.unsqueeze(0)
    # -inf arithmetic of padded columns is intended; tiny mat-vecs run fastest on one BLAS thread
    blas = _BLAS.limit(limits=1, user_api="blas") if cost.device.type == "cpu" else contextlib.nullcontext()
    with np.errstate(divide="ignore", invalid="ignore"), blas:
        plan = _sinkhorn(cost, epsilon, n_iters, col_lengths, check_every, backend)
    return plan.squeeze(0) if squeeze else plan


def _sinkhorn(
    cost: torch.Tensor, epsilon: float, n_iters: int, col_lengths, check_every: int, backend: str
) -> torch.Tensor:
    r"""Stabilised Sinkhorn-Knopp on a batch ``(B, n, m)`` of costs (see :func:`sinkhorn_log`).

    **Iteration** (Sinkhorn-Knopp, [1]_): with :math:`K = e^{-C/\varepsilon}`, :math:`a = \mathbf 1_n / n`
    and :math:`b = \mathbf 1_{L} / L` on the :math:`L` valid columns, start from
    :math:`u^{(0)} = \mathbf 1_n / n` and repeat :math:`n_{iters}` times

    .. math::
        v^{(l+1)} = \frac{b}{K^\top u^{(l)}}, \qquad u^{(l+1)} = \frac{a}{K v^{(l+1)}},

    the plan being :math:`P = \operatorname{diag}(u) K \operatorname{diag}(v)` (the order and start
    of POT's ``ot.sinkhorn``; [3]_ section 4.2).

    **Log-domain stabilisation with absorption** ([2]_; [3]_ section 4.4; POT's ``sinkhorn_stabilized``):
    write :math:`u = e^{f} \tilde u`, :math:`v = e^{g} \tilde v` with log-potentials :math:`f, g` and
    the stabilised kernel :math:`\tilde K_{ij} = e^{-C_{ij}/\varepsilon + f_i + g_j}`; the same
    iteration on :math:`\tilde u, \tilde v` and :math:`\tilde K`, from :math:`\tilde u = \tilde v = 1`,
    gives the same :math:`u, v`. The marginals are folded into the kernels, ``kernel`` :math:`= n \tilde K`
    and ``kernel_t`` :math:`= L \tilde K^\top`, so that a step is two batched mat-vecs and reciprocals,
    :math:`\tilde v = 1 / (L \tilde K^\top \tilde u)`, :math:`\tilde u = 1 / (n \tilde K \tilde v)`.
    After every block of ``check_every`` steps, if some entry of :math:`\tilde u, \tilde v` left
    :math:`(1/\tau, \tau)` (:math:`\tau = 10^{50}` in float64, :math:`10^{12}` in float32), the scalings
    of the block before are absorbed, :math:`f \leftarrow f + \log \tilde u`,
    :math:`g \leftarrow g + \log \tilde v`, :math:`\tilde K` is rebuilt, :math:`\tilde u = \tilde v = 1`,
    and the block is redone. If even a freshly rebuilt kernel leaves the range, the block runs as
    exact log-sum-exp updates, :math:`g_j = \log b_j - \operatorname{LSE}_i(-C_{ij}/\varepsilon + f_i)`,
    :math:`f_i = \log a_i - \operatorname{LSE}_j(-C_{ij}/\varepsilon + g_j)`. Nothing under- or
    overflows, whatever :math:`C / \varepsilon` (:math:`e^{-200}` for a cosine cost of 2 at
    :math:`\varepsilon = 0.01`).

    **First iteration**: from :math:`u^{(0)} = a`, iteration 1 is computed exactly in the log domain,
    :math:`g_j = \log b_j - \log a - \operatorname{LSE}_i(-C_{ij}/\varepsilon)` and
    :math:`f_i = \log a - \operatorname{LSE}_j(-C_{ij}/\varepsilon + g_j)`; the exponentials of the
    second log-sum-exp, divided by their row sums, are exactly :math:`n \tilde K` for these
    :math:`f, g`, so the scaling phase starts without another exponential.

    **Padded columns** (demos shorter than the longest, ``col_lengths``): :math:`-C/\varepsilon`
    and :math:`g` are :math:`-\infty` there, so the columns of :math:`\tilde K` are zero and stay out
    of :math:`\tilde K \tilde v` and of the plan; their rows of ``kernel_t`` are ones instead, so
    their :math:`\tilde v` stays finite (and is set to 0 in the plan).

    The plan is :math:`\operatorname{diag}(\tilde u)\, \tilde K \operatorname{diag}(\tilde v)` after a
    scaling block, or :math:`e^{-C/\varepsilon + f + g}` after a log-domain block.

    :param cost: ``(B, n, m)`` costs
    :param epsilon: entropic regularisation
    :param n_iters: number of iterations
    :param col_lengths: ``(B,)`` valid columns per matrix, or None for all ``m``
    :param check_every: iterations per block between range checks
    :param backend: ``"auto"``, ``"numpy"`` or ``"torch"``
    :return: ``(B, n, m)`` plans

    References
    ----------
    .. [1] M. Cuturi. Sinkhorn Distances: Lightspeed Computation of Optimal Transport. Advances in
       Neural Information Processing Systems (NeurIPS) 26, 2013.
    .. [2] B. Schmitzer. Stabilized Sparse Scaling Algorithms for Entropy Regularized Transport
       Problems. SIAM Journal on Scientific Computing 41(3), A1443-A1481, 2019.
    .. [3] G. Peyré and M. Cuturi. Computational Optimal Transport. Foundations and Trends in Machine
       Learning 11(5-6), 355-607, 2019.
    """
    batch, n, m = cost.shape
    if col_lengths is None:
        col_lengths = torch.full((batch,), m)
    col_lengths = torch.as_tensor(col_lengths, device=cost.device)
    ops = _sinkhorn_backend(cost, backend)
    valid_t = torch.arange(m, device=cost.device).unsqueeze(0) < col_lengths.unsqueeze(1)  # (B, m)
    valid = ops.asarray(valid_t)
    lengths = ops.asarray(col_lengths.to(cost.dtype)).reshape(-1, 1)
    log_k = ops.log_kernel(cost, valid, epsilon)
    log_a = -float(np.log(n))
    log_b = ops.where(valid, -ops.log(lengths), -np.inf)  # (B, m)
    bound = 1e50 if cost.dtype == torch.float64 else 1e12

    def log_step(f, g):
        g = ops.where(valid, log_b - ops.lse(log_k + f[:, :, None], 1), -np.inf)
        f = log_a - ops.lse(log_k + g[:, None, :], 2)
        return f, g

    def absorb(f, g, u, v):
        return f + ops.log(u[:, :, 0]), ops.where(valid, g + ops.log(v[:, :, 0]), -np.inf)

    f, g, kernel = ops.first_iteration(log_k, valid, log_a, log_b)  # exact iteration 1, two exponentials
    done, plan = 1, None
    while done < n_iters:
        if kernel is None:
            kernel = ops.exp(log_k + f[:, :, None] + g[:, None, :]) * n
        kernel_t = ops.transposed_kernel(kernel, valid, lengths, n)
        u, v = ops.ones((batch, n, 1)), ops.ones((batch, m, 1))
        fresh, finished = True, True
        while done < n_iters:
            steps = min(check_every, n_iters - done)
            nu, nv = ops.scaling_steps(kernel, kernel_t, u, steps)
            if ops.all_in(nu, 1.0 / bound, bound) and ops.all_in(nv, 1.0 / bound, bound):
                u, v, done, fresh = nu, nv, done + steps, False
                continue
            finished = False
            if fresh:  # even a freshly rebuilt kernel leaves the safe range: exact log-domain block
                for _ in range(steps):
                    f, g = log_step(f, g)
                done += steps
            else:  # fold the progress so far into the potentials, rebuild, redo this block
                f, g = absorb(f, g, u, v)
            break
        if finished:  # no further exponential
            plan = ops.plan_from_scaling(kernel, u, v, valid, n)
        kernel = None
    if plan is None:
        plan = ops.exp(log_k + f[:, :, None] + g[:, None, :])
    return ops.to_torch(plan)


def pad_demos(features: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack demos of different lengths into ``(N, L, d)`` (zero padded) and their lengths ``(N,)``."""
    lengths = torch.tensor([len(f) for f in features], dtype=torch.long)
    out = features[0].new_zeros((len(features), int(lengths.max()), features[0].shape[-1]))
    for i, f in enumerate(features):
        out[i, : len(f)] = f
    return out, lengths


@dataclass
class OTResult:
    """Output of :meth:`OTRewarder.compute` for one episode.

    :param frame_rewards: unscaled reward of every frame against the matched demo, ``(n,)``
    :param demo_index: index of the matched demo (largest total reward)
    :param demo_scores: total unscaled reward against each demo, ``(N,)``
    :param costs: episode x demo costs, float64 ``(N, n, L)``, ``inf`` in padded demo columns
    """

    frame_rewards: np.ndarray
    demo_index: int
    demo_scores: np.ndarray
    costs: np.ndarray


class OTRewarder:
    """Per-frame OT proxy rewards of an episode against a fixed set of demos, in one batched call.

    :param demo_features: one ``(T_i, d)`` array or tensor per demo (lengths may differ)
    :param metric: ``"euclidean"`` (default, as ``ProgressRecognizer`` and ``ADSRewardWrapper``'s ``"auto"``
        on state vectors) or ``"cosine"`` (``"auto"``'s choice for encoder features)
    :param epsilon: entropic regularisation of Sinkhorn (reference: 0.01)
    :param n_iters: Sinkhorn iterations (reference: 100)
    :param device: torch device for costs and Sinkhorn
    :param dtype: floating type of the Sinkhorn iterations (float64 keeps POT-level agreement)

    Example::

        >>> import numpy as np
        >>> t = np.linspace(0.0, 1.0, 5)[:, None]
        >>> rewarder = OTRewarder([np.hstack([t, t]), np.hstack([t, -t])], metric="euclidean")
        >>> result = rewarder.compute(np.hstack([t, t]) + 0.01)  # follows demo 0, 0.01 off in x and y
        >>> result.demo_index, len(result.frame_rewards), result.costs.shape, result.costs.dtype
        (0, 5, (2, 5, 5), dtype('float64'))
        >>> round(float(result.frame_rewards.sum()), 4)  # frame i matched to frame i: -5 * sqrt(2) * 0.01 / 5
        -0.0141
    """

    def __init__(
        self,
        demo_features: Sequence[np.ndarray | torch.Tensor],
        metric: Metric = "euclidean",
        epsilon: float = 0.01,
        n_iters: int = 100,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
    ) -> None:
        check_metric(metric)
        if len(demo_features) == 0:
            raise ValueError("No demo features: pass at least one demo.")
        if epsilon <= 0 or n_iters < 1:
            raise ValueError(f"Need epsilon > 0 and n_iters >= 1, got epsilon={epsilon}, n_iters={n_iters}.")
        self.metric: Metric = metric
        self.epsilon = float(epsilon)
        self.n_iters = int(n_iters)
        self.device = torch.device(device)
        self.dtype = dtype
        feats = [torch.as_tensor(np.asarray(f, dtype=np.float32)).reshape(len(f), -1) for f in demo_features]
        dims = {f.shape[1] for f in feats}
        if len(dims) != 1:
            raise ValueError(f"Demo features have different dimensions {sorted(dims)}: encode all demos alike.")
        demos, lengths = pad_demos(feats)
        self.demo_features = demos.to(self.device)  # (N, L, d), float32
        self.demo_lengths = lengths.to(self.device)
        self.feature_dim = int(demos.shape[-1])
        # one copy of the demo features (float32); costs are computed from it in float64 (pairwise_costs)
        self._flat = self.demo_features.reshape(-1, self.feature_dim)  # (N*L, d) view
        pad = (torch.arange(demos.shape[1]) >= lengths.unsqueeze(1)).unsqueeze(1).numpy()  # (N, 1, L)
        self._pad = pad if pad.any() else None  # padded demo columns (demos shorter than the longest)

    def demo_feature_list(self) -> list[torch.Tensor]:
        """Each demo's ``(T_i, d)`` float32 features, as views of the rewarder's one copy."""
        return [self.demo_features[i, :n] for i, n in enumerate(self.demo_lengths.tolist())]

    @property
    def num_demos(self) -> int:
        return int(self.demo_features.shape[0])

    def costs(self, features: np.ndarray | torch.Tensor, pad_value: float = np.inf) -> torch.Tensor:
        """Cost matrices ``(N, n, L)`` of an episode's ``(n, d)`` features against every demo.

        :param features: ``(n, d)`` episode features
        :param pad_value: value in the columns past each demo's length
        """
        x = torch.as_tensor(features, dtype=torch.float32, device=self.device).reshape(len(features), -1)
        if x.shape[1] != self.feature_dim:
            raise ValueError(
                f"Episode features have dimension {x.shape[1]}, demos {self.feature_dim}: "
                "use the same encoder and observation type for both."
            )
        n, (num, length) = len(x), self.demo_features.shape[:2]
        if self.device.type == "cpu":
            c = pairwise_costs(x.numpy(), self._flat.numpy(), self.metric)  # (n, N*L) float64
            c = np.ascontiguousarray(c.reshape(n, num, length).transpose(1, 0, 2))
            if self._pad is not None:
                np.copyto(c, pad_value, where=np.broadcast_to(self._pad, c.shape))
            return torch.from_numpy(c if self.dtype == torch.float64 else c.astype(np.float32))
        c = torch_pairwise_costs(x, self._flat, self.metric).to(self.dtype)
        pad = (torch.arange(length, device=self.device) >= self.demo_lengths.unsqueeze(1)).unsqueeze(1)
        return c.view(n, num, length).transpose(0, 1).masked_fill(pad, pad_value)

    @torch.no_grad()
    def compute(self, features: np.ndarray | torch.Tensor) -> OTResult:
        """OT rewards of an episode's frames against the closest demo.

        :param features: ``(n, d)`` features of the episode's frames (n >= 1)
        :return: :class:`OTResult` with unscaled rewards
        """
        if len(features) < 1:
            raise ValueError("An episode needs at least one frame to be rewarded.")
        c = self.costs(features, pad_value=0.0)  # Sinkhorn masks padded columns by the demo lengths
        plan = sinkhorn_log(c, self.epsilon, self.n_iters, self.demo_lengths)
        c, plan = c.cpu().numpy(), plan.cpu().numpy()
        per_frame = -np.einsum("bij,bij->bi", c, plan)  # (N, n): one fused pass
        scores = per_frame.sum(-1)
        best = int(np.argmax(scores))
        costs = c.astype(np.float64)
        if self._pad is not None:
            np.copyto(costs, np.inf, where=np.broadcast_to(self._pad, costs.shape))
        return OTResult(frame_rewards=per_frame[best], demo_index=best, demo_scores=scores, costs=costs)
