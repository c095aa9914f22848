"""Progress recognizer: both rules against a slow literal implementation, gamma mapping, state."""

import json
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ads_wrappers.progress import ProgressRecognizer, gamma_from_progress
from tests.near_ties import FAR, NEAR, ORIGIN, brute_costs, check_construction
from tests.test_lis import quadratic_lis


def euclid(x, y):
    """Float64 brute-force distances of the float32 features the recognizer sees."""
    return brute_costs(np.asarray(x, np.float32), np.asarray(y, np.float32))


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
    assert gamma_from_progress(10, 0.2) == pytest.approx(0.2**0.1)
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


@settings(max_examples=20)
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
        assert 1 <= rec.k <= rec.max_k and 0 < rec.gamma < 1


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
    assert rec.k == rec.max_k == 8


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
    older = {("horizon" if key == "max_k" else key): value for key, value in state.items()}  # before 0.3
    fresh = ProgressRecognizer(demos)
    fresh.load_state_dict(older)
    assert fresh.k == rec.k and fresh.max_k == 16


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


@settings(max_examples=50)
@given(st.lists(st.integers(0, 50), min_size=1, max_size=40), st.sampled_from([0.0, 10.0, 50.0, 90.0, 100.0, 37.5]))
def test_fast_percentile_equals_numpy(values, q):
    from ads_wrappers.progress import _aggregate

    arr = np.array(values, dtype=np.float64)[:, None].repeat(3, axis=1)
    np.testing.assert_allclose(_aggregate(arr, q), np.percentile(arr, q, axis=0))


def brute_reference(demos, how):
    """``how`` (np.median or np.min) over ordered demo pairs of every prefix's LIS: double loops."""
    t = min(len(d) for d in demos)
    table = [
        [score(euclid(a[:t], b[:t]), k) for k in range(1, t + 1)]
        for i, a in enumerate(demos)
        for j, b in enumerate(demos)
        if i != j
    ]
    return how(np.array(table, dtype=np.float64), axis=0)


@pytest.fixture(scope="module")
def door_unlock_demos():
    pytest.importorskip("metaworld")
    from examples.generate_demos import generate_demos

    return list(generate_demos("door-unlock-v3", 10, "state", 0, progress=False).observations)


@pytest.mark.slow
def test_reference_table_exact_on_door_unlock_demos(door_unlock_demos):
    """Both rules' tables equal the float64 brute force on real state demos (39-dim, 64 frames)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # these demos agree: no unrejectable prefix, no warning
        reference = ProgressRecognizer(door_unlock_demos)
        paper = ProgressRecognizer(door_unlock_demos, rule="paper")
    median = brute_reference(door_unlock_demos, np.median)
    np.testing.assert_array_equal(reference.ref_scores, median)
    np.testing.assert_array_equal(paper.ref_scores, brute_reference(door_unlock_demos, np.min))
    # the float32 costs of the previous code gave 22.5, 23, 23, 23 here
    assert reference.ref_scores[[37, 38, 43, 44]].tolist() == [23.0, 23.5, 23.5, 23.5]
    assert reference.unrejectable_prefixes == paper.unrejectable_prefixes == []


def test_reference_table_keeps_float64_near_ties():
    """Demo A = ((2, 0), origin), demo B = (FAR, NEAR): the origin's nearest frame of B is NEAR by
    1e-9 (float64), a tie broken towards FAR in float32. Both pairs' LIS at prefix 2 is 2, not 1."""
    check_construction()
    demos = [np.stack([np.array([2.0, 0.0], np.float32), ORIGIN]), np.stack([FAR, NEAR])]
    scores32 = [quadratic_lis(list(np.argmin(brute_costs(a, b, np.float32), axis=1))) for a, b in (demos, demos[::-1])]
    assert scores32 == [1, 1]  # what float32 costs would give at prefix 2 (NEAR ties with both of A's frames)
    paper = ProgressRecognizer(demos, rule="paper")
    assert paper.ref_scores.tolist() == brute_reference(demos, np.min).tolist() == [1.0, 2.0]
    with pytest.warns(UserWarning, match=r"prefix lengths 1-2 \("):  # 2 frames: int(0.9 * ref) <= 1
        reference = ProgressRecognizer(demos)
    assert reference.ref_scores.tolist() == brute_reference(demos, np.median).tolist() == [1.0, 2.0]
    # an episode equal to A: through update, its LIS at prefix 2 is 2 against B (float32: 1)
    episode = episode_costs(demos, demos[0])
    assert np.argmin(episode[1, 1]) == 1
    assert paper.update([episode]) == 2


def random_direction_walks(rng, n=6, t=30, d=3):
    """Demos that disagree: independent random walks, each in its own random direction."""
    return [np.cumsum(rng.normal(size=(t, d)), axis=0) for _ in range(n)]


