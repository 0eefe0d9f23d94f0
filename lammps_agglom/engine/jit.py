"""The compilation flags of every kernel in the package, in one place.

    kernel  a compiled function: numba.njit(cache=True). Cached on disk, so a run loads
            machine code instead of compiling it (lammps_agglom/__init__.py keys the cache
            directory on all compiled sources, since numba itself does not invalidate a
            kernel when one it calls changes).
    inline  the same, inlined into every compiled caller (numba inline="always"): for the
            small helpers of the hot loops, where a call would cost more than the body.

Imports nothing from the package.
"""
from numba import njit

_FLAGS = dict(cache=True)


def kernel(fn):
    """Decorator: compile fn with the package's flags."""
    return njit(**_FLAGS)(fn)


def inline(fn):
    """Decorator: compile fn with the package's flags, inlined into its compiled callers."""
    return njit(inline="always", **_FLAGS)(fn)
