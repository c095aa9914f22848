"""Tests for ads_wrappers.encoders: identity encoder, pure-torch ResNet-50 trunk, weight loading."""

from __future__ import annotations

import math
import sys
import types
import urllib.error

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ads_wrappers.encoders import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    IMAGENET_V1_FILENAME,
    IdentityEncoder,
    R3MEncoder,
    ResNet50Encoder,
    WeightsUnavailableError,
    make_encoder,
    r3m_state_dict,
)


def _random_encoder(**kwargs) -> ResNet50Encoder:
    torch.manual_seed(0)
    with pytest.warns(UserWarning, match="randomly initialised"):
        return ResNet50Encoder(weights=None, **kwargs)


@pytest.fixture(scope="module")
def encoder() -> ResNet50Encoder:
    return _random_encoder()


#: The width of the trunks whose weights the tests write to files (ResNet-50: 64). The loading code is the
#: same at every width; a width-4 file is 0.4 MB where a ResNet-50's is 94 MB.
SMALL_WIDTH = 4


@pytest.fixture(scope="module")
def small() -> ResNet50Encoder:
    """A randomly initialised encoder of :data:`SMALL_WIDTH`: the weights the file tests save and load."""
    return _random_encoder(width=SMALL_WIDTH)


# Float32 convolutions of the same frames in another batch size (or on another CPU) use other kernels, which
# sum each output's K products in another order: that moves it by about eps32 * sqrt(K) of the layer's output
# scale (rounding errors add like a random walk; eps32 * K is the worst case), and the errors of the network's
# D layers add up. ResNet-50: K <= 512 * 3 * 3 = 4608 (layer4's 3x3 convs), D = 53 convolutions, so
# D * sqrt(K) * eps32 = 4.3e-4 of the features' RMS. Measured here: 4.4e-6 of the RMS between batch sizes
# 1, 2 and 5 and against a float64 forward pass; on an AMD EPYC 2.3e-5 absolute, the same order. A chunk
# that is shuffled or misaligned moves features by the difference between frames, about the RMS.
_RESNET_FLOAT32_TOLERANCE = 53 * math.sqrt(512 * 3 * 3) * float(np.finfo(np.float32).eps)


def _feature_atol(features: np.ndarray) -> float:
    """Absolute tolerance of float32 ResNet-50 features whose kernels may differ (see above)."""
    return _RESNET_FLOAT32_TOLERANCE * float(np.sqrt(np.mean(np.square(features, dtype=np.float64))))


def _frames(batch: int, size: int, stack: int = 1, seed: int = 0) -> np.ndarray:
    """Channels-last uint8 frame stacks (B, H, W, 3 * stack)."""
    return np.random.default_rng(seed).integers(0, 256, (batch, size, size, 3 * stack), dtype=np.uint8)


# ---------------------------------------------------------------------- identity
@settings(max_examples=30, deadline=None)
@given(
    batch=st.integers(0, 4),
    shape=st.lists(st.integers(1, 4), min_size=0, max_size=3),
    dtype=st.sampled_from([np.uint8, np.int64, np.float64, np.float32]),
    as_tensor=st.booleans(),
)
def test_identity_encoder_flattens(batch, shape, dtype, as_tensor):
    x = np.arange(batch * int(np.prod(shape, dtype=np.int64))).reshape(batch, *shape).astype(dtype)
    out = IdentityEncoder()(torch.from_numpy(x) if as_tensor else x)
    assert out.dtype == np.float32
    assert out.shape == (batch, IdentityEncoder().output_dim(tuple(shape)))
    np.testing.assert_array_equal(out.ravel(), x.ravel().astype(np.float32))
    np.testing.assert_array_equal(IdentityEncoder().encode(x, batch_size=1), out)


def test_identity_encoder_rejects_scalar():
    with pytest.raises(ValueError, match="batch"):
        IdentityEncoder()(np.float32(1.0))


# ---------------------------------------------------------------------- architecture / keys
_EXPECTED_SHAPES = {
    "conv1.weight": (64, 3, 7, 7),
    "bn1.running_mean": (64,),
    "layer1.0.conv1.weight": (64, 64, 1, 1),
    "layer1.0.downsample.0.weight": (256, 64, 1, 1),
    "layer1.0.downsample.1.num_batches_tracked": (),
    "layer2.0.conv2.weight": (128, 128, 3, 3),
    "layer2.3.conv3.weight": (512, 128, 1, 1),
    "layer3.5.bn2.weight": (256,),
    "layer4.0.downsample.0.weight": (2048, 1024, 1, 1),
    "layer4.2.bn3.running_var": (2048,),
}


