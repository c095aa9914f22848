"""OT costs, Sinkhorn and rewards against slow obvious references and POT."""

import warnings

import numpy as np
import ot as pot
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ads_wrappers.costs import check_metric, pairwise_costs, torch_pairwise_costs
from ads_wrappers.ot import OTRewarder
from ads_wrappers.sinkhorn import sinkhorn_stabilized
from tests.near_ties import FAR, NEAR, ORIGIN, brute_costs, check_construction


def naive_cost(x: np.ndarray, y: np.ndarray, metric: str) -> np.ndarray:
    out = np.zeros((len(x), len(y)))
    for i in range(len(x)):
        for j in range(len(y)):
            if metric == "cosine":
                out[i, j] = 1 - x[i] @ y[j] / (np.linalg.norm(x[i]) * np.linalg.norm(y[j]))
            else:
                out[i, j] = np.linalg.norm(x[i] - y[j])
    return out


def pot_plan(cost: np.ndarray, epsilon: float, n_iters: int) -> np.ndarray:
    n, m = cost.shape
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pot.sinkhorn(np.full(n, 1 / n), np.full(m, 1 / m), cost, epsilon, numItermax=n_iters, stopThr=0.0)


def naive_rewards(episode: np.ndarray, demos: list[np.ndarray], metric: str, epsilon=0.01, n_iters=100):
    """One POT call per demo; reward of frame i = -sum_j C_ij P_ij against the best demo."""
    best, best_score, best_rewards = -1, -np.inf, None
    for k, demo in enumerate(demos):
        c = naive_cost(episode, demo, metric)
        r = -(c * pot_plan(c, epsilon, n_iters)).sum(1)
        if r.sum() > best_score:
            best, best_score, best_rewards = k, r.sum(), r
    return best, best_rewards


@pytest.mark.parametrize("metric", ["cosine", "euclidean"])
def test_pairwise_costs_match_naive(metric):
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(7, 5)), rng.normal(size=(4, 5))
    for got in (pairwise_costs(x, y, metric), torch_pairwise_costs(torch.tensor(x), torch.tensor(y), metric).numpy()):
        assert got.dtype == np.float64 and got.shape == (7, 4)
        np.testing.assert_allclose(got, naive_cost(x, y, metric), atol=1e-10)


def test_pairwise_costs_are_float64_from_float32_and_reject_bad_input():
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(6, 4)).astype(np.float32), rng.normal(size=(5, 4)).astype(np.float32)
    got = pairwise_costs(x, y, "euclidean")
    assert got.dtype == np.float64  # every cost is float64, whatever the feature dtype
    np.testing.assert_allclose(got, naive_cost(x.astype(np.float64), y.astype(np.float64), "euclidean"), rtol=1e-13)
    with pytest.raises(ValueError, match="Feature dimensions differ"):
        pairwise_costs(x, y[:, :3], "euclidean")
    with pytest.raises(ValueError, match="Unknown cost metric"):
        pairwise_costs(x, y, "manhattan")


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 30),
    m=st.integers(1, 30),
    high=st.floats(0.05, 6.0),
    epsilon=st.sampled_from([0.01, 0.05, 0.5]),
    n_iters=st.sampled_from([1, 2, 7, 100]),
    seed=st.integers(0, 10_000),
    backend=st.sampled_from(["numpy", "torch"]),
)
def test_sinkhorn_matches_pot(n, m, high, epsilon, n_iters, seed, backend):
    cost = np.random.default_rng(seed).uniform(0, high, size=(n, m))
    expected = pot_plan(cost, epsilon, n_iters)
    if not np.isfinite(expected).all() or expected.sum() == 0:  # POT's plain kernel underflowed
        return
    got = sinkhorn_stabilized(torch.tensor(cost), epsilon, n_iters, backend=backend).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-12 * expected.max())


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_sinkhorn_stable_where_plain_kernel_underflows(backend):
    """Costs/epsilon up to 2000: exp(-C/eps) is 0 in float64, the log-domain plan is still exact."""
    rng = np.random.default_rng(3)
    cost = rng.uniform(0, 20, size=(2, 12, 9))
    plan = sinkhorn_stabilized(torch.tensor(cost), 0.01, 300, backend=backend).numpy()
    assert np.isfinite(plan).all()
    np.testing.assert_allclose(plan.sum(2), 1 / 12, rtol=1e-6)  # row marginal exact after a u-step
    log_ref = pot.sinkhorn(
        np.full(12, 1 / 12), np.full(9, 1 / 9), cost[1], 0.01, numItermax=300, stopThr=0.0, method="sinkhorn_log"
    )
    np.testing.assert_allclose(plan[1], log_ref, rtol=1e-6, atol=1e-14)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_sinkhorn_padded_columns_equal_unpadded(backend):
    rng = np.random.default_rng(4)
    lengths = [9, 5, 2]
    cost = np.full((3, 6, 9), np.inf)
    for b, length in enumerate(lengths):
        cost[b, :, :length] = rng.uniform(0, 1, size=(6, length))
    plan = sinkhorn_stabilized(torch.tensor(cost), 0.01, 100, torch.tensor(lengths), backend=backend).numpy()
    for b, length in enumerate(lengths):
        np.testing.assert_allclose(plan[b, :, :length], pot_plan(cost[b, :, :length], 0.01, 100), rtol=1e-5)
        assert np.all(plan[b, :, length:] == 0)


