"""Lazy public names for a package: one ``{name: module}`` table gives ``__getattr__`` and ``__dir__``.

A package lists its public names once, each with the submodule that defines it; a name's module is
imported on first access (so ``import ads_wrappers`` does not pay for torch) and the value is then
cached in the package's namespace::

    >>> namespace = {}
    >>> getattr_, dir_ = lazy_exports("json", {"JSONDecoder": "decoder"}, namespace)
    >>> import json.decoder
    >>> getattr_("JSONDecoder") is json.decoder.JSONDecoder and "JSONDecoder" in namespace
    True
    >>> dir_()
    ['JSONDecoder']
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    package: str, exports: Mapping[str, str], namespace: dict[str, Any]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The module-level ``__getattr__`` and ``__dir__`` of ``package`` (PEP 562).

    :param package: the package's ``__name__``
    :param exports: each public name with the submodule of ``package`` that defines it
    :param namespace: the package's ``globals()``, where a looked-up name is cached
    """

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