def test_state_dict_has_torchvision_keys_and_shapes(encoder):
    state = encoder.state_dict()
    assert len(state) == 318  # torchvision resnet50: 320 entries minus fc.weight, fc.bias
    assert sum(p.numel() for p in encoder.parameters()) == 23_508_032  # 25,557,032 minus fc
    for key, shape in _EXPECTED_SHAPES.items():
        assert tuple(state[key].shape) == shape, key
    per_prefix = {p: sum(k.startswith(p + ".") for k in state) for p in ("layer1", "layer2", "layer3", "layer4")}
    assert per_prefix == {"layer1": 60, "layer2": 78, "layer3": 114, "layer4": 60}
    assert not any(k.startswith(("fc.", "mean", "std")) for k in state)
    assert sum(k.endswith("num_batches_tracked") for k in state) == 53


def test_v15_stride_on_3x3_conv(encoder):
    for name in ("layer2", "layer3", "layer4"):
        block = getattr(encoder, name)[0]
        assert block.conv1.stride == (1, 1) and block.conv2.stride == (2, 2)
        assert block.downsample[0].stride == (2, 2)
    assert encoder.layer1[0].conv2.stride == (1, 1)


def test_frozen_and_always_eval(encoder):
    encoder.train()
    assert not encoder.training and not any(m.training for m in encoder.modules())
    assert not any(p.requires_grad for p in encoder.parameters())
    out = encoder(_frames(1, 32))
    assert not out.requires_grad and out.grad_fn is None
    assert encoder.device == torch.device("cpu")


# ---------------------------------------------------------------------- input handling
def test_output_dim_and_224px(encoder):
    assert encoder.output_dim((224, 224, 9)) == 100_352
    assert encoder.output_dim((3, 64, 50)) == 2048 * 2 * 2
    out = encoder.encode(_frames(1, 224))
    assert out.shape == (1, 100_352) and out.dtype == np.float32
    assert np.isfinite(out).all()


def test_layouts_and_input_types_agree(encoder):
    last = _frames(2, 64, stack=3)
    first = np.ascontiguousarray(last.transpose(0, 3, 1, 2))
    ref = encoder.encode(last)
    assert ref.shape == (2, 2048 * 2 * 2)
    for batch in (first, torch.from_numpy(first), torch.from_numpy(last)):
        np.testing.assert_array_equal(encoder.encode(batch), ref)
    explicit = _random_encoder(channels_last=False)
    np.testing.assert_array_equal(explicit.encode(first), ref)


def test_only_last_frame_is_encoded(encoder):
    x = _frames(2, 32, stack=3)
    y = x.copy()
    y[..., :6] = 255 - y[..., :6]
    np.testing.assert_array_equal(encoder.encode(x), encoder.encode(y))
    np.testing.assert_array_equal(encoder.encode(x), encoder.encode(x[..., 6:]))
    z = x.copy()
    z[..., 6:] = 255 - z[..., 6:]
    assert not np.allclose(encoder.encode(x), encoder.encode(z))


