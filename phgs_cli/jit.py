"""Numba settings the kernels share."""


def prange_only() -> dict[str, bool]:
    """``parallel=`` options that parallelise only a kernel's explicit prange loops.

    Every parallel kernel parallelises its own outer loop with prange; numba's automatic
    parallelisation of the array expressions inside it (np.zeros, slices, arithmetic) adds
    nothing at run time and a sixth of the compile time of a first ``phgs compact`` (cold
    cache: 69 s against 85 s on the 2-core machine, loaded; forward + backward at equal
    speed). A new dict each call: numba pops the keys of the one it is given.
    """
    return {
        "prange": True,
        "comprehension": False,
        "reduction": False,
        "inplace_binop": False,
        "setitem": False,
        "numpy": False,
        "stencil": False,
        "fusion": False,
    }
