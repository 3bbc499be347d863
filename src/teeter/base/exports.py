"""A package's public names, imported when first asked for (PEP 562), so that importing a package
loads none of its modules: ``teeter.learn`` stays torch-free until a learning name is used."""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping
from importlib import import_module
from pkgutil import iter_modules
from typing import Any


def lazy_exports(
    package: str, names: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]], list[str]]:
    """``__getattr__``, ``__dir__`` and ``__all__`` for ``package``, whose public ``names`` each live
    in the named submodule (``{"simulate": "simulation"}``); its submodules are reachable as
    attributes too (``teeter.learn.checkpoints``), imported on first use."""
    modules = {m.name for m in iter_modules(sys.modules[package].__path__) if not m.name.startswith("_")}
    clash = modules & set(names)
    if clash:
        raise ImportError(f"{package}: {sorted(clash)} name both a submodule and an export")

    def __getattr__(name: str) -> Any:
        if name in names:
            return getattr(import_module(f"{package}.{names[name]}"), name)
        if name in modules:
            return import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted({*names, *modules})

    return __getattr__, __dir__, sorted(names)
