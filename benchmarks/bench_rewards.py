"""Speed of OT relabelling and of the progress recognizer against naive references.

Rows (identical inputs for both sides, results checked to agree):

* relabel one episode (T = 88 frames, 10 demos) at feature dims 39 (state), 2048 and 100352
  (ResNet-50 layer4 at 224 px): ``OTRewarder.compute`` (one batched cost product, one batched
  stabilised Sinkhorn) vs one POT ``ot.sinkhorn`` call per demo on per-demo cost matrices;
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
import torch

from ads_wrappers.ot import OTRewarder, cost_matrix
from ads_wrappers.progress import ProgressRecognizer
from benchmarks.common import best_time, machine_info, print_table, write_json_atomic
from tests.test_lis import quadratic_lis

T, N_DEMOS, N_EVAL = 88, 10, 10


def per_demo_pot_relabel(episode: torch.Tensor, demos: list[torch.Tensor], metric: str) -> tuple[int, np.ndarray]:
    """The straightforward implementation: one cost matrix and one POT Sinkhorn call per demo."""
    best, best_rewards = -1, None
    for k, demo in enumerate(demos):
        c = cost_matrix(episode, demo, metric).double().numpy()
        n, m = c.shape
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            plan = pot.sinkhorn(np.full(n, 1 / n), np.full(m, 1 / m), c, 0.01, numItermax=100, stopThr=0.0)
        r = -(c * plan).sum(1)
        if best_rewards is None or r.sum() > best_rewards.sum():
            best, best_rewards = k, r
    return best, best_rewards


def naive_score(cost: np.ndarray, k: int) -> int:
    return quadratic_lis(list(np.argmin(cost[:k, :k], axis=1)))


def naive_reference_table(demo_costs: np.ndarray) -> np.ndarray:
    """Median over ordered demo pairs of the LIS score of every prefix length: O(N^2 T^3)."""
    n, _, t, _ = demo_costs.shape
    return np.array(
        [np.median([naive_score(demo_costs[a, b], k) for a in range(n) for b in range(n) if a != b])
         for k in range(1, t + 1)]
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


def make_trajectories(rng: np.random.Generator, dim: int, n: int, step: float, noise: float) -> list[np.ndarray]:
    """``n`` noisy copies of one random-walk trajectory of ``T + 1`` frames."""
    base = np.cumsum(step * rng.normal(size=(T + 1, dim)), axis=0).astype(np.float32)
    return [base + noise * rng.normal(size=base.shape).astype(np.float32) for _ in range(n)]


def bench_relabel(dim: int, repeats: int, rng: np.random.Generator) -> dict:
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
    rel_err = float(np.abs(fast.frame_rewards - naive_r).max() / np.abs(naive_r).max())
    agree = fast.demo_index == best and rel_err < 1e-5
    return {"case": f"relabel d={dim}", "fast_s": fast_t, "naive_s": naive_t, "speedup": naive_t / fast_t,
            "agree": bool(agree), "max_rel_err": rel_err}


def bench_recognizer(repeats: int, rng: np.random.Generator) -> list[dict]:
    demos = make_trajectories(rng, 39, N_DEMOS, step=1.0, noise=0.3)
    flat = torch.from_numpy(np.concatenate(demos))
    t1 = T + 1
    demo_costs = cost_matrix(flat, flat, "euclidean").double().numpy().reshape(N_DEMOS, t1, N_DEMOS, t1)
    demo_costs = demo_costs.transpose(0, 2, 1, 3)
    table_fast_t, rec = best_time(lambda: ProgressRecognizer(demos), repeats)
    table_naive_t, ref = best_time(lambda: naive_reference_table(demo_costs), 1)
    rows = [{"case": "recognizer start-up table", "fast_s": table_fast_t, "naive_s": table_naive_t,
             "speedup": table_naive_t / table_fast_t, "agree": bool(np.array_equal(rec.ref_scores, ref))}]
    episodes = [demos[i % N_DEMOS] + 0.2 * rng.normal(size=demos[0].shape).astype(np.float32) for i in range(N_EVAL)]
    stacked = torch.from_numpy(np.stack(demos))
    costs = [cost_matrix(torch.from_numpy(e).unsqueeze(0), stacked, "euclidean").double().numpy() for e in episodes]
    for start_k in (rec.k, T // 2):  # at the start of training (int(0.2 T)) and half-way

        def fast_update(k: int = start_k) -> int:
            rec.k = k
            return rec.update(costs)

        upd_fast_t, k_fast = best_time(fast_update, repeats, min_time=0.5)  # sub-ms: many repeats
        naive = lambda k=start_k: naive_update(k, rec.horizon, ref, costs)  # noqa: E731
        upd_naive_t, k_naive = best_time(naive, max(1, repeats // 3))
        rows.append({"case": f"recognizer update (k {start_k}->{k_fast})", "fast_s": upd_fast_t,
                     "naive_s": upd_naive_t, "speedup": upd_naive_t / upd_fast_t, "agree": bool(k_fast == k_naive)})
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer repeats, skip d=100352")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_rewards.json"))
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    repeats = 3 if args.quick else 10
    dims = [39, 2048] if args.quick else [39, 2048, 100352]
    rows = [bench_relabel(d, repeats if d < 100352 else 3, rng) for d in dims]
    rows += bench_recognizer(repeats, rng)
    table = print_table(
        ["case", "ours (ms)", "naive (ms)", "speed-up", "results agree"],
        [[r["case"], r["fast_s"] * 1e3, r["naive_s"] * 1e3, f"{r['speedup']:.1f}x", r["agree"]] for r in rows],
    )
    payload = {"rows": rows, "table": table, "machine": machine_info(), "T": T, "num_demos": N_DEMOS}
    write_json_atomic(args.out, payload)
    return payload


if __name__ == "__main__":
    main()
