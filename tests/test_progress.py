"""Progress recognizer: both rules against a slow literal implementation, gamma mapping, state."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ads_wrappers.ot import cost_matrix
from ads_wrappers.progress import ProgressRecognizer, gamma_from_progress
from tests.test_lis import quadratic_lis


def euclid(x, y):
    import torch

    x, y = torch.tensor(x, dtype=torch.float32), torch.tensor(y, dtype=torch.float32)
    return cost_matrix(x, y, "euclidean").double().numpy()


def score(cost, k):
    return quadratic_lis(list(np.argmin(cost[:k, :k], axis=1)))


class NaiveRecognizer:
    """Literal O(N^2 T^3) transcription of REFERENCE.md (reference code) and eq. 6 (paper)."""

    def __init__(self, demos, rule, lam=0.9):
        self.demos, self.rule, self.lam = demos, rule, lam
        self.horizon = min(len(d) for d in demos)
        self.ref = []
        for k in range(1, self.horizon + 1):
            s = [score(euclid(a, b), k) for i, a in enumerate(demos) for j, b in enumerate(demos) if i != j]
            self.ref.append(np.median(s) if rule == "reference" else min(s))
        self.k = int(0.2 * self.horizon) if rule == "reference" else 1
        self.k = max(self.k, 1)

    def update(self, episodes):
        if self.rule == "reference":
            for _ in range(5):
                k = self.k
                if k > min(self.horizon, min(len(e) for e in episodes)):
                    break
                s = [score(euclid(e, d), k) for e in episodes for d in self.demos]
                if np.percentile(s, 90) >= int(self.lam * self.ref[k - 1]) and self.k < self.horizon:
                    self.k += 1
                else:
                    break
        else:
            for e in episodes:
                q = self.k + 1
                if q > min(self.horizon, len(e)):
                    continue
                if max(score(euclid(e, d), q) for d in self.demos) >= self.lam * self.ref[q - 1]:
                    self.k += 1
        return self.k


def make_demos(rng, n=4, t=14, d=3, noise=0.3):
    base = np.cumsum(rng.normal(size=(t, d)), axis=0)
    return [base + noise * rng.normal(size=(t, d)) for _ in range(n)]


def episode_costs(rec_demos, episode):
    length = max(len(d) for d in rec_demos)
    out = np.full((len(rec_demos), len(episode), length), np.inf)
    for i, d in enumerate(rec_demos):
        out[i, :, : len(d)] = euclid(episode, d)
    return out


def test_gamma_mapping():
    assert gamma_from_progress(1, 0.2) == pytest.approx(0.2)
    assert gamma_from_progress(10, 0.2) == pytest.approx(0.2 ** 0.1)
    assert gamma_from_progress(0, 0.2) == pytest.approx(0.2)  # k clipped to >= 1
    assert 0 < gamma_from_progress(10**9, 0.999999) < 1
    gammas = [gamma_from_progress(k) for k in range(1, 200)]
    assert all(a < b for a, b in zip(gammas, gammas[1:]))
    for bad in (0.0, 1.0, -0.5, 1.5):
        with pytest.raises(ValueError, match="alpha"):
            gamma_from_progress(3, bad)


@pytest.mark.parametrize("rule", ["reference", "paper"])
def test_reference_table_matches_naive(rule):
    demos = make_demos(np.random.default_rng(0), n=4, t=12)
    rec = ProgressRecognizer(demos, rule=rule)
    naive = NaiveRecognizer(demos, rule)
    np.testing.assert_allclose(rec.ref_scores, naive.ref)
    assert rec.k == naive.k


@settings(max_examples=20, deadline=None)
@given(
    rule=st.sampled_from(["reference", "paper"]),
    seed=st.integers(0, 10_000),
    noise=st.sampled_from([0.05, 0.5, 3.0]),
    n_updates=st.integers(1, 4),
    n_episodes=st.integers(1, 3),
)
def test_updates_match_naive(rule, seed, noise, n_updates, n_episodes):
    rng = np.random.default_rng(seed)
    demos = make_demos(rng, n=3, t=12)
    rec, naive = ProgressRecognizer(demos, rule=rule), NaiveRecognizer(demos, rule)
    for _ in range(n_updates):
        episodes = [demos[0][: rng.integers(6, 13)] + noise * rng.normal(size=(1, 3)) for _ in range(n_episodes)]
        assert rec.update([episode_costs(demos, e) for e in episodes]) == naive.update(episodes)
        assert 1 <= rec.k <= rec.horizon and 0 < rec.gamma < 1


def test_expert_like_episode_grows_k_random_one_does_not():
    rng = np.random.default_rng(1)
    demos = make_demos(rng, n=5, t=30, noise=0.1)
    rec = ProgressRecognizer(demos)
    k0, g0 = rec.k, rec.gamma
    assert k0 == int(0.2 * 30)
    rec.update([episode_costs(demos, rng.normal(size=(31, 3)) * 100)])
    assert rec.k == k0
    rec.update([episode_costs(demos, demos[0] + 0.05 * rng.normal(size=demos[0].shape))])
    assert rec.k == k0 + 5 and rec.gamma > g0  # at most 5 increments per update
    paper = ProgressRecognizer(demos, rule="paper")
    paper.update([episode_costs(demos, demos[1])] * 3)
    assert paper.k == 4  # one increment per episode


def test_k_never_exceeds_horizon():
    demos = make_demos(np.random.default_rng(2), n=3, t=8, noise=0.0)
    rec = ProgressRecognizer(demos, max_increments=50)
    for _ in range(5):
        rec.update([episode_costs(demos, demos[0])])
    assert rec.k == rec.horizon == 8


def test_state_dict_roundtrip_and_mismatch():
    rng = np.random.default_rng(3)
    demos = make_demos(rng, n=3, t=16)
    rec = ProgressRecognizer(demos)
    rec.update([episode_costs(demos, demos[0])])
    state = json.loads(json.dumps(rec.state_dict()))
    fresh = ProgressRecognizer(demos)
    fresh.load_state_dict(state)
    assert (fresh.k, fresh.gamma, fresh.num_updates) == (rec.k, rec.gamma, rec.num_updates)
    with pytest.raises(ValueError, match="does not match"):
        ProgressRecognizer(demos, rule="paper").load_state_dict(state)
    with pytest.raises(ValueError, match="other demos"):
        ProgressRecognizer(make_demos(np.random.default_rng(9), n=3, t=16)).load_state_dict(state)


def test_bad_arguments():
    demos = make_demos(np.random.default_rng(4), n=3, t=6)
    with pytest.raises(ValueError, match="at least 2"):
        ProgressRecognizer(demos[:1])
    with pytest.raises(ValueError, match="Unknown progress rule"):
        ProgressRecognizer(demos, rule="fast")
    with pytest.raises(ValueError, match="lam"):
        ProgressRecognizer(demos, lam=1.5)
    with pytest.raises(ValueError, match="alpha"):
        ProgressRecognizer(demos, alpha=1.0)
    with pytest.raises(TypeError, match="Unknown rule fields"):
        ProgressRecognizer(demos, speed=3)
    with pytest.raises(ValueError, match="cost matrix"):
        ProgressRecognizer(demos).update([np.zeros((2, 5, 6))])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(0, 50), min_size=1, max_size=40), st.sampled_from([0.0, 10.0, 50.0, 90.0, 100.0, 37.5]))
def test_fast_percentile_equals_numpy(values, q):
    from ads_wrappers.progress import _aggregate

    arr = np.array(values, dtype=np.float64)[:, None].repeat(3, axis=1)
    np.testing.assert_allclose(_aggregate(arr, q), np.percentile(arr, q, axis=0))
