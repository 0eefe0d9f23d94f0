"""lammps/lib.py: the packs' collectives (gather_arrays, pack_gather, pack_alltoall), under
mpirun with one process a rank: every array arrives bit for bit, in rank order, whatever its
rows (none on some ranks), columns (none) or values (NaN payloads, -0.0)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from lammps_agglom import launch
from lammps_agglom.lammps import lib

NRANKS = 3

MPI_PACKS = r"""
import json
import numpy as np
from mpi4py import MPI
from lammps_agglom.lammps.lib import gather_arrays, pack_alltoall, pack_gather
comm = MPI.COMM_WORLD
r, n = comm.rank, comm.size


def pack(src, dst, rows):
    # a triple of the packs' layout: ints (rows, 3), floats (rows, 2), frames (rows, 0); the
    # floats' bits name the source, the destination and the row, with a NaN payload and -0.0
    ints = np.arange(rows * 3, dtype=np.int64).reshape(rows, 3) + 1000 * src + 100 * dst
    bits = np.full((rows, 2), 0x7FF8000000000000, dtype=np.int64) + ints[:, :2]
    floats = bits.view(np.float64).copy()
    if rows:
        floats[0, 1] = -0.0
    return ints, floats, np.zeros((rows, 0))


def same(a, b):
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def checks():
    ok = []
    # rank r holds r rows (rank 0 none)
    got = gather_arrays(comm, pack(r, 0, r))
    ok.append(len(got) == n and all(all(same(x, y) for x, y in zip(got[q], pack(q, 0, q)))
                                    for q in range(n)))
    # pack_gather joins this process's packs first
    here = [pack(r, 0, r), pack(r, 1, 2)]
    got = pack_gather(comm)(here)
    ok.append(len(got) == 1 and len(got[0]) == n)
    for q in range(n):
        want = [np.concatenate([pack(q, 0, q)[i], pack(q, 1, 2)[i]]) for i in range(3)]
        ok.append(all(same(x, y) for x, y in zip(got[0][q], want)))
    # rank r sends (2 r + q) % 4 rows to rank q (itself among them): what it sends and what it
    # gets differ
    got = pack_alltoall(comm)([pack(r, q, (2 * r + q) % 4) for q in range(n)])
    ok.append(len(got) == n and all(
        all(same(x, y) for x, y in zip(got[q], pack(q, r, (2 * q + r) % 4))) for q in range(n)))
    return ok


try:
    ok = checks()
except Exception:  # one process failing would leave the others in a collective: end them all
    import traceback
    traceback.print_exc()
    comm.Abort(1)
got = comm.gather(ok)
if r == 0:  # the other ranks print nothing: rank 0's line is the last
    print(json.dumps(got))
"""


@pytest.mark.mpi
def test_packs_arrive_bit_for_bit_in_rank_order(tmp_path):
    cmd = launch.mpirun([sys.executable, "-c", MPI_PACKS], NRANKS)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=launch.env(),
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(got) == NRANKS
    assert all(len(ok) == 3 + NRANKS and all(ok) for ok in got), got


def test_words_are_the_arrays_bytes_and_refuse_other_widths():
    ints = np.arange(6, dtype=np.int64).reshape(3, 2)
    floats = np.array([[np.nan, -0.0, 1.5]])
    buf = lib._words([ints, floats[:, ::2]])  # a strided view is copied in order
    assert buf.tobytes() == ints.tobytes() + np.ascontiguousarray(floats[:, ::2]).tobytes()
    back = lib._arrays_of(buf, [3, 1], (ints, floats[:, ::2]))
    assert back[0].tobytes() == ints.tobytes() and back[1].shape == (1, 2)
    with pytest.raises(TypeError, match="8-byte"):
        lib._words([np.zeros(3, dtype=np.int32)])


_FREED = r"""
import sys
import numpy as np
from lammps_agglom.lammps import lib
if sys.argv[1] == "1":
    assert lib.give_back_large_blocks()
def rss():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1])
big = np.ones(3_000_000)
del big  # a 24 MB mapped block freed: glibc raises its threshold past the next array
a = np.ones(1_000_000)  # 8 MB, touched
before = rss()
del a
print(before - rss())
"""


@pytest.mark.skipif(not (sys.platform.startswith("linux")
                         and getattr(lib._LIBC, "mallopt", None) is not None),
                    reason="glibc's mallopt and /proc")
def test_a_freed_large_array_goes_back_to_the_system_once_the_threshold_is_fixed():
    """give_back_large_blocks (called at agglom_setup) fixes glibc's mmap threshold: an 8 MB
    array freed after a 24 MB one gives its pages back (RSS falls by about 8 MB), where
    glibc's own rising threshold keeps them on the heap (RSS stays)."""
    got = [int(subprocess.run([sys.executable, "-c", _FREED, arg], capture_output=True,
                              text=True, check=True).stdout) for arg in ("0", "1")]
    assert got[0] < 2000 and got[1] > 6000, got  # kB


def test_peak_resident_is_this_programs_own_not_its_parents():
    """lib.peak_resident (the summary's memory.peak_bytes): a program started by a process
    that holds 400 MB reports its own peak. getrusage's ru_maxrss keeps the parent's size
    across the exec (an lmp started by the test suite's pytest reported 1.9 GB)."""
    child = ("from lammps_agglom.lammps.lib import peak_resident; import resource; "
             "print(peak_resident(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)")
    parent = ("import subprocess, sys, numpy as np; big = np.ones(50_000_000); "
              f"print(subprocess.run([sys.executable, '-c', {child!r}], capture_output=True, "
              "text=True, check=True).stdout)")
    out = subprocess.run([sys.executable, "-c", parent], capture_output=True, text=True,
                         check=True, timeout=120).stdout.split()
    own, inherited = int(out[0]), int(out[1])
    assert 0 < own < 200e6, (own, inherited)  # the parent holds 400 MB
