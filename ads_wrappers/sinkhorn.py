"""Batched entropic optimal transport: Sinkhorn-Knopp, stabilised by absorption into log-potentials.

:func:`sinkhorn_stabilized` runs on NumPy arrays for CPU tensors and on torch tensors elsewhere
(:class:`_NumpySinkhorn`, :class:`_TorchSinkhorn`: the same array operations, two libraries).
"""

from __future__ import annotations

import contextlib
from typing import Any, Protocol, TypeVar

import numpy as np
import torch

from ads_wrappers.costs import one_blas_thread

A = TypeVar("A", np.ndarray, torch.Tensor)


class _Backend(Protocol[A]):
    """The array operations :func:`_sinkhorn` uses, on arrays ``A`` of one library (NumPy or torch)."""

    def asarray(self, x: torch.Tensor) -> A: ...

    def to_torch(self, x: A) -> torch.Tensor: ...

    def where(self, cond: A, x: A | float, y: A | float) -> A: ...

    def exp(self, x: A) -> A: ...

    def log(self, x: A) -> A: ...

    def ones(self, shape: tuple[int, ...]) -> A: ...

    def lse(self, x: A, axis: int) -> A: ...

    def log_kernel(self, cost: torch.Tensor, valid: A, epsilon: float) -> A: ...

    def first_iteration(self, log_k: A, valid: A, log_a: float, log_b: A) -> tuple[A, A, A]: ...

    def transposed_kernel(self, kernel: A, valid: A, lengths: A, n: int) -> A: ...

    def plan_from_scaling(self, kernel: A, u: A, v: A, valid: A, n: int) -> A: ...

    def scaling_steps(self, kernel: A, kernel_t: A, u: A, steps: int) -> tuple[A, A | None]: ...

    def all_in(self, x: A, lo: float, hi: float) -> bool: ...


