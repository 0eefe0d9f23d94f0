"""engine/jit.py's on_disk (numba's cache holds current machine code of a kernel) and the
memory estimate's allowance for a compilation (lammps/checks.py COMPILE_BYTES). No LAMMPS."""
import os
import subprocess
import sys

from lammps_agglom.lammps import checks


def _on_disk_in_fresh_process(cache_dir, call_first):
    """jit.on_disk of a small kernel in a new process whose numba cache is cache_dir, after
    calling it once (which compiles it and writes it to the cache) or not."""
    code = ("from lammps_agglom.engine import jit\n"
            "import numpy as np\n"
            "from lammps_agglom.engine.ranks import _bucket_starts as k\n"
            "srt = np.array([0, 1], dtype=np.int32)\n"
            f"{'k(srt, np.int64(0), np.empty(3, dtype=np.int32))' if call_first else ''}\n"
            "print(jit.on_disk(k))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir)), timeout=300,
                         check=True)
    return out.stdout.split()[-1]


def test_on_disk_says_whether_a_kernel_would_compile(tmp_path):
    cache = tmp_path / "numba"
    assert _on_disk_in_fresh_process(cache, call_first=False) == "False"  # an empty cache
    assert _on_disk_in_fresh_process(cache, call_first=True) == "True"    # written by the call
    assert _on_disk_in_fresh_process(cache, call_first=False) == "True"   # and found again


def test_on_disk_of_something_numba_does_not_cache_is_false():
    from lammps_agglom.engine import jit
    assert jit.on_disk(len) is False


def test_the_estimate_counts_a_compilation_on_each_rank_here():
    warm = checks.memory_needed(10 ** 5, 12, 2, 4)
    assert checks.memory_needed(10 ** 5, 12, 2, 4, compiling=True) == \
        warm + 2 * checks.COMPILE_BYTES
