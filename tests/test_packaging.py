"""Packaging: console entry points, the ``ads_examples`` install name, pytest settings, optional POT."""

from __future__ import annotations

import configparser
import importlib
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SETUP_CFG = configparser.ConfigParser()
SETUP_CFG.read(REPO_ROOT / "setup.cfg")


def _lines(section: str, key: str) -> list[str]:
    return [line.strip() for line in SETUP_CFG[section][key].splitlines() if line.strip()]


def _entry_points() -> dict[str, str]:
    return dict(line.split(" = ") for line in _lines("options.entry_points", "console_scripts"))


def _env(*paths: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([*map(str, paths), os.environ.get("PYTHONPATH", "")])}


def test_entry_points_are_declared_and_importable():
    points = _entry_points()
    assert set(points) == {"ads-train", "ads-demos", "ads-plot", "ads-finetune-encoder"}
    mapping = dict(line.split(" = ") for line in _lines("options", "package_dir"))
    assert mapping == {"ads_examples": "examples"}  # installed under a name of its own, not ``examples``
    assert "examples" not in _lines("options", "packages") and "ads_examples" in _lines("options", "packages")
    for target in points.values():
        module, func = target.split(":")
        assert module.split(".")[0] == "ads_examples"
        checkout_module = module.replace("ads_examples", mapping["ads_examples"], 1)  # the same files
        assert callable(getattr(importlib.import_module(checkout_module), func)), target


def test_examples_use_relative_imports_only():
    """So that the folder works both as ``examples`` (checkout) and ``ads_examples`` (installed)."""
    for path in (REPO_ROOT / "examples").glob("*.py"):
        assert not re.search(r"^\s*(from|import) examples\b", path.read_text(), re.M), path


@pytest.mark.slow
def test_examples_import_and_run_under_the_installed_name(tmp_path):
    (tmp_path / "ads_examples").symlink_to(REPO_ROOT / "examples", target_is_directory=True)
    code = "import sys, ads_examples.train as t; assert 'examples' not in sys.modules; print(t.cli.__module__)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=_env(tmp_path, REPO_ROOT), capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ads_examples.train"
    for module, prog in (
        ("train", "ads-train"), ("generate_demos", "ads-demos"), ("plot", "ads-plot"),
        ("finetune_encoder", "ads-finetune-encoder"),
    ):  # fmt: skip
        code = f"import sys; sys.argv = ['{prog}', '--help']; from ads_examples.{module} import cli; cli()"
        out = subprocess.run(
            [sys.executable, "-c", code], cwd=tmp_path, env=_env(tmp_path, REPO_ROOT), capture_output=True, text=True
        )
        assert out.returncode == 0 and out.stdout.startswith(f"usage: {prog}"), out.stderr


def test_pytest_prints_its_summary_and_collects_doctests():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    options = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert options["testpaths"] == ["tests", "ads_wrappers", "sb3_integration", "examples", "benchmarks"]
    assert "--doctest-modules" in options["addopts"] and "-q" not in options["addopts"].split()
    assert options["tmp_path_retention_policy"] == "failed"  # a run writes GBs; keep what failed only
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "ads_wrappers/atomic.py"],
        cwd=REPO_ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    assert re.search(r"^1 passed\b", out.stdout, re.M), out.stdout  # the module's doctest, and the summary line


def test_install_stops_before_the_venv_when_the_disk_is_too_small(tmp_path):
    (tmp_path / "scripts").mkdir()
    shutil.copy(REPO_ROOT / "scripts" / "install.sh", tmp_path / "scripts")
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "df").write_text("#!/bin/sh\necho 'Filesystem 1024-blocks Used Available Capacity Mounted'\n"
                             "echo '/dev/x 100000000 99000000 1048576 99% /'\n")  # fmt: skip
    (fake / "df").chmod(0o755)
    out = subprocess.run(
        ["bash", "scripts/install.sh"], cwd=tmp_path, capture_output=True, text=True,
        env={**os.environ, "PATH": f"{fake}{os.pathsep}{os.environ['PATH']}"},
    )  # fmt: skip
    assert out.returncode == 1
    assert "only 1024 MB free" in out.stderr and "Free some space" in out.stderr, out.stderr
    assert not (tmp_path / ".venv").exists()


def test_pot_is_not_a_core_dependency():
    requires = _lines("options", "install_requires")
    assert not any(re.match(r"pot\b", r, re.I) for r in requires)
    assert any(re.match(r"pot\b", r, re.I) for r in _lines("options.extras_require", "dev"))
    assert any(re.match(r"pot\b", r, re.I) for r in _lines("options.extras_require", "bench"))


@pytest.mark.slow
def test_core_imports_without_pot():
    code = (
        "import sys, pkgutil, importlib; sys.modules['ot'] = None\n"  # POT (top-level 'ot') cannot be imported
        "import ads_wrappers, sb3_integration\n"
        "for pkg in (ads_wrappers, sb3_integration):\n"
        "    for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
        "        importlib.import_module(info.name)\n"
        "ads_wrappers.OTRewarder, ads_wrappers.ADSRewardWrapper\n"
        "print('ok')"
    )
    pytest.importorskip("metaworld")  # ads_wrappers.envs.metaworld is among the modules walked
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_public_names_are_listed_once_and_imported_lazily():
    """``ads_wrappers._EXPORTS`` is the one listing of the public names; none is imported before it is used."""
    code = (
        "import sys, importlib, ads_wrappers, ads_wrappers.atomic\n"
        "assert 'torch' not in sys.modules, 'import ads_wrappers.atomic imported torch'\n"
        "exports = ads_wrappers._EXPORTS\n"
        "assert ads_wrappers.__all__ == sorted(exports)\n"
        "assert set(exports) <= set(dir(ads_wrappers))\n"
        "for name, module in exports.items():\n"
        "    value = getattr(ads_wrappers, name)\n"
        "    assert value is getattr(importlib.import_module('ads_wrappers.' + module), name), name\n"
        "    assert getattr(value, '__module__', 'ads_wrappers.' + module) == 'ads_wrappers.' + module, name\n"
        "print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