@pytest.mark.parametrize("rule", ["reference", "paper"])
def test_disagreeing_demos_warn_once_and_list_the_prefixes(rule):
    demos = random_direction_walks(np.random.default_rng(0))
    naive = NaiveRecognizer(demos, rule)
    start = naive.k if rule == "reference" else naive.k + 1  # the first prefix the rule tests
    threshold = (lambda r: int(0.9 * r)) if rule == "reference" else (lambda r: 0.9 * r)
    expected = [q for q in range(start, naive.horizon + 1) if threshold(naive.ref[q - 1]) <= 1]
    assert expected  # the premise: these demos have unrejectable prefixes
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = ProgressRecognizer(demos, rule=rule)
    assert rec.unrejectable_prefixes == expected
    assert len(caught) == 1 and caught[0].category is UserWarning
    message = str(caught[0].message)
    assert f"prefix lengths {expected[0]}" in message and "same behaviour in the same order" in message
    # and they are indeed unrejectable: an episode that stands still passes each of them
    still = np.repeat(demos[0][:1], naive.horizon, axis=0) + 1e3
    rec.k = k_before = expected[0] - (0 if rule == "reference" else 1)  # next tested prefix: expected[0]
    assert rec.update([episode_costs(demos, still)]) > k_before
    assert rec.last_agent_score == 1.0  # a constant sequence of nearest frames


@pytest.mark.parametrize("rule", ["reference", "paper"])
def test_consistent_demos_do_not_warn(rule):
    demos = make_demos(np.random.default_rng(5), n=5, t=30, noise=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rec = ProgressRecognizer(demos, rule=rule)
    assert rec.unrejectable_prefixes == []


@pytest.mark.parametrize("rule", ["paper", "reference"])
def test_nan_costs_raise_and_leave_k_alone(rule):
    t = np.linspace(0.0, 1.0, 12)[:, None]
    demos = [np.hstack([t, t**2]) + 0.01 * i for i in range(3)]
    rec = ProgressRecognizer(demos, rule=rule)
    k = rec.k
    nan = np.full((3, 12, 12), np.nan)
    with pytest.raises(ValueError, match="episode 1 holds NaN"):
        rec.update([np.zeros((3, 12, 12)), nan])
    one = np.zeros((3, 12, 12))
    one[2, 5, 7] = np.nan
    with pytest.raises(ValueError, match="never NaN"):
        rec.update([one])
    assert rec.k == k and rec.num_updates == 0
    padded = np.full((3, 12, 14), np.inf)  # inf beyond the demos' length is legal
    padded[:, :, :12] = np.abs(np.arange(12)[:, None] - np.arange(12)[None, :])  # an expert: frame i nearest i
    assert rec.update([padded]) > k


def naive_matched_prefix(demos, episode, rule, lam=0.9):
    """Literal: the first prefix length q (1, 2, ...) at which the episode alone fails the rule's test, minus 1."""
    naive = NaiveRecognizer(demos, rule, lam)
    last = min(naive.horizon, len(episode))
    for q in range(1, last + 1):
        s = [score(euclid(episode, d), q) for d in demos]
        if rule == "reference":
            passed = np.percentile(s, 90) >= int(lam * naive.ref[q - 1])
        else:
            passed = max(s) >= lam * naive.ref[q - 1]
        if not passed:
            return q - 1
    return last


@settings(max_examples=25)
@given(
    rule=st.sampled_from(["reference", "paper"]),
    seed=st.integers(0, 10_000),
    noise=st.sampled_from([0.0, 0.05, 0.5, 3.0]),
    length=st.integers(2, 14),
)
def test_matched_prefix_matches_naive(rule, seed, noise, length):
    rng = np.random.default_rng(seed)
    demos = make_demos(rng, n=3, t=12)
    longer = np.concatenate([demos[0], demos[0][-1:].repeat(2, axis=0)])  # up to 2 frames past the demos
    episode = longer[:length] + noise * rng.normal(size=(length, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # unrejectable prefixes: irrelevant here
        rec = ProgressRecognizer(demos, rule=rule)
    k_before = rec.k
    assert rec.matched_prefix(episode_costs(demos, episode)) == naive_matched_prefix(demos, episode, rule)
    assert rec.k == k_before  # it measures, never updates


def test_matched_prefix_tells_an_expert_from_noise():
    rng = np.random.default_rng(4)
    demos = make_demos(rng, n=5, t=30, noise=0.1)
    rec = ProgressRecognizer(demos)
    expert = rec.matched_prefix(episode_costs(demos, demos[2] + 0.02 * rng.normal(size=demos[2].shape)))
    noise = rec.matched_prefix(episode_costs(demos, rng.normal(size=(31, 3)) * 100))
    assert expert == rec.max_k and noise < 0.3 * rec.max_k
    with pytest.raises(ValueError, match="cost matrix"):
        rec.matched_prefix(np.zeros((2, 5, 5)))