def test_sinkhorn_float32_close_to_float64():
    cost = torch.rand(4, 20, 18, generator=torch.Generator().manual_seed(0)) * 0.5
    p32 = sinkhorn_stabilized(cost, 0.01, 100)
    p64 = sinkhorn_stabilized(cost.double(), 0.01, 100)
    assert p32.dtype == torch.float32
    np.testing.assert_allclose(p32.double().numpy(), p64.numpy(), rtol=1e-3, atol=1e-7)


def test_sinkhorn_rejects_bad_parameters():
    with pytest.raises(ValueError, match="epsilon"):
        sinkhorn_stabilized(torch.ones(2, 2), epsilon=0.0)
    with pytest.raises(ValueError, match="n_iters"):
        sinkhorn_stabilized(torch.ones(2, 2), n_iters=0)
    with pytest.raises(ValueError, match="backend"):
        sinkhorn_stabilized(torch.ones(2, 2), backend="jax")


@settings(max_examples=25)
@given(
    metric=st.sampled_from(["cosine", "euclidean"]),
    seed=st.integers(0, 10_000),
    dim=st.integers(2, 12),
    lengths=st.lists(st.integers(2, 15), min_size=1, max_size=4),
    n_frames=st.integers(1, 15),
)
# formerly flaky (float32 cost products): a reward of -0.0031 was off by 7.1e-5 relative
@example(metric="euclidean", seed=13, dim=2, lengths=[4], n_frames=7)
def test_rewarder_matches_per_demo_pot_loop(metric, seed, dim, lengths, n_frames):
    rng = np.random.default_rng(seed)
    scale = 0.3 if metric == "euclidean" else 1.0  # keep POT's plain kernel from underflowing
    # the rewarder takes float32 features: give the reference the same numbers, in float64
    demos = [(rng.normal(size=(length, dim)) * scale).astype(np.float32).astype(np.float64) for length in lengths]
    episode = (rng.normal(size=(n_frames, dim)) * scale).astype(np.float32).astype(np.float64)
    best, expected = naive_rewards(episode, demos, metric)
    if not np.isfinite(expected).all():
        return
    result = OTRewarder(demos, metric=metric).compute(episode)
    assert result.demo_index == best
    # Tolerances from the precision used: costs and Sinkhorn are float64 on both sides (2**-53 =
    # 1.1e-16 per operation). Each reward -sum_j C_ij P_ij is a sum of non-negative terms, so it
    # inherits the relative error of the plan entries; 100 iterations at epsilon = 0.01 amplify the
    # cost rounding by about max C / epsilon per iteration, up to ~1e-12 relative (measured: 8e-13
    # over 300 draws). rtol = 1e-9 leaves that a 1000x margin and would still catch float32 costs
    # (1e-7 relative here, 7e-5 before the fix). atol covers cosine costs near 0, whose 1 - cos has
    # an absolute (not relative) rounding error of a few 1e-16.
    np.testing.assert_allclose(result.frame_rewards, expected, rtol=1e-9, atol=1e-15 * np.abs(expected).max())
    assert result.costs.shape == (len(demos), n_frames, max(lengths))
    assert result.costs.dtype == np.float64
    for k, demo in enumerate(demos):
        # explicit differences vs np.linalg.norm, float64 normalisation vs the quotient: a few ulps
        # of the cost (relative for Euclidean, absolute 1e-15 for cosine's 1 - cos)
        np.testing.assert_allclose(
            result.costs[k, :, : len(demo)],
            naive_cost(episode, demo, metric),
            rtol=1e-13,
            atol=1e-15 if metric == "cosine" else 0.0,
        )
        assert np.isinf(result.costs[k, :, len(demo) :]).all()


