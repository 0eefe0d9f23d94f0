"""The compilation flags of every kernel in the package, in one place.

    kernel  a compiled function: numba.njit(cache=True). Cached on disk, so a run loads
            machine code instead of compiling it (lammps_agglom/__init__.py keys the cache
            directory on all compiled sources, since numba itself does not invalidate a
            kernel when one it calls changes).
    inline  the same, inlined into every compiled caller (numba inline="always"): for the
            small helpers of the hot loops, where a call would cost more than the body.

    on_disk current machine code of kernels in numba's cache: a run that loads them does not
            compile (the memory estimate counts a compilation: lammps/checks.py).
    ZERO, ONE, TWO, NONE   the integers 0, 1, 2 and -1 as int64 scalars, for a kernel to
            pass to another: a Python constant passed from compiled code is typed as that
            literal (Literal[int](0)), and the callee is compiled once more for it (the
            contact loop was compiled seven times in the suite, five since); a
            scalar of these is typed int64, as a variable is.

Imports nothing from the package.
"""
import numpy as np
from numba import njit

_FLAGS = dict(cache=True)
ZERO, ONE, TWO, NONE = np.int64(0), np.int64(1), np.int64(2), np.int64(-1)


def kernel(fn):
    """Decorator: compile fn with the package's flags."""
    return njit(**_FLAGS)(fn)


def inline(fn):
    """Decorator: compile fn with the package's flags, inlined into its compiled callers."""
    return njit(inline="always", **_FLAGS)(fn)


def on_disk(*kernels):
    """Whether numba's on-disk cache holds machine code of every one of `kernels` (functions
    of `kernel` or `inline`) that is current for its source file, so that a run loads them
    instead of compiling them. numba keeps the cache's index behind a private attribute; where
    it cannot be read the answer is False (a compilation is assumed)."""
    try:
        return all(bool(k._cache._cache_file._load_index()) for k in kernels)
    except Exception:  # numba's layout differs: assume the kernels compile
        return False
