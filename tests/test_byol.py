"""Tests for ads_wrappers.byol: the loss, the EMA target, the decay schedule, augmentations, the model."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from ads_wrappers.byol import (
    BYOL,
    VIEW1,
    VIEW2,
    _gaussian_blur,
    augment,
    byol_loss,
    ema_update_,
    mlp_head,
    target_decay,
)


# ---------------------------------------------------------------------- slow, obvious references
def _loss_reference(p: list[list[float]], z: list[list[float]]) -> list[float]:
    """|| p/|p| - z/|z| ||^2 element by element."""
    out = []
    for pi, zi in zip(p, z):
        npi, nzi = math.sqrt(sum(v * v for v in pi)), math.sqrt(sum(v * v for v in zi))
        out.append(sum((a / npi - b / nzi) ** 2 for a, b in zip(pi, zi)))
    return out


def _tiny_encoder() -> nn.Module:
    """A small stand-in for the ResNet-50 (same interface: normalised images -> feature map)."""
    return nn.Sequential(nn.Conv2d(3, 8, 3, stride=2), nn.BatchNorm2d(8), nn.ReLU())


@settings(max_examples=40, deadline=None)
@given(
    batch=st.integers(1, 4),
    dim=st.integers(1, 6),
    seed=st.integers(0, 2**16),
    scale=st.floats(1e-3, 1e3),
)
def test_loss_matches_reference(batch, dim, seed, scale):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(batch, dim)) * scale
    z = rng.normal(size=(batch, dim))
    p[np.linalg.norm(p, axis=1) < 1e-6] = 1.0  # away from the undefined zero vector
    z[np.linalg.norm(z, axis=1) < 1e-6] = 1.0
    got = byol_loss(torch.from_numpy(p), torch.from_numpy(z)).numpy()
    np.testing.assert_allclose(got, _loss_reference(p.tolist(), z.tolist()), rtol=1e-9, atol=1e-9)
    assert np.all((got >= -1e-12) & (got <= 4 + 1e-12))


def test_loss_does_not_backpropagate_into_the_target():
    p = torch.randn(3, 5, requires_grad=True)
    z = torch.randn(3, 5, requires_grad=True)
    byol_loss(p, z).sum().backward()
    assert p.grad is not None and z.grad is None
    assert byol_loss(z.detach(), 7 * z.detach()).abs().max() < 1e-6  # scale invariant: same direction -> 0


@settings(max_examples=20, deadline=None)
@given(tau=st.floats(0.0, 1.0), seed=st.integers(0, 1000))
def test_ema_update_matches_reference(tau, seed):
    torch.manual_seed(seed)
    online, target = mlp_head(3, 4, 2), mlp_head(3, 4, 2)
    online(torch.randn(5, 3))  # online BatchNorm statistics move away from the target's
    before = copy.deepcopy(target)
    ema_update_(target, online, tau)
    for (name, xi), xi0, theta in zip(target.named_parameters(), before.parameters(), online.parameters()):
        expected = [tau * a + (1 - tau) * b for a, b in zip(xi0.flatten().tolist(), theta.flatten().tolist())]
        # float32 in place: tau and 1 - tau rounded, two products and a sum (fused or not, by CPU kernel), each
        # off by at most eps32 / 2 of the inputs' magnitude: 3 eps32 bounds it, also where the result nears 0
        magnitude = max(float(xi0.abs().max()), float(theta.abs().max()))
        atol = 3 * float(np.finfo(np.float32).eps) * magnitude
        np.testing.assert_allclose(xi.flatten().tolist(), expected, rtol=0, atol=atol, err_msg=name)
    for b_target, b_online in zip(target.buffers(), online.buffers()):
        assert torch.equal(b_target, b_online)  # running statistics are copied


def test_ema_extremes_and_bad_tau():
    torch.manual_seed(0)
    online, target = nn.Linear(2, 2), nn.Linear(2, 2)
    kept = copy.deepcopy(target)
    ema_update_(target, online, 1.0)
    assert torch.equal(target.weight, kept.weight)
    ema_update_(target, online, 0.0)
    assert torch.equal(target.weight, online.weight)
    with pytest.raises(ValueError, match="tau"):
        ema_update_(target, online, 1.5)


def test_target_decay_schedule():
    assert target_decay(0, 10, 0.99) == pytest.approx(0.99)
    assert target_decay(10, 10, 0.99) == pytest.approx(1.0)
    assert target_decay(5, 10, 0.9) == pytest.approx(0.95)
    values = [target_decay(k, 10, 0.99) for k in range(11)]
    assert values == sorted(values)
    for k in range(11):
        assert values[k] == pytest.approx(1 - 0.01 * (math.cos(math.pi * k / 10) + 1) / 2)
    with pytest.raises(ValueError, match="total_steps"):
        target_decay(0, 0)


# ---------------------------------------------------------------------- augmentations
def test_augment_shapes_range_and_determinism():
    x = torch.rand(6, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    for view in (VIEW1, VIEW2):
        a = augment(x, torch.Generator().manual_seed(1), **view)
        b = augment(x, torch.Generator().manual_seed(1), **view)
        c = augment(x, torch.Generator().manual_seed(2), **view)
        assert a.shape == x.shape and a.dtype == x.dtype
        assert float(a.min()) >= 0.0 and float(a.max()) <= 1.0
        assert torch.equal(a, b) and not torch.equal(a, c)
    same = x[:1].expand(4, -1, -1, -1).contiguous()
    out = augment(same, torch.Generator().manual_seed(3), **VIEW2)
    assert not torch.equal(out[0], out[1])  # each image draws its own transformation
    with pytest.raises(ValueError, match="float images"):
        augment((x * 255).to(torch.uint8), torch.Generator(), **VIEW1)


def test_augment_parts():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(4, 3, 32, 32, generator=g)
    gray = augment(x, g, blur_prob=0.0, solarize_prob=0.0, jitter_prob=0.0, gray_prob=1.0)
    assert torch.allclose(gray[:, 0], gray[:, 1]) and torch.allclose(gray[:, 1], gray[:, 2])
    solar = augment(torch.full((2, 3, 32, 32), 0.75), g, blur_prob=1.0, solarize_prob=1.0, jitter_prob=0.0)
    assert torch.allclose(solar, torch.full_like(solar, 0.25), atol=1e-6)  # constant image: blur keeps it


def test_gaussian_blur_matches_reference():
    """Per-image sigma, separable kernel, reflect padding: against a direct 2-D convolution."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 3, 12, 12, generator=g, dtype=torch.float64)
    sigma = torch.tensor([0.5, 1.5], dtype=torch.float64)
    got = _gaussian_blur(x, sigma)
    size = 3  # max(3, 10 % of 12 rounded to odd)
    r = size // 2
    for n in range(2):
        k1 = torch.tensor([math.exp(-(i * i) / (2 * float(sigma[n]) ** 2)) for i in range(-r, r + 1)])
        k1 = (k1 / k1.sum()).double()
        k2 = torch.outer(k1, k1)
        padded = torch.nn.functional.pad(x[n : n + 1], (r, r, r, r), mode="reflect")
        for c in range(3):
            expected = torch.nn.functional.conv2d(padded[:, c : c + 1], k2.view(1, 1, size, size))
            torch.testing.assert_close(got[n, c], expected[0, 0])


