"""Package names loaded when first used (PEP 562 ``__getattr__``), so that importing a package
does not import what its heavier modules need (numba, torch, the generator)."""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module


def lazy_exports(package: str, names: dict[str, str]) -> Callable[[str], object]:
    """The ``__getattr__`` of ``package``.

    Args:
        package: the package's ``__name__``.
        names: each exported name and the module that defines it (a full module name, or
            one relative to ``package``).
    """

    def __getattr__(name: str):
        mod = names.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        full = mod if mod.startswith("phgs_cli") else f"{package}.{mod}"
        return getattr(import_module(full), name)

    return __getattr__
