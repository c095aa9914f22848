"""Schedules: values at given frames, monotone, gammas in (0, 1), horizons in [1, T], spec round-trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ads_wrappers.progress import gamma_from_progress
from ads_wrappers.schedules import (
    SCHEDULES,
    ADSGamma,
    ConstantGamma,
    ExponentialGamma,
    LinearTruncation,
    RecognizerTiers,
    RecognizerTruncation,
    TieredTruncation,
    TrainingProgress,
    schedule_from_spec,
)

T = 63  # Meta-World door-unlock: 125 env steps / action repeat 2


def at(frames: int, k: int | None = None, alpha: float = 0.2, horizon: int | None = T) -> TrainingProgress:
    gamma = None if k is None else gamma_from_progress(k, alpha)
    return TrainingProgress(steps=frames // 2, frames=frames, k=k, demo_horizon=horizon, recognizer_gamma=gamma)


def test_constant_gamma():
    for g in (0.9, 0.93, 0.96, 0.99):
        assert ConstantGamma(g)(at(0)).gamma == ConstantGamma(g)(at(10**7)).gamma == g
        assert ConstantGamma(g)(at(5)).horizon is None
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match=r"\(0, 1\)"):
            ConstantGamma(bad)


def test_exponential_gamma_values():
    schedule = ExponentialGamma(0.9, 0.99, frames=500_000)
    assert schedule(at(0)).gamma == pytest.approx(0.9)
    assert schedule(at(250_000)).gamma == pytest.approx(1 - 0.1 / math.sqrt(10))  # 1 - gamma: geometric mean
    assert schedule(at(500_000)).gamma == 0.99
    assert schedule(at(2_000_000)).gamma == 0.99  # holds end after N
    gammas = [schedule(at(f)).gamma for f in range(0, 800_000, 10_000)]
    assert all(a < b for a, b in zip(gammas[:50], gammas[1:51])) and set(gammas[50:]) == {0.99}
    assert all(0.0 < g < 1.0 for g in gammas)
    slow = ExponentialGamma(frames=1_000_000)
    assert slow(at(500_000)).gamma == pytest.approx(schedule(at(250_000)).gamma)


def test_ads_gamma_is_the_recognizers():
    for k in (1, 5, 40):
        assert ADSGamma()(at(0, k=k)).gamma == gamma_from_progress(k, 0.2)
        assert ADSGamma("paper")(at(0, k=k, alpha=0.5)).gamma == 0.5 ** (1 / k)
    with pytest.raises(ValueError, match="recognizer"):
        ADSGamma()(at(0))
    with pytest.raises(ValueError, match="rule"):
        ADSGamma("papers")


def test_linear_truncation():
    schedule = LinearTruncation(frames=1_000_000)
    assert schedule(at(0)).horizon == 1
    assert schedule(at(500_000)).horizon == math.ceil(T / 2) == 32
    assert schedule(at(1_000_000)).horizon == schedule(at(3_000_000)).horizon == T
    assert schedule(at(0)).gamma == 0.99
    horizons = [schedule(at(f)).horizon for f in range(0, 1_200_000, 7_000)]
    assert horizons == sorted(horizons) and all(1 <= h <= T for h in horizons)
    with pytest.raises(ValueError, match="full horizon T"):
        schedule(at(0, horizon=None))


def test_recognizer_truncation_follows_k_inside_1_T():
    schedule = RecognizerTruncation()
    assert [schedule(at(0, k=k)).horizon for k in (1, 12, T, T + 1, 500)] == [1, 12, T, T, T]
    with pytest.raises(ValueError, match="k"):
        schedule(at(0))


def test_tiered_truncation_every_n_frames():
    schedule = TieredTruncation(frames=250_000)
    tiers = [16, 32, 48, 63]  # ceil of 25/50/75/100 % of 63
    assert [schedule(at(f)).horizon for f in (0, 249_999, 250_000, 500_000, 750_000, 10**7)] == [
        tiers[0], tiers[0], tiers[1], tiers[2], tiers[3], tiers[3]
    ]  # fmt: skip
    assert TieredTruncation(frames=10)(at(0, horizon=2)).horizon == 1  # never below 1
    with pytest.raises(ValueError, match="tiers"):
        TieredTruncation(tiers=(0.5, 0.25, 1.0))


def test_recognizer_tiers_advance_when_k_passes_the_tier():
    schedule = RecognizerTiers()
    got = [schedule(at(0, k=k)).horizon for k in (1, 12, 16, 17, 32, 33, 48, 49, 63, 64)]
    assert got == [16, 16, 16, 32, 32, 48, 48, 63, 63, 63]


ALL = [
    ConstantGamma(0.93),
    ExponentialGamma(frames=1000),
    ADSGamma("reference"),
    LinearTruncation(frames=1000),
    RecognizerTruncation("paper"),
    TieredTruncation(frames=300),
    RecognizerTiers(),
]


@pytest.mark.parametrize("schedule", ALL, ids=lambda s: type(s).__name__)
def test_every_schedule_stays_in_range_and_never_moves_back(schedule):
    rng = np.random.default_rng(0)
    ks = np.maximum.accumulate(rng.integers(1, T + 3, size=80))  # k never decreases
    values = [schedule(at(int(f), k=int(k))) for f, k in zip(range(0, 1600, 20), ks)]
    gammas = [v.gamma for v in values]
    assert all(0.0 < g < 1.0 for g in gammas)
    assert gammas == sorted(gammas)
    horizons = [v.horizon for v in values]
    if schedule.truncates:
        assert all(1 <= h <= T for h in horizons) and horizons == sorted(horizons)
    else:
        assert horizons == [None] * len(values)
    assert schedule_from_spec(schedule.spec()) == schedule
    assert type(schedule).__name__ in SCHEDULES


def test_unknown_spec_is_named():
    with pytest.raises(ValueError, match="Unknown schedule type 'Cosine'"):
        schedule_from_spec({"type": "Cosine"})
