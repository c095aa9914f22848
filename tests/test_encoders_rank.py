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


class _MeanColourEncoder:
    """A stand-in for the ResNets (no torchvision needed): the mean colour of each frame."""

    def __init__(self, weights=None) -> None:
        self.weights = weights

    def encode(self, views: np.ndarray, batch_size: int = 64) -> np.ndarray:
        return views.reshape(len(views), -1, 3).mean(axis=1).astype(np.float32) + 1.0


def test_main_scores_every_encoder_and_writes_the_json(tmp_path, monkeypatch):
    import json

    from ads_wrappers.demos import DemoSet
    from benchmarks import bench_encoder_rank

    rng = np.random.default_rng(0)
    views = [rng.integers(0, 256, (n, 8, 8, 3), dtype=np.uint8) for n in (5, 6)]
    obs = [rng.normal(size=(len(v), 3)).astype(np.float32) for v in views]
    DemoSet(obs, cost_views=views, metadata={"task": "toy"}).save(tmp_path / "demos.npz")
    monkeypatch.setattr(bench_encoder_rank, "ResNet50Encoder", _MeanColourEncoder)
    argv = ["--demos", str(tmp_path / "demos.npz"), "--byol-weights", str(tmp_path / "byol.pth")]
    payload = bench_encoder_rank.main([*argv, "--work-dir", str(tmp_path / "work"), "--out", str(tmp_path / "r.json")])
    names = ["identity (raw pixels)", "resnet50 random init", "resnet50 BYOL (random init)", "chance (uniform match)"]
    assert list(payload["results"]) == names
    assert payload["results"]["resnet50 random init"]["dim"] == 3
    assert payload["byol"] == {"weights": str(tmp_path / "byol.pth")}
    assert json.loads((tmp_path / "r.json").read_text())["results"] == payload["results"]
