"""The env-reward ceiling: ratios against a literal bootstrap, labels, a zero ceiling; eval rows made meaningful."""

import math

import numpy as np
import pytest

from benchmarks.ceiling import MIN_CEILING, ceiling_fractions, ceiling_markdown, ratio_ci
from examples.runs import meaningful_rows


def run(*successes, step=10_000):
    return tuple({"frames": step * (i + 1), "success_rate": s} for i, s in enumerate(successes))


def literal_ratio_ci(x, y, reps, seed):
    """Resample each group of seeds on its own, the ratio of the resampled means, its 2.5/97.5 percentiles."""
    rng = np.random.default_rng(seed)  # the same draws as ratio_ci: all of x's, then all of y's
    draws_x = rng.integers(0, len(x), (reps, len(x)))
    draws_y = rng.integers(0, len(y), (reps, len(y)))
    num = np.array([x[d].mean() for d in draws_x])
    den = np.array([y[d].mean() for d in draws_y])
    keep = den > 0
    return x.mean() / y.mean(), *np.quantile(num[keep] / den[keep], [0.025, 0.975])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ratio_ci_matches_literal(seed):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, 1, 5), rng.uniform(0, 1, 3)
    np.testing.assert_allclose(ratio_ci(x, y, reps=300, seed=seed), literal_ratio_ci(x, y, 300, seed), rtol=1e-12)
    est, low, high = ratio_ci(x, y, reps=300)
    assert low <= est <= high


def test_zero_ceiling_gives_no_ratio():
    assert ratio_ci(np.array([0.5]), np.array([0.0, 0.0])) is None
    data = {"t": {"env": {1: run(0.0, 0.0)}, "ot": {1: run(0.0, 0.5)}}}
    (cell,) = ceiling_fractions(data, reps=50)
    assert cell["mean_fraction"] is None and cell["frames_to_half"] is None
    assert "- (ceiling < 0.10)" in "\n".join(ceiling_markdown([cell]))


def test_a_ceiling_below_the_floor_gives_no_ratio_and_one_above_does():
    """Mean success 0.075 (one evaluation of 0.6 in eight) is below the floor, final success 0.2 above it."""
    env = run(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.6)
    data = {"t": {"env": {1: env}, "ot": {1: run(0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.1, 0.1)}}}
    (cell,) = ceiling_fractions(data, reps=50)
    assert cell["ceiling_mean"] < MIN_CEILING <= cell["ceiling_final"]
    assert cell["mean_fraction"] is None
    assert cell["final_fraction"]["estimate"] == pytest.approx(0.1 / 0.2)
    assert cell["frames_to_half"] == 60_000  # half of 0.2 first reached at the sixth evaluation
    data["t"]["env"] = {1: run(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2)}  # final 0.067: no ratio, no frames to half
    (cell,) = ceiling_fractions(data, reps=50)
    assert cell["final_fraction"] is None and cell["frames_to_half"] is None


def test_fractions_frames_to_half_and_labels():
    env = {1: run(0.2, 0.8, 1.0, 1.0), 2: run(0.4, 1.0, 1.0, 1.0)}  # final (last 3) 0.933 and 1.0
    ot = {1: run(0.0, 0.0, 0.5, 0.6), 2: run(0.0, 0.1, 0.2, 0.3), 3: run(0.0, 0.0, 0.0, 0.0)}
    data = {"t": {"env": env, "ot": ot, "b/env": env, "b/ot-ads": ot}, "u": {"ot": ot}}
    cells = ceiling_fractions(data, reps=200)
    assert [(c["ceiling"], c["method"]) for c in cells] == [("b/env", "b/ot-ads"), ("env", "ot")]  # own label only
    cell = cells[1]
    env_mean = np.mean([np.mean([r["success_rate"] for r in rows]) for rows in env.values()])
    ot_mean = np.mean([np.mean([r["success_rate"] for r in rows]) for rows in ot.values()])
    assert cell["mean_fraction"]["estimate"] == pytest.approx(ot_mean / env_mean)
    assert cell["ceiling_final"] == pytest.approx((0.8 + 1.0 + 1.0 + 1.0 + 1.0 + 1.0) / 6)
    # half the ceiling's final success (0.483): seed 1 reaches it at 30k, seeds 2 and 3 never: the median is inf
    assert math.isinf(cell["frames_to_half"])
    ot[2] = run(0.0, 0.5, 0.5, 0.5)
    assert ceiling_fractions({"t": {"env": env, "ot": ot}}, reps=50)[0]["frames_to_half"] == 30_000


def test_meaningful_rows_blank_by_construction_flags_and_fill_progress():
    rows = [{"frames": 10, "k": 12, "near_object_rate": 1.0, "grasp_rate": 1.0, "success_rate": 0.0}]
    config = {"demos": {"lengths": [64, 70]}}
    (door,) = meaningful_rows("door-lock-v3", rows, config)
    assert door["grasp_rate"] is None and door["near_object_rate"] is None  # both on by construction there
    assert door["demo_progress"] == pytest.approx(12 / 64)
    (lever,) = meaningful_rows("lever-pull-v3", rows, None)  # no config: no demo lengths, nothing to fill in
    assert lever["grasp_rate"] == 1.0 and lever.get("demo_progress") is None
    (logged,) = meaningful_rows("x", [{**rows[0], "demo_progress": 0.5}], config)
    assert logged["demo_progress"] == 0.5  # a logged value is kept
    assert rows[0]["grasp_rate"] == 1.0  # the input is not changed