def test_preprocess_scales_and_normalises(encoder):
    x = _frames(2, 8, stack=2)
    expected = (x[..., 3:].transpose(0, 3, 1, 2) / 255.0 - np.reshape(IMAGENET_MEAN, (1, 3, 1, 1))) / np.reshape(
        IMAGENET_STD, (1, 3, 1, 1)
    )
    np.testing.assert_allclose(encoder.preprocess(x).numpy(), expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(encoder.preprocess(x / 255.0).numpy(), expected, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        encoder.preprocess(x.astype(np.float32))


@pytest.mark.parametrize(
    ("shape", "match"),
    [
        ((2, 9, 32, 9), "channel axis"),  # both candidates equal
        ((2, 32, 32, 32), "channel axis"),  # no multiple of 3
        ((2, 32, 32), "4 dims"),
    ],
)
def test_ambiguous_or_bad_shapes_raise(encoder, shape, match):
    with pytest.raises(ValueError, match=match):
        encoder.encode(np.zeros(shape, np.uint8))


def test_explicit_layout_checks_channels():
    enc = _random_encoder(channels_last=True)
    with pytest.raises(ValueError, match="3 \\* k RGB channels"):
        enc.encode(np.zeros((1, 9, 32, 32), np.uint8))
    np.testing.assert_equal(enc.encode(np.zeros((1, 9, 32, 9), np.uint8)).shape, (1, 2048))


def test_encode_chunks_match_one_batch(encoder):
    x = _frames(5, 32, stack=2, seed=3)
    whole = encoder.encode(x, batch_size=5)
    atol = _feature_atol(whole)
    for batch_size in (1, 2, 3):
        np.testing.assert_allclose(encoder.encode(x, batch_size=batch_size), whole, rtol=0, atol=atol)
    # the tolerance still tells frames apart: a misaligned or shuffled chunk would fail
    assert not np.allclose(np.roll(whole, 1, axis=0), whole, rtol=0, atol=atol)
    assert not np.allclose(whole[[0, 1, 3, 2, 4]], whole, rtol=0, atol=atol)
    assert encoder.encode(x[:0]).shape == (0, 2048)
    with pytest.raises(ValueError, match="batch_size"):
        encoder.encode(x, batch_size=0)


# ---------------------------------------------------------------------- weights
def test_weights_file_round_trip_exact(small, tmp_path):
    x = _frames(2, 32, seed=5)
    torch.save(small.state_dict(), tmp_path / "w.pth")
    loaded = ResNet50Encoder(weights=tmp_path / "w.pth")
    assert loaded.width == SMALL_WIDTH and loaded.output_dim((32, 32, 3)) == 32 * SMALL_WIDTH
    assert torch.equal(loaded(x), small(x))
    torch.manual_seed(1)
    with pytest.warns(UserWarning):
        other = ResNet50Encoder(weights=None, width=SMALL_WIDTH)
    assert not torch.equal(other(x), small(x))
    with pytest.raises(RuntimeError, match="size mismatch"):  # a file is refused at a width it does not have
        ResNet50Encoder(weights=tmp_path / "w.pth", width=64)


def test_weights_checkpoint_dict_with_fc_and_module_prefix(small, tmp_path):
    state = {f"module.{k}": v for k, v in small.state_dict().items()}
    state["module.fc.weight"], state["module.fc.bias"] = torch.zeros(10, 32 * SMALL_WIDTH), torch.zeros(10)
    torch.save({"state_dict": state, "epoch": 90}, tmp_path / "ckpt.pth")
    loaded = ResNet50Encoder(weights=str(tmp_path / "ckpt.pth"))
    x = _frames(1, 32, seed=6)
    assert torch.equal(loaded(x), small(x))


def test_weights_without_num_batches_tracked(encoder, tmp_path):
    """The original resnet50-0676ba61.pth predates BatchNorm's num_batches_tracked buffer."""
    state = {k: v for k, v in encoder.state_dict().items() if not k.endswith("num_batches_tracked")}
    assert len(state) == 318 - 53
    loaded = _random_encoder()
    loaded.load_torchvision_state_dict(state)
    x = _frames(1, 32, seed=4)
    assert torch.equal(loaded(x), encoder(x))


def test_weights_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.pth"):
        ResNet50Encoder(weights=tmp_path / "nothere.pth")


def test_weights_wrong_state_dict(small, tmp_path):
    state = dict(small.state_dict())
    del state["layer4.2.bn3.running_var"]
    state["layer5.0.conv1.weight"] = torch.zeros(1)
    torch.save(state, tmp_path / "bad.pth")
    with pytest.raises(RuntimeError, match="not a torchvision ResNet-50.*layer4.2.bn3.running_var"):
        ResNet50Encoder(weights=tmp_path / "bad.pth")
    torch.save([1, 2, 3], tmp_path / "list.pth")
    with pytest.raises(RuntimeError, match="not a state_dict"):
        ResNet50Encoder(weights=tmp_path / "list.pth")


@pytest.fixture
def hub_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    return tmp_path / "hub"


def _fake_torchvision(monkeypatch, get_state_dict) -> list[dict]:
    calls: list[dict] = []

    def recorder(**kwargs):
        calls.append(kwargs)
        return get_state_dict()

    weights = types.SimpleNamespace(IMAGENET1K_V1=types.SimpleNamespace(get_state_dict=recorder))
    models = types.ModuleType("torchvision.models")
    models.ResNet50_Weights = weights
    package = types.ModuleType("torchvision")
    package.models = models
    monkeypatch.setitem(sys.modules, "torchvision", package)
    monkeypatch.setitem(sys.modules, "torchvision.models", models)
    return calls


def test_imagenet_without_torchvision_says_what_to_do(hub_dir, monkeypatch):
    monkeypatch.setitem(sys.modules, "torchvision", None)
    monkeypatch.setitem(sys.modules, "torchvision.models", None)
    with pytest.raises(WeightsUnavailableError) as info:
        ResNet50Encoder(weights="imagenet")
    message = str(info.value)
    assert isinstance(info.value, RuntimeError)
    assert "pip install torchvision" in message and IMAGENET_V1_FILENAME in message
    assert str(hub_dir / "checkpoints") in message and 'weights="/path/to/resnet50.pth"' in message
    assert "--resnet-weights /path/to/resnet50.pth" in message  # the CLI's own flag, not only the Python keyword


def test_imagenet_download_failure_offline(hub_dir, monkeypatch):
    def offline():
        raise urllib.error.URLError("[Errno -3] Temporary failure in name resolution")

    calls = _fake_torchvision(monkeypatch, offline)
    with pytest.raises(WeightsUnavailableError, match="download failed.*name resolution") as info:
        ResNet50Encoder(weights="imagenet", progress=False)
    assert calls == [{"progress": False}]
    assert str(hub_dir / "checkpoints") in str(info.value)


def test_imagenet_via_torchvision_weights_api(encoder, hub_dir, monkeypatch):
    state = dict(encoder.state_dict())
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 2048), torch.zeros(1000)
    calls = _fake_torchvision(monkeypatch, lambda: state)
    loaded = make_encoder("ResNet50", weights="imagenet")
    assert calls == [{"progress": True}]
    x = _frames(1, 32, seed=7)
    assert torch.equal(loaded(x), encoder(x))


def test_imagenet_from_hub_cache_without_torchvision(small, hub_dir, monkeypatch):
    (hub_dir / "checkpoints").mkdir(parents=True)
    torch.save(small.state_dict(), hub_dir / "checkpoints" / IMAGENET_V1_FILENAME)  # the cached file is read
    monkeypatch.setitem(sys.modules, "torchvision", None)
    loaded = ResNet50Encoder(weights="imagenet")
    x = _frames(1, 32, seed=8)
    assert torch.equal(loaded(x), small(x))


def _torchvision():
    try:
        import torchvision
    except Exception as e:  # missing, or a build that does not match the installed torch
        pytest.skip(f"torchvision unavailable: {e}")
    return torchvision


def test_matches_torchvision_resnet50_trunk():
    torchvision = _torchvision()
    torch.manual_seed(2)
    reference = torchvision.models.resnet50(weights=None).eval()
    with torch.no_grad():  # non-trivial BN statistics, so the check covers running_mean/var too
        for m in reference.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
    ours = _random_encoder()
    ours.load_torchvision_state_dict(reference.state_dict())
    expected_keys = {k: tuple(v.shape) for k, v in reference.state_dict().items() if not k.startswith("fc.")}
    assert {k: tuple(v.shape) for k, v in ours.state_dict().items()} == expected_keys
    x = _frames(2, 64, seed=9)
    trunk = torch.nn.Sequential(*list(reference.children())[:-2])
    with torch.no_grad():
        expected = trunk(ours.preprocess(x)).flatten(1)
    torch.testing.assert_close(ours(x), expected)


def test_make_encoder():
    assert isinstance(make_encoder("identity"), IdentityEncoder)
    with pytest.warns(UserWarning):
        assert isinstance(make_encoder("resnet50", weights=None), ResNet50Encoder)
    with pytest.raises(ValueError, match="identity.*r3m.*resnet50"):
        make_encoder("clip")
    with pytest.raises(ValueError, match="R3MEncoder needs the path of R3M's model.pt.*--resnet-weights"):
        make_encoder("r3m")


# ---------------------------------------------------------------------- pooling, R3M
def test_pooled_output_is_the_spatial_mean(encoder, small, tmp_path):
    x = _frames(3, 64, seed=11)
    assert encoder.output_dim((64, 64, 3)) == 2048 * 2 * 2  # ResNet-50's own sizes: flattened and pooled
    assert _random_encoder(pool=True).output_dim((64, 64, 3)) == 2048
    torch.save(small.state_dict(), tmp_path / "w.pth")
    pooled = ResNet50Encoder(weights=tmp_path / "w.pth", pool=True)
    channels = 32 * SMALL_WIDTH
    assert pooled.output_dim((64, 64, 3)) == channels and pooled.encode(x).shape == (3, channels)
    expected = small(x).view(3, channels, 2, 2).mean(dim=(2, 3))
    torch.testing.assert_close(pooled(x), expected)


def _fake_r3m_checkpoint(encoder: ResNet50Encoder, path, prefix: str = "module.convnet.") -> None:
    """R3M's model.pt layout: {"r3m": DataParallel state_dict of convnet + language heads, "optimizer": ...}."""
    state = {f"{prefix}{k}": v.clone() for k, v in encoder.state_dict().items()}
    state["module.lang_enc.modelgenerator.weight"] = torch.zeros(4, 4)
    state["module.lang_rew.0.weight"] = torch.zeros(8, 8)
    state["module.lang_rew.0.bias"] = torch.zeros(8)
    optimizer = {"state": {}, "param_groups": [{"lr": 1e-4, "params": [0, 1]}]}
    torch.save({"r3m": state, "optimizer": optimizer}, path)


def test_r3m_loads_the_convnet_and_pools(small, tmp_path):
    encoder = small
    _fake_r3m_checkpoint(encoder, tmp_path / "model.pt")
    r3m = make_encoder("r3m", weights=tmp_path / "model.pt")
    assert isinstance(r3m, R3MEncoder) and r3m.pool
    x = _frames(2, 64, stack=3, seed=12)  # frame stacks: the newest frame is encoded, as for ResNet50Encoder
    assert r3m.output_dim(x.shape[1:]) == 32 * SMALL_WIDTH
    expected = encoder.trunk(encoder.preprocess(x)).mean(dim=(2, 3))
    torch.testing.assert_close(r3m(x), expected)
    np.testing.assert_allclose(
        r3m.encode(x, batch_size=1), expected.numpy(), rtol=0, atol=_feature_atol(expected.numpy())
    )
    state = r3m_state_dict(tmp_path / "model.pt")
    assert set(state) == set(encoder.state_dict()) and not any("lang" in k for k in state)
    _fake_r3m_checkpoint(encoder, tmp_path / "plain.pt", prefix="convnet.")  # saved without DataParallel
    assert torch.equal(R3MEncoder(weights=str(tmp_path / "plain.pt"))(x), r3m(x))


def test_r3m_errors_name_the_flag_and_the_problem(small, tmp_path):
    encoder = small
    with pytest.raises(FileNotFoundError, match="nothere.pt.*--cost-encoder r3m --resnet-weights"):
        R3MEncoder(weights=tmp_path / "nothere.pt")
    with pytest.raises(ValueError, match="--resnet-weights /path/to/model.pt"):
        R3MEncoder(weights="imagenet")
    torch.save(encoder.state_dict(), tmp_path / "torchvision.pth")
    with pytest.raises(RuntimeError, match="not R3M's model.pt.*'r3m'"):
        R3MEncoder(weights=tmp_path / "torchvision.pth")
    torch.save({"r3m": {"module.lang_rew.0.weight": torch.zeros(1)}}, tmp_path / "heads.pt")
    with pytest.raises(RuntimeError, match=r"no module\.convnet\.\* \(ResNet-50\) keys"):
        R3MEncoder(weights=tmp_path / "heads.pt")
    small = {f"module.convnet.{k}": v for k, v in encoder.state_dict().items() if not k.startswith("layer4")}
    torch.save({"r3m": small}, tmp_path / "r18.pt")
    with pytest.raises(RuntimeError, match="not a torchvision ResNet-50.*missing keys"):
        R3MEncoder(weights=tmp_path / "r18.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(RuntimeError, match="not a weights file torch can read safely.*R3M") as info:
        R3MEncoder(weights=tmp_path / "junk.pt")
    assert "weights_only" not in str(info.value)  # never torch's advice to load the file unsafely


def test_missing_weights_file_names_the_cli_flag(tmp_path):
    with pytest.raises(FileNotFoundError, match="--resnet-weights PATH"):
        ResNet50Encoder(weights=tmp_path / "nothere.pth")
