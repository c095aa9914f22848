"""benchmarks.bench_encoder_rank: the nearest-frame matching score against slow obvious references."""

from __future__ import annotations

import numpy as np

from benchmarks.bench_encoder_rank import match_errors, summarise, summarise_chance


def _reference_errors(features: list[np.ndarray]) -> list[float]:
    out = []
    for a, fa in enumerate(features):
        for b, fb in enumerate(features):
            if a == b:
                continue
            for i, x in enumerate(fa):
                costs = [1 - float(x @ y) / (np.linalg.norm(x) * np.linalg.norm(y)) for y in fb]
                j = min(range(len(fb)), key=lambda k: (costs[k], k))
                out.append(abs(j - i * (len(fb) - 1) / (len(fa) - 1)))
    return out


def test_match_errors_match_the_reference():
    rng = np.random.default_rng(0)
    features = [rng.normal(size=(n, 5)) for n in (4, 6, 5)]
    np.testing.assert_allclose(match_errors(features), _reference_errors(features))


def test_a_clock_feature_matches_perfectly_and_chance_is_exact():
    angles = [np.linspace(0, np.pi / 2, 7) for _ in range(3)]
    clock = [np.stack([np.cos(a), np.sin(a)], axis=1) for a in angles]  # direction encodes the time index
    row = summarise(match_errors(clock))
    assert row == {"within_0": 1.0, "within_2": 1.0, "within_5": 1.0, "mean_abs_error": 0.0}
    chance = summarise_chance([7, 7])
    expected = np.mean([abs(i - j) for i in range(7) for j in range(7)])
    assert np.isclose(chance["mean_abs_error"], expected)
    assert np.isclose(chance["within_0"], 1 / 7)
