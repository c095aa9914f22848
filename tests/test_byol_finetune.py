"""examples.finetune_encoder end to end on a tiny synthetic demo set: output, resume, atomicity, errors.

The command fine-tunes a ResNet-50 trunk of width 4 here (:data:`WIDTH`: the same keys and code, 1/256 of the
weights): a full one writes 94 MB per weights file and 280 MB per checkpoint, 2 GB for this module.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from ads_wrappers.demos import DemoSet
from ads_wrappers.encoders import IMAGENET_V1_FILENAME, ResNet50Encoder, ResNet50Trunk
from ads_wrappers.wrapper import ADSRewardWrapper
from examples import finetune_encoder
from examples.finetune_encoder import checkpoint_path, main

SIZE = 32
#: The trunk's width in these tests (ResNet-50: 64): every file the command writes is a few hundred kilobytes.
WIDTH = 4


@pytest.fixture(scope="module", autouse=True)
def small_trunk():
    """The command's ``--init random`` trunk at :data:`WIDTH` (an ``--init`` file brings its own width)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(finetune_encoder, "ResNet50Trunk", functools.partial(ResNet50Trunk, width=WIDTH))
        yield


def _views(rng: np.random.Generator, length: int) -> np.ndarray:
    """A moving bright square on a noisy background: (T, 32, 32, 3) uint8."""
    frames = rng.integers(0, 60, (length, SIZE, SIZE, 3), dtype=np.uint8)
    for t in range(length):
        frames[t, 4 + 3 * t : 10 + 3 * t, 8:16] = 230
    return frames


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> Path:
    rng = np.random.default_rng(0)
    observations = [rng.normal(size=(6, 4)).astype(np.float32) for _ in range(2)]
    demos = DemoSet(observations, cost_views=[_views(rng, 6) for _ in range(2)], metadata={"task": "synthetic"})
    return demos.save(tmp_path_factory.mktemp("demos") / "demos.npz")


def _argv(demos: Path, out: Path, *extra: str) -> list[str]:
    return [
        "--demos", str(demos), "--out", str(out), "--steps", "3", "--batch-size", "4", "--img-size", str(SIZE),
        "--hidden-dim", "16", "--projection-dim", "8", "--init", "random", "--no-progress", "--device", "cpu", *extra,
    ]  # fmt: skip


