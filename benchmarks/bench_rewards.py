"""Speed of OT relabelling and of the progress recognizer against naive references.

Rows (identical inputs for both sides, results checked to agree; the slow references are in
``benchmarks/naive.py``):

* relabel one episode (89 frames, 10 demos of 89 frames) at feature dims 39 (state, Euclidean),
  2048 and 100352 (ResNet-50 layer4 at 224 px, cosine): ``OTRewarder.compute``, the pipeline training
  runs (one batched cost product, then the ``OTReward`` source's one batched stabilised Sinkhorn, as
  ``ADSRewardWrapper.relabel``) vs one POT ``ot.sinkhorn`` call per demo on per-demo
  float64 cost matrices, and (d = 39, 2048) vs POT's own batched solver
  ``ot.batch.solve_batch(..., method="log_sinkhorn", max_iter=100, tol=0)`` on NumPy arrays and on
  torch tensors (float64, solved on the transposed costs so that its iteration order is ours);
* one recognizer update (reference rule, 10 evaluation episodes x 10 demos, up to 5 increments)
  vs the O(n^2) LIS double loop of the reference code;
* the recognizer's start-up table (all prefix lengths, all ordered demo pairs) vs the naive
  O(N^2 T^3) loops.

Usage::

    python -m benchmarks.bench_rewards [--quick] [--out benchmarks/results/bench_rewards.json]
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import ot as pot
import ot.batch as pot_batch
import torch

from ads_wrappers.atomic import atomic_write_json
from ads_wrappers.costs import pairwise_costs
from ads_wrappers.ot import OTRewarder
from ads_wrappers.progress import ProgressRecognizer
from benchmarks.common import best_time, machine_info, print_table
from benchmarks.naive import naive_reference_table, naive_update, per_demo_pot_relabel

T, N_DEMOS, N_EVAL = 88, 10, 10


def pot_batch_relabel(episode, demos, metric: str) -> tuple[int, np.ndarray]:
    """POT's own batched solver: ``ot.batch.solve_batch(..., method="log_sinkhorn")``, 100 iterations.

    :param episode: ``(n, d)`` features, a NumPy array or a torch tensor (POT picks its backend)
    :param demos: ``(N, m, d)`` demo features of the same type
    :param metric: ``"euclidean"`` (``ot.batch.dist_batch``) or ``"cosine"`` (unit rows, batched product)
    """
    if isinstance(episode, torch.Tensor):
        x = episode[None].expand(len(demos), -1, -1)
    else:
        x = np.broadcast_to(episode[None], (len(demos), *episode.shape))
    if metric == "euclidean":
        cost = pot_batch.dist_batch(x, demos, metric="euclidean")
    else:
        nx = pot.backend.get_backend(x, demos)
        xn = x / nx.sqrt((x * x).sum(-1, keepdims=True))
        yn = demos / nx.sqrt((demos * demos).sum(-1, keepdims=True))
        cost = 1.0 - nx.einsum("bik,bjk->bij", xn, yn)
    # solve_batch updates u (rows) first, from v = 1; on the transposed problem (demo frames as rows) that
    # is the order of ot.sinkhorn and of ours (v first, from u = 1/n), so the plans agree to rounding
    cost_t = cost.transpose(1, 2) if isinstance(cost, torch.Tensor) else cost.transpose(0, 2, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plan_t = pot_batch.solve_batch(cost_t, 0.01, max_iter=100, tol=0.0, method="log_sinkhorn", grad="detach").plan
    rewards = -(cost_t * plan_t).sum(-2)  # (N, n): sum over the demo frames
    if isinstance(rewards, torch.Tensor):
        rewards = rewards.numpy()
    best = int(np.argmax(rewards.sum(-1)))
    return best, rewards[best]


def make_trajectories(rng: np.random.Generator, dim: int, n: int, step: float, noise: float) -> list[np.ndarray]:
    """``n`` noisy copies of one random-walk trajectory of ``T + 1`` frames."""
    base = np.cumsum(step * rng.normal(size=(T + 1, dim)), axis=0).astype(np.float32)
    return [base + noise * rng.normal(size=base.shape).astype(np.float32) for _ in range(n)]


def bench_relabel(dim: int, repeats: int, rng: np.random.Generator) -> list[dict]:
    if dim == 39:  # Meta-World-like state vectors: coordinates of order 1, moving ~0.01-0.05 a step
        metric, demos = "euclidean", make_trajectories(rng, dim, N_DEMOS, step=0.01, noise=0.02)
        episode = demos[3] + 0.05 * rng.normal(size=demos[3].shape).astype(np.float32)
    else:  # non-negative (ReLU) image features
        metric = "cosine"
        demos = [np.abs(d) for d in make_trajectories(rng, dim, N_DEMOS, step=0.1, noise=0.5)]
        episode = np.abs(demos[3] + rng.normal(size=demos[3].shape).astype(np.float32))
    episode = torch.from_numpy(episode)
    rewarder = OTRewarder(demos, metric=metric)
    demo_tensors = [torch.from_numpy(d) for d in demos]
    fast_t, fast = best_time(lambda: rewarder.compute(episode), repeats, min_time=0.5 if dim < 100352 else 0.0)
    naive_t, (best, naive_r) = best_time(lambda: per_demo_pot_relabel(episode, demo_tensors, metric), repeats)
    rows = [_relabel_row(f"relabel d={dim}: per-demo POT loop", fast_t, fast, naive_t, best, naive_r)]
    if dim < 100352:  # POT's batched solver: one (N, n, m) problem, float64 like ours
        stacked = np.stack(demos).astype(np.float64)
        ep64 = episode.numpy().astype(np.float64)
        inputs = {"numpy": (ep64, stacked), "torch": (torch.from_numpy(ep64), torch.from_numpy(stacked))}
        for backend, args in inputs.items():
            batch_t, (best, batch_r) = best_time(lambda a=args: pot_batch_relabel(*a, metric), max(1, repeats // 3))
            rows.append(
                _relabel_row(f"relabel d={dim}: POT solve_batch ({backend})", fast_t, fast, batch_t, best, batch_r)
            )
    return rows


def _relabel_row(case: str, fast_t: float, fast, naive_t: float, best: int, naive_r: np.ndarray) -> dict:
    """One table row; results agree when the matched demo is the same and rewards match to 1e-6."""
    rel_err = float(np.abs(fast.frame_rewards - naive_r).max() / np.abs(naive_r).max())
    agree = fast.demo_index == best and rel_err < 1e-6
    return {
        "case": case,
        "fast_s": fast_t,
        "naive_s": naive_t,
        "speedup": naive_t / fast_t,
        "agree": bool(agree),
        "max_rel_err": rel_err,
    }


def bench_recognizer(repeats: int, rng: np.random.Generator) -> list[dict]:
    demos = make_trajectories(rng, 39, N_DEMOS, step=1.0, noise=0.3)
    flat = np.concatenate(demos)
    t1 = T + 1
    demo_costs = pairwise_costs(flat, flat, "euclidean").reshape(N_DEMOS, t1, N_DEMOS, t1)  # the recognizer's
    demo_costs = demo_costs.transpose(0, 2, 1, 3)
    table_fast_t, rec = best_time(lambda: ProgressRecognizer(demos), repeats)
    table_naive_t, ref = best_time(lambda: naive_reference_table(demo_costs), 1)
    rows = [
        {
            "case": "recognizer start-up table",
            "fast_s": table_fast_t,
            "naive_s": table_naive_t,
            "speedup": table_naive_t / table_fast_t,
            "agree": bool(np.array_equal(rec.ref_scores, ref)),
        }
    ]
    episodes = [demos[i % N_DEMOS] + 0.2 * rng.normal(size=demos[0].shape).astype(np.float32) for i in range(N_EVAL)]
    costs = [pairwise_costs(e, flat, "euclidean").reshape(t1, N_DEMOS, t1).transpose(1, 0, 2) for e in episodes]
    for start_k in (rec.k, T // 2):  # at the start of training (int(0.2 T)) and half-way

        def fast_update(k: int = start_k) -> int:
            rec.k = k
            return rec.update(costs)

        upd_fast_t, k_fast = best_time(fast_update, repeats, min_time=0.5)  # sub-ms: many repeats
        naive = lambda k=start_k: naive_update(k, rec.max_k, ref, costs)  # noqa: E731
        upd_naive_t, k_naive = best_time(naive, max(1, repeats // 3))
        rows.append(
            {
                "case": f"recognizer update (k {start_k}->{k_fast})",
                "fast_s": upd_fast_t,
                "naive_s": upd_naive_t,
                "speedup": upd_naive_t / upd_fast_t,
                "agree": bool(k_fast == k_naive),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer repeats, skip d=100352")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_rewards.json"))
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    repeats = 3 if args.quick else 10
    dims = [39, 2048] if args.quick else [39, 2048, 100352]
    rows = [row for d in dims for row in bench_relabel(d, repeats if d < 100352 else 3, rng)]
    rows += bench_recognizer(repeats, rng)
    table = print_table(
        ["case", "ours (ms)", "reference (ms)", "speed-up", "results agree", "max rel. err"],
        [
            [
                r["case"],
                r["fast_s"] * 1e3,
                r["naive_s"] * 1e3,
                f"{r['speedup']:.1f}x",
                r["agree"],
                f"{r['max_rel_err']:.1e}" if "max_rel_err" in r else "-",
            ]
            for r in rows
        ],
    )
    payload = {"rows": rows, "table": table, "machine": machine_info(), "T": T, "num_demos": N_DEMOS}
    atomic_write_json(args.out, payload)
    return payload


if __name__ == "__main__":
    main()