def test_near_tie_costs_pick_the_float64_nearest():
    """Distances 1 and 1 - 1e-9: the library's float64 costs pick NEAR, float32 costs would pick FAR."""
    check_construction()
    candidates = np.stack([FAR, NEAR])  # the farther first: a float32 tie goes to index 0
    expected = np.argmin(brute_costs(ORIGIN[None], candidates), axis=1)
    assert expected.tolist() == [1]
    assert np.argmin(brute_costs(ORIGIN[None], candidates, np.float32), axis=1).tolist() == [0]
    costs = pairwise_costs(ORIGIN[None], candidates, "euclidean")
    assert costs.dtype == np.float64 and np.argmin(costs, axis=1).tolist() == [1]
    np.testing.assert_array_equal(costs, brute_costs(ORIGIN[None], candidates))
    # through the rewarder: one demo whose frames are the two candidates, padded by a longer demo
    rewarder = OTRewarder([candidates, np.stack([FAR, FAR, NEAR])], metric="euclidean")
    payload = rewarder.compute(np.stack([ORIGIN, FAR])).costs
    assert np.argmin(payload[0, :1], axis=1).tolist() == [1]
    assert np.argmin(payload[1, :1], axis=1).tolist() == [2]  # NEAR beats two FARs
    np.testing.assert_array_equal(payload[0, :, :2], brute_costs(np.stack([ORIGIN, FAR]), candidates))


def test_check_metric():
    for metric in ("cosine", "euclidean"):
        check_metric(metric)
    with pytest.raises(ValueError, match="Unknown cost metric 'l1'"):
        check_metric("l1")


def test_rewarder_picks_the_closest_demo():
    t = np.linspace(0, 1, 20)[:, None]
    demos = [np.hstack([t, t]) + 5.0, np.hstack([t, -t]), np.hstack([t, t])]
    result = OTRewarder(demos, metric="euclidean").compute(np.hstack([t, t]) + 0.01)
    assert result.demo_index == 2
    assert result.demo_scores.argmax() == 2
    assert (result.frame_rewards <= 0).all()


def test_rewarder_errors():
    with pytest.raises(ValueError, match="No demo features"):
        OTRewarder([])
    with pytest.raises(ValueError, match="different dimensions"):
        OTRewarder([np.zeros((3, 2)), np.zeros((3, 4))])
    rewarder = OTRewarder([np.ones((3, 2))], metric="euclidean")
    with pytest.raises(ValueError, match="dimension 5"):
        rewarder.compute(np.ones((4, 5)))


# ---------------------------------------------------------------- wide features: blockwise float64
@pytest.mark.parametrize("metric", ["cosine", "euclidean"])
@pytest.mark.parametrize("block_elements", [1 << 23, 1500])  # one block; many blocks of 2 rows
def test_wide_costs_blockwise_equal_float64_brute_force(metric, block_elements, monkeypatch):
    """Above 512 dims costs come from float64 products computed block by block (no whole float64 copy)."""
    import ads_wrappers.costs as costs_module

    monkeypatch.setattr(costs_module, "_BLOCK_ELEMENTS", block_elements)
    rng = np.random.default_rng(3)
    x = rng.integers(0, 256, size=(7, 600)).astype(np.float32)  # raw pixels: large norms, cancellation
    y = rng.integers(0, 256, size=(11, 600)).astype(np.float32)
    y[4] = x[2]  # an exact match: euclidean 0, cosine 0
    got = pairwise_costs(x, y, metric)
    want = naive_cost(x.astype(np.float64), y.astype(np.float64), metric)
    assert got.dtype == np.float64 and got.shape == (7, 11)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    assert got[2, 4] <= 1e-6
    torch_got = torch_pairwise_costs(torch.from_numpy(x), torch.from_numpy(y), metric)
    np.testing.assert_allclose(torch_got.numpy(), want, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("metric", ["cosine", "euclidean"])
def test_torch_costs_equal_numpy_costs_for_small_dims(metric):
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=(5, 39)).astype(np.float32), rng.normal(size=(8, 39)).astype(np.float32)
    want = pairwise_costs(x, y, metric)
    got = torch_pairwise_costs(torch.from_numpy(x), torch.from_numpy(y), metric).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


def test_rewarder_holds_one_float32_copy_of_the_demos():
    rng = np.random.default_rng(5)
    demos = [rng.normal(size=(n, 700)).astype(np.float32) for n in (6, 4)]
    rewarder = OTRewarder(demos, metric="cosine")
    assert rewarder.demo_features.dtype == torch.float32
    views = rewarder.demo_feature_list()
    assert [len(v) for v in views] == [6, 4]
    for view, demo in zip(views, demos):
        np.testing.assert_array_equal(view.numpy(), demo)
        assert np.shares_memory(view.numpy(), rewarder.demo_features.numpy())
    episode = rng.normal(size=(5, 700)).astype(np.float32)
    costs = rewarder.costs(episode).numpy()
    np.testing.assert_allclose(
        costs[1, :, :4],
        naive_cost(episode.astype(np.float64), demos[1].astype(np.float64), "cosine"),
        rtol=1e-10,
        atol=1e-12,
    )
    assert np.isinf(costs[1, :, 4:]).all()
