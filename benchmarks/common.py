"""Shared helpers of the benchmark scripts: timing, tables and atomic JSON results."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch


def best_time(fn: Callable[[], Any], repeats: int, min_time: float = 0.0) -> tuple[float, Any]:
    """Smallest wall time of ``repeats`` calls (the least disturbed by other load) and the last result."""
    best, out, start = float("inf"), None, time.perf_counter()
    i = 0
    while i < repeats or time.perf_counter() - start < min_time:
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        i += 1
    return best, out


def machine_info() -> dict[str, Any]:
    """What the numbers were measured on."""
    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "machine": platform.machine(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def print_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Print and return a Markdown table."""
    cells = [[str(h) for h in headers]] + [[f"{c:.4g}" if isinstance(c, float) else str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |" for r in cells]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    text = "\n".join(lines)
    print(text)
    return text


REPO = Path(__file__).resolve().parents[1]


def recorded_settings(args: Any) -> dict[str, Any]:
    """A benchmark's settings as its JSON records them: paths relative to the repository (``..`` where they
    lie outside it), so the committed file holds no machine's absolute paths."""
    out: dict[str, Any] = {}
    for key, value in vars(args).items():
        if isinstance(value, Path):
            value = os.path.relpath(value.absolute(), REPO)
        out[key] = value
    return out
