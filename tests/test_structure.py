"""The shape of the code, as the design promises it (DESIGN.md): sizes, import direction, one public listing.

Counts follow DESIGN.md: a module has at most 600 lines; a function at most 70 and a class at most 300
lines of *code* (blank lines, comment lines and docstrings aside). The benchmarks are held to the same sizes.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ads_wrappers", "sb3_integration", "examples", "benchmarks")
MAX_MODULE_LINES, MAX_FUNCTION_CODE, MAX_CLASS_CODE = 600, 70, 300
#: what each package may not import (imports point one way: examples -> sb3_integration -> ads_wrappers)
FORBIDDEN = {
    "ads_wrappers": ("sb3_integration", "examples", "stable_baselines3", "sb3_contrib", "benchmarks"),
    "sb3_integration": ("examples", "benchmarks"),
    "examples": ("benchmarks",),
    "benchmarks": (),  # the benchmarks may measure every layer
}


def _modules() -> list[Path]:
    return sorted(p for package in PACKAGES for p in (ROOT / package).rglob("*.py"))


def _docstring_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and node.body:
            first = node.body[0]
            value = first.value if isinstance(first, ast.Expr) else None
            if isinstance(value, ast.Constant) and isinstance(value.value, str):
                lines.update(range(first.lineno, first.end_lineno + 1))
    return lines


def code_lines(node: ast.AST, source: list[str], docstrings: set[int]) -> int:
    """Lines of ``node`` that hold code: not blank, not a comment, not a docstring."""
    return sum(
        1
        for number in range(node.lineno, node.end_lineno + 1)
        if number not in docstrings and source[number - 1].strip() and not source[number - 1].strip().startswith("#")
    )


def test_code_lines_counts_code_only():
    text = 'def f():\n    """Doc\n    string."""\n\n    # a comment\n    return 1\n'
    tree = ast.parse(text)
    assert code_lines(tree.body[0], text.splitlines(), _docstring_lines(tree)) == 2


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_module_sizes(path: Path):
    text = path.read_text()
    source = text.splitlines()
    assert len(source) <= MAX_MODULE_LINES, f"{path.name}: {len(source)} lines (at most {MAX_MODULE_LINES}): split it"
    tree = ast.parse(text)
    docstrings = _docstring_lines(tree)
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            n = code_lines(node, source, docstrings)
            assert n <= MAX_FUNCTION_CODE, f"{path.name}:{node.lineno} {node.name}: {n} lines of code"
        elif isinstance(node, ast.ClassDef):
            n = code_lines(node, source, docstrings)
            assert n <= MAX_CLASS_CODE, f"{path.name}:{node.lineno} class {node.name}: {n} lines of code"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_point_one_way(path: Path):
    package = path.relative_to(ROOT).parts[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        for name in names:
            assert name.split(".")[0] not in FORBIDDEN[package], f"{path.name}:{node.lineno} imports {name}"


@pytest.mark.parametrize("package", ["ads_wrappers", "sb3_integration"])
def test_public_api_is_listed_once(package: str):
    module = importlib.import_module(package)
    exports = module._EXPORTS
    assert module.__all__ == sorted(exports)
    source = (ROOT / package / "__init__.py").read_text()
    for name, home in exports.items():
        assert source.count(f'"{name}"') == 1, f"{package}.{name} is written more than once in __init__.py"
        value = getattr(module, name)
        assert value is getattr(importlib.import_module(f"{package}.{home}"), name)
    with pytest.raises(AttributeError, match="no attribute"):
        module.not_a_public_name  # noqa: B018


@pytest.mark.parametrize("package", ["ads_wrappers", "ads_wrappers.envs", "sb3_integration"])
def test_type_checkers_see_the_lazy_table(package: str):
    """The ``if TYPE_CHECKING:`` imports of ``__init__.py`` are exactly the table's names, each from its module."""
    tree = ast.parse((ROOT / package.replace(".", "/") / "__init__.py").read_text())
    blocks = [node for node in tree.body if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING"]
    assert len(blocks) == 1, f"{package}/__init__.py needs one `if TYPE_CHECKING:` block"
    imported: dict[str, str] = {}
    for node in blocks[0].body:
        assert isinstance(node, ast.ImportFrom) and node.level == 1 and node.module, ast.unparse(node)
        for alias in node.names:
            assert alias.asname == alias.name, f"{ast.unparse(node)}: re-export as `{alias.name} as {alias.name}`"
            assert alias.name not in imported, f"{alias.name} is imported twice"
            imported[alias.name] = node.module
    assert imported == importlib.import_module(package)._EXPORTS