class _NumpySinkhorn:
    """The array operations of :func:`_sinkhorn` in NumPy, for CPU tensors.

    On CPU the iteration runs in NumPy (with single-threaded BLAS, set by :func:`sinkhorn_stabilized`):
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
    def where(cond: np.ndarray, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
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
    def scaling_steps(
        kernel: np.ndarray, kernel_t: np.ndarray, u: np.ndarray, steps: int
    ) -> tuple[np.ndarray, np.ndarray | None]:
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
    def where(cond: torch.Tensor, x: torch.Tensor | float, y: torch.Tensor | float) -> torch.Tensor:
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
    def scaling_steps(
        kernel: torch.Tensor, kernel_t: torch.Tensor, u: torch.Tensor, steps: int
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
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


def _sinkhorn_backend(like: torch.Tensor, backend: str) -> _Backend[Any]:
    """The backend for costs ``like`` (its arrays NumPy or torch): ``"auto"`` is NumPy on CPU, torch elsewhere."""
    if backend not in ("auto", "numpy", "torch"):
        raise ValueError(f"Unknown Sinkhorn backend {backend!r}: use 'auto', 'numpy' or 'torch'.")
    if backend == "numpy" and like.device.type != "cpu":
        raise ValueError("The NumPy Sinkhorn backend needs CPU tensors; use backend='torch' on a GPU.")
    if backend == "numpy" or (backend == "auto" and like.device.type == "cpu"):
        return _NumpySinkhorn(like.dtype)
    return _TorchSinkhorn(like.dtype, like.device)


def sinkhorn_stabilized(
    cost: torch.Tensor,
    epsilon: float = 0.01,
    n_iters: int = 100,
    col_lengths: torch.Tensor | None = None,
    check_every: int = 10,
    backend: str = "auto",
) -> torch.Tensor:
    r"""Entropic OT plans with uniform marginals by stabilised Sinkhorn-Knopp, batched.

    Schmitzer's stabilised scaling algorithm ([2]_; the method of POT's
    ``ot.sinkhorn(..., method="sinkhorn_stabilized")``, with range checks every ``check_every``
    iterations): Sinkhorn-Knopp scaling iterations whose scalings are absorbed into log-potentials
    when they leave a safe range. It is not the pure log-domain iteration of POT's
    ``method="sinkhorn_log"``: log-sum-exp updates run only for blocks that even a freshly absorbed
    kernel cannot keep in range. It runs exactly ``n_iters`` iterations, with no stopping threshold,
    so the plans equal POT's ``ot.sinkhorn(a, b, C, epsilon, numItermax=n_iters, stopThr=0)`` in
    exact arithmetic, for any ``cost / epsilon``: nothing under- or overflows.

    **Iteration** (Sinkhorn-Knopp, [1]_): with :math:`K = e^{-C/\varepsilon}`, :math:`a = \mathbf 1_n / n`
    and :math:`b = \mathbf 1_{L} / L` on the :math:`L` valid columns, start from
    :math:`u^{(0)} = \mathbf 1_n / n` and repeat :math:`n_{iters}` times

    .. math::
        v^{(l+1)} = \frac{b}{K^\top u^{(l)}}, \qquad u^{(l+1)} = \frac{a}{K v^{(l+1)}},

    the plan being :math:`P = \operatorname{diag}(u) K \operatorname{diag}(v)` (the order and start
    of POT's ``ot.sinkhorn``; [3]_ section 4.2).

    **Stabilisation by absorption** ([2]_; [3]_ section 4.4; POT's ``sinkhorn_stabilized``):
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

    :param cost: costs of shape ``(B, n, m)`` or ``(n, m)``; padded columns may hold ``inf``
    :param epsilon: entropic regularisation :math:`\varepsilon` (> 0)
    :param n_iters: number of Sinkhorn iterations (>= 1)
    :param col_lengths: optional ``(B,)`` number of valid (leading) columns of each cost matrix,
        for demos of different lengths padded to ``m``; the column marginal is uniform over them
    :param check_every: iterations per block between range checks of the scaling vectors
    :param backend: ``"numpy"`` (CPU only), ``"torch"`` (any device) or ``"auto"`` (NumPy on CPU)
    :return: transport plans of the same shape and type as ``cost``

    Examples
    --------
    >>> import torch
    >>> cost = torch.tensor([[0.0, 1.0], [1.0, 0.0]], dtype=torch.float64)
    >>> sinkhorn_stabilized(cost, epsilon=1.0).numpy().round(8)  # as POT's ot.sinkhorn(a, b, cost, 1)
    array([[0.36552929, 0.13447071],
           [0.13447071, 0.36552929]])
    >>> plan = sinkhorn_stabilized(cost * 2, epsilon=0.01)  # exp(-200): a plain kernel would underflow
    >>> plan.numpy().round(8), float(plan.sum())
    (array([[0.5, 0. ],
           [0. , 0.5]]), 1.0)
    >>> padded = torch.tensor([[[0.0, 1.0, 0.0]], [[0.5, 0.0, 0.0]]], dtype=torch.float64)  # (B=2, n=1, m=3)
    >>> sinkhorn_stabilized(padded, epsilon=1.0, col_lengths=torch.tensor([3, 1])).numpy().round(4)
    array([[[0.3333, 0.3333, 0.3333]],
    <BLANKLINE>
           [[1.    , 0.    , 0.    ]]])

    References
    ----------
    .. [1] M. Cuturi. Sinkhorn Distances: Lightspeed Computation of Optimal Transport. Advances in
       Neural Information Processing Systems (NeurIPS) 26, 2013.
    .. [2] B. Schmitzer. Stabilized Sparse Scaling Algorithms for Entropy Regularized Transport
       Problems. SIAM Journal on Scientific Computing 41(3), A1443-A1481, 2019.
    .. [3] G. Peyré and M. Cuturi. Computational Optimal Transport. Foundations and Trends in Machine
       Learning 11(5-6), 355-607, 2019.
    """
    if epsilon <= 0:
        raise ValueError(f"epsilon must be > 0, got {epsilon}.")
    if n_iters < 1:
        raise ValueError(f"n_iters must be >= 1, got {n_iters}.")
    squeeze = cost.dim() == 2
    if squeeze:
        cost = cost.unsqueeze(0)
    # -inf arithmetic of padded columns is intended; tiny mat-vecs run fastest on one BLAS thread
    blas = one_blas_thread() if cost.device.type == "cpu" else contextlib.nullcontext()
    with np.errstate(divide="ignore", invalid="ignore"), blas:
        plan = _sinkhorn(cost, epsilon, n_iters, col_lengths, check_every, backend)
    return plan.squeeze(0) if squeeze else plan


def _sinkhorn(
    cost: torch.Tensor,
    epsilon: float,
    n_iters: int,
    col_lengths: torch.Tensor | None,
    check_every: int,
    backend: str,
) -> torch.Tensor:
    """:func:`sinkhorn_stabilized` on a batch ``(B, n, m)`` of costs (the maths is in its docstring).

    :param cost: ``(B, n, m)`` costs
    :param epsilon: entropic regularisation
    :param n_iters: number of iterations
    :param col_lengths: ``(B,)`` valid columns per matrix, or None for all ``m``
    :param check_every: iterations per block between range checks
    :param backend: ``"auto"``, ``"numpy"`` or ``"torch"``
    :return: ``(B, n, m)`` plans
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