def _usage_error(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    return capsys.readouterr().err


def _trunk_state() -> dict[str, torch.Tensor]:
    return ResNet50Trunk(width=WIDTH).state_dict()


@pytest.fixture(scope="module")
def uninterrupted(demo_file, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "byol.pth"
    previous = torch.get_num_threads()
    torch.set_num_threads(1)  # as every test (conftest): the results depend on the thread count
    try:
        assert main(_argv(demo_file, out)) == out
    finally:
        torch.set_num_threads(previous)
    return out


def test_output_is_a_torchvision_resnet50_state_dict(uninterrupted):
    state = torch.load(uninterrupted, weights_only=True)
    assert {k: v.shape for k, v in state.items()} == {k: v.shape for k, v in _trunk_state().items()}
    assert not any(k.startswith("fc.") for k in state)
    torch.manual_seed(0)  # the seed's random initialisation, which training moved
    assert not torch.equal(state["layer4.2.conv3.weight"], _trunk_state()["layer4.2.conv3.weight"])
    assert not checkpoint_path(uninterrupted).exists()  # removed once the weights are written
    assert sorted(p.name for p in uninterrupted.parent.iterdir()) == ["byol.pth"]  # no temporaries left
    encoder = ResNet50Encoder(weights=uninterrupted)
    assert encoder.width == WIDTH  # the file's width
    assert encoder.encode(np.zeros((2, SIZE, SIZE, 3), np.uint8)).shape == (2, 32 * WIDTH)


class _ImageEnv(gym.Env):
    """Three steps of 32 px RGB frames (a stand-in for a pixel env whose frames are the cost view)."""

    observation_space = gym.spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return _views(np.random.default_rng(self.t), 4)[0], {}

    def step(self, action):
        self.t += 1
        return _views(np.random.default_rng(self.t), 4)[self.t], 0.0, False, self.t >= 3, {}


def test_output_plugs_into_the_wrapper_and_the_train_cli(uninterrupted, demo_file):
    from examples.run_setup import make_encoder
    from examples.train import build_parser

    demos = DemoSet.load(demo_file)
    env = ADSRewardWrapper(
        _ImageEnv(), [v.copy() for v in demos.cost_views], encoder=ResNet50Encoder(uninterrupted), on_unclaimed="ignore"
    )
    env.reset(seed=0)
    info = {}
    for _ in range(3):
        *_, info = env.step(np.zeros(1, np.float32))
    assert info["ads"]["costs"].shape == (2, 4, 6) and np.isfinite(info["ads"]["rewards"]).all()
    args = build_parser().parse_args(
        [
            "--task",
            "door-unlock-v3",
            "--obs",
            "pixels",
            "--cost-encoder",
            "resnet50",
            "--resnet-weights",
            str(uninterrupted),
        ]
    )
    encoder = make_encoder(args, "cpu")
    x = demos.cost_views[0]
    np.testing.assert_array_equal(encoder.encode(x), ResNet50Encoder(uninterrupted).encode(x))


@pytest.mark.slow
def test_resume_after_an_interruption_gives_the_same_weights(demo_file, uninterrupted, tmp_path, monkeypatch):
    out = tmp_path / "byol.pth"
    real_save = finetune_encoder.save_checkpoint

    def save_then_die(path, payload):
        real_save(path, payload)
        if payload["step"] == 2:
            raise KeyboardInterrupt  # killed right after the step-2 checkpoint

    monkeypatch.setattr(finetune_encoder, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        main(_argv(demo_file, out, "--checkpoint-every", "2"))
    assert not out.exists() and checkpoint_path(out).is_file()  # no half result, a checkpoint to resume
    assert torch.load(checkpoint_path(out), weights_only=True)["step"] == 2
    monkeypatch.setattr(finetune_encoder, "save_checkpoint", real_save)
    main(_argv(demo_file, out, "--checkpoint-every", "2", "--resume"))
    resumed, expected = torch.load(out, weights_only=True), torch.load(uninterrupted, weights_only=True)
    assert resumed.keys() == expected.keys()
    for key in expected:
        assert torch.equal(resumed[key], expected[key]), key


@pytest.mark.slow
def test_checkpoint_guards(demo_file, tmp_path, capsys, monkeypatch):
    out = tmp_path / "byol.pth"

    def die_at_first(path, payload):
        finetune_encoder.atomic_write(path, lambda f: torch.save(payload, f))
        raise KeyboardInterrupt

    monkeypatch.setattr(finetune_encoder, "save_checkpoint", die_at_first)
    with pytest.raises(KeyboardInterrupt):
        main(_argv(demo_file, out, "--checkpoint-every", "1"))
    monkeypatch.undo()
    err = _usage_error(capsys, _argv(demo_file, out))
    assert "byol.pth.ckpt exists" in err and "--resume" in err and "--overwrite" in err
    err = _usage_error(capsys, _argv(demo_file, out, "--resume", "--lr", "1e-3"))
    assert "cannot resume" in err and "--lr (0.0003 -> 0.001)" in err
    err = _usage_error(capsys, _argv(demo_file, out, "--resume", "--flip-prob", "0"))
    assert "--flip-prob (0.5 -> 0.0)" in err
    assert "exclude" in _usage_error(capsys, _argv(demo_file, out, "--resume", "--overwrite"))


def test_final_write_is_atomic(demo_file, tmp_path, monkeypatch):
    out = tmp_path / "byol.pth"
    out.write_bytes(b"previous weights")
    real_save = torch.save

    def fail_on_the_weights(obj, f, *args, **kwargs):
        if "conv1.weight" in obj:  # the final state_dict, not the checkpoint
            f.write(b"half a file")
            raise OSError("No space left on device")
        return real_save(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", fail_on_the_weights)
    with pytest.raises(OSError, match="No space"):
        main(_argv(demo_file, out))
    assert out.read_bytes() == b"previous weights"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["byol.pth", "byol.pth.ckpt"]  # no temporaries
    monkeypatch.setattr(torch, "save", real_save)
    main(_argv(demo_file, out, "--resume"))  # the finished checkpoint: only the write is redone
    assert set(torch.load(out, weights_only=True)) == set(_trunk_state())


def test_init_from_imagenet_file_and_path(demo_file, tmp_path, monkeypatch):
    torch.manual_seed(123)
    start = _trunk_state()  # stands in for the ImageNet weights: random values, no download
    hub = tmp_path / "hub"
    (hub / "checkpoints").mkdir(parents=True)
    torch.save(start, hub / "checkpoints" / IMAGENET_V1_FILENAME)
    torch.save({f"module.{k}": v for k, v in start.items()}, tmp_path / "init.pth")
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(hub))
    monkeypatch.setitem(sys.modules, "torchvision", None)  # the cached file is enough
    for init in ("imagenet", str(tmp_path / "init.pth")):
        out = tmp_path / f"out-{Path(init).stem}.pth"
        main([*_argv(demo_file, out, "--steps", "1", "--lr", "1e-12", "--weight-decay", "0"), "--init", init])
        got = torch.load(out, weights_only=True)
        for key in ("conv1.weight", "layer3.1.conv2.weight", "layer4.2.bn3.weight"):
            torch.testing.assert_close(got[key], start[key], rtol=0, atol=1e-8)  # started from those weights


def test_imagenet_unavailable_suggests_random(demo_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "empty-hub"))
    monkeypatch.setitem(sys.modules, "torchvision", None)
    monkeypatch.setitem(sys.modules, "torchvision.models", None)
    err = _usage_error(capsys, [*_argv(demo_file, tmp_path / "o.pth"), "--init", "imagenet"])
    assert "ImageNet ResNet-50 weights are unavailable" in err and "--init random" in err
    assert not (tmp_path / "o.pth").exists()


def test_bad_inputs_are_usage_errors(demo_file, tmp_path, capsys):
    out = tmp_path / "o.pth"
    err = _usage_error(capsys, _argv(tmp_path / "missing.npz", out))
    assert "--demos" in err and "missing.npz" in err and "not found" in err
    no_views = DemoSet([np.zeros((3, 4), np.float32)] * 2).save(tmp_path / "state.npz")
    err = _usage_error(capsys, _argv(no_views, out))
    assert "no cost views" in err and "--obs pixels" in err
    err = _usage_error(capsys, _argv(demo_file, out, "--batch-size", "13"))
    assert "only 12 frames for --batch-size 13" in err
    err = _usage_error(capsys, [*_argv(demo_file, out), "--init", str(tmp_path / "nothere.pth")])
    assert "--init" in err and "nothere.pth" in err and "'random'" in err
    assert "--batch-size must be >= 2" in _usage_error(capsys, _argv(demo_file, out, "--batch-size", "1"))
    assert "--img-size must be >= 32" in _usage_error(capsys, _argv(demo_file, out, "--img-size", "16"))
    assert "--crop-min-scale must lie in (0, 1]" in _usage_error(capsys, _argv(demo_file, out, "--crop-min-scale", "0"))
    assert "--flip-prob in [0, 1]" in _usage_error(capsys, _argv(demo_file, out, "--flip-prob", "2"))
    (tmp_path / "dir.pth").mkdir()
    assert "--out" in _usage_error(capsys, _argv(demo_file, tmp_path / "dir.pth"))
    assert not out.exists()


def test_load_frames_resizes_and_takes_the_newest_frame(tmp_path):
    rng = np.random.default_rng(1)
    stacked = rng.integers(0, 256, (4, 40, 40, 6), dtype=np.uint8)  # two stacked RGB frames
    path = DemoSet([np.zeros((4, 2), np.float32)], cost_views=[stacked]).save(tmp_path / "d.npz")
    frames = finetune_encoder.load_frames(path, None)
    assert frames.shape == (4, 3, 40, 40) and frames.dtype == torch.uint8
    np.testing.assert_array_equal(frames.permute(0, 2, 3, 1).numpy(), stacked[..., 3:])
    assert finetune_encoder.load_frames(path, 32).shape == (4, 3, 32, 32)