# ---------------------------------------------------------------------- the model
def test_byol_loss_matches_a_hand_written_forward():
    torch.manual_seed(0)
    model = BYOL(_tiny_encoder(), feature_dim=8, hidden_dim=16, projection_dim=4).double()
    v1, v2 = torch.rand(4, 3, 16, 16, dtype=torch.float64), torch.rand(4, 3, 16, 16, dtype=torch.float64)
    reference = copy.deepcopy(model)
    loss = model.loss(v1, v2)
    both = (torch.cat([v1, v2]) - reference.mean) / reference.std
    p = reference.predictor(reference.projector(reference.encoder(both).mean(dim=(2, 3))))
    z = reference.target_projector(reference.target_encoder(both).mean(dim=(2, 3)))
    expected = np.mean(
        [
            a + b
            for a, b in zip(
                _loss_reference(p[:4].tolist(), z[4:].tolist()), _loss_reference(p[4:].tolist(), z[:4].tolist())
            )
        ]
    )
    assert float(loss.detach()) == pytest.approx(expected, rel=1e-10)
    loss.backward()
    assert all(q.grad is None for q in model.target_encoder.parameters())
    assert all(q.grad is None for q in model.target_projector.parameters())
    assert model.encoder[0].weight.grad is not None and model.predictor[0].weight.grad is not None


def test_byol_target_starts_as_a_copy_and_follows_by_ema():
    torch.manual_seed(0)
    model = BYOL(_tiny_encoder(), feature_dim=8, hidden_dim=16, projection_dim=4)
    assert torch.equal(model.encoder[0].weight, model.target_encoder[0].weight)
    assert model.encoder[0].weight is not model.target_encoder[0].weight
    names = {id(q) for q in model.online_parameters()}
    assert names.isdisjoint(id(q) for q in model.target_encoder.parameters())
    optimizer = torch.optim.SGD(model.online_parameters(), lr=0.5)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(8, 3, 16, 16, generator=g)
    old_target = model.target_encoder[0].weight.clone()
    model.loss(augment(x, g, **VIEW1), augment(x, g, **VIEW2)).backward()
    optimizer.step()
    model.update_target(0.9)
    expected = 0.9 * old_target + 0.1 * model.encoder[0].weight
    torch.testing.assert_close(model.target_encoder[0].weight, expected)
    assert list(model.state_dict()) == list(copy.deepcopy(model).state_dict())  # no stray buffers (mean/std)
    assert "mean" not in model.state_dict()
