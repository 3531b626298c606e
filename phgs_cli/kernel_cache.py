"""Loading phgs's compiled kernels from numba's cache without numba's full start-up.

Before it loads a cached kernel, numba refreshes its compiler: it imports and registers every
lowering module it has (linear algebra, random generators, typed containers, datetime, ...)
in each new process, although machine code read from the cache needs none of them (what that
costs: ``benchmarks/results/kernel_cache_load.txt``). It needs only numba's runtime (the
allocator the kernels call), which the load below still starts. A kernel that is not cached
compiles as before (numba's compiler refreshes itself when it starts), and other packages'
kernels load as numba loads them.

numba runs :func:`install` ahead of its first dispatch in a process, through the
``numba_extensions`` entry point in ``pyproject.toml``, so neither ``import phgs_cli`` nor a
command that runs no kernel imports numba for it.
"""

from __future__ import annotations

import inspect

_installed = False


def _ours(cache) -> bool:
    module = getattr(getattr(cache, "_py_func", None), "__module__", "") or ""
    return module == "phgs_cli" or module.startswith("phgs_cli.")


def install() -> bool:
    """Load phgs's cached kernels with numba's runtime alone; idempotent.

    Returns:
        Whether the lighter load is in place (False where numba's internals differ from the
        ones this was written against; loading then stays numba's own).
    """
    global _installed
    if _installed:
        return True
    from numba.core import caching

    cache = getattr(caching, "Cache", None)
    needed = ("load_overload", "_load_overload", "_guard_against_spurious_io_errors")
    if cache is None or not all(callable(getattr(cache, a, None)) for a in needed):
        return False
    params = list(inspect.signature(cache._load_overload).parameters)
    if params != ["self", "sig", "target_context"]:
        return False
    try:
        from numba.core.runtime import rtsys
    except ImportError:
        return False
    numba_load = cache.load_overload

    def load_overload(self, sig, target_context):
        if not _ours(self):
            return numba_load(self, sig, target_context)
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)

    load_overload.__doc__ = numba_load.__doc__
    cache.load_overload = load_overload
    _installed = True
    return True
