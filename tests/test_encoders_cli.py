"""The cost-encoder choice of examples.train: --cost-encoder resnet50|r3m with --resnet-weights."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from ads_wrappers.encoders import R3MEncoder, ResNet50Encoder, ResNet50Trunk
from examples.run_setup import make_encoder
from examples.run_spec import resolve_args
from examples.train import build_parser
from examples.train import main as train_main

TINY = ["--task", "door-unlock-v3", "--num-demos", "2", "--no-progress", "--torch-threads", "1"]


def _args(*extra: str):
    return resolve_args(build_parser().parse_args([*TINY, *extra]))


def _error(capsys, tmp_path: Path, *extra: str) -> str:
    argv = [*TINY, *extra, "--demo-dir", str(tmp_path / "demos"), "--logdir", str(tmp_path / "runs")]
    with pytest.raises(SystemExit) as info:
        train_main(argv)
    assert info.value.code == 2
    assert not (tmp_path / "demos").exists()  # failed before recording demos
    return capsys.readouterr().err


#: The width of the trunks written to files here (ResNet-50: 64; the loading code is the same at every width).
WIDTH = 4


def _fake_r3m(path: Path) -> dict[str, torch.Tensor]:
    torch.manual_seed(3)
    state = ResNet50Trunk(width=WIDTH).state_dict()
    heads = {"module.lang_rew.0.weight": torch.zeros(2, 2), "module.lang_enc.bias": torch.zeros(2)}
    torch.save({"r3m": {**{f"module.convnet.{k}": v for k, v in state.items()}, **heads}}, path)
    return state


def test_r3m_from_the_cli(tmp_path):
    state = _fake_r3m(tmp_path / "model.pt")
    args = _args("--obs", "pixels", "--cost-encoder", "r3m", "--resnet-weights", str(tmp_path / "model.pt"))
    assert args.uses_cost_view
    encoder = make_encoder(args, "cpu")
    assert isinstance(encoder, R3MEncoder)
    assert all(torch.equal(encoder.state_dict()[k], v) for k, v in state.items())
    frames = np.random.default_rng(0).integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    assert encoder.encode(frames).shape == (2, 32 * WIDTH)
    state_args = _args("--obs", "state", "--cost-encoder", "r3m", "--resnet-weights", str(tmp_path / "model.pt"))
    assert state_args.uses_cost_view  # R3M on state runs compares renders, as resnet50 does


def test_resnet50_with_a_local_file_from_the_cli(tmp_path):
    torch.manual_seed(4)
    torch.save(ResNet50Trunk(width=WIDTH).state_dict(), tmp_path / "byol.pth")
    encoder = make_encoder(_args("--obs", "pixels", "--resnet-weights", str(tmp_path / "byol.pth")), "cpu")
    assert type(encoder) is ResNet50Encoder and not encoder.pool


def test_r3m_without_weights_names_the_flag(tmp_path, capsys):
    err = _error(capsys, tmp_path, "--obs", "pixels", "--cost-encoder", "r3m")
    assert "--cost-encoder r3m needs --resnet-weights /path/to/model.pt" in err


def test_missing_weights_files_name_the_flag(tmp_path, capsys):
    err = _error(capsys, tmp_path, "--obs", "pixels", "--cost-encoder", "r3m", "--resnet-weights", "gone/model.pt")
    assert "--resnet-weights gone/model.pt" in err and "R3M weights file not found" in err
    err = _error(capsys, tmp_path, "--obs", "pixels", "--resnet-weights", str(tmp_path / "missing.pth"))
    assert f"--resnet-weights {tmp_path / 'missing.pth'}" in err and "--cost-encoder identity" in err
    assert "--resnet-weights PATH" in err
    torch.save({"not": "r3m"}, tmp_path / "other.pt")
    err = _error(
        capsys, tmp_path, "--obs", "pixels", "--cost-encoder", "r3m", "--resnet-weights", str(tmp_path / "other.pt")
    )
    assert "not R3M's model.pt" in err


def test_help_lists_the_encoders(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "{identity,resnet50,r3m,state}" in out and "finetune_encoder" in out
