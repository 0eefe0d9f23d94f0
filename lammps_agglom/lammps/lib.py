"""LAMMPS access shared by the layer: the handle of a pointer, the communicator and the
gathers of arrays over it, -var text, and the one way a failure outside the time loop ends
the input."""
from __future__ import annotations

import contextlib
import ctypes
import errno

from .wiring import END_LABEL  # the label that ends the input files


class AgglomError(RuntimeError):
    """A user-facing error: printed as one ERROR line, then LAMMPS stops every rank."""


# What a failed write of a file means, for the errors a user can act on; others give the
# system's own text.
_OS_REASONS = {errno.ENOSPC: "the disk is full (No space left on device)",
               errno.EDQUOT: "the disk quota is exceeded (Disk quota exceeded)",
               errno.EROFS: "the file system is read-only",
               errno.EACCES: "permission denied"}


def os_error_text(exc, path, what=None):
    """One line for an OSError on `path` (what: the -var that names it, if any): the file,
    what the error means, and what to do."""
    reason = _OS_REASONS.get(exc.errno, exc.strerror or str(exc))
    named = f"{path} ({what})" if what else str(path)
    fix = ("free space on that disk or write to another" if exc.errno in
           (errno.ENOSPC, errno.EDQUOT) else "write to another folder")
    return (f"cannot write {named}: {reason}; {fix}: the files written so far are kept, and "
            "a run that wrote restarts continues from its last one (-var resume)")


@contextlib.contextmanager
def writing(path, what=None):
    """Our writes of the run's files: an OSError becomes the AgglomError naming the file."""
    try:
        yield
    except OSError as exc:
        raise AgglomError(os_error_text(exc, path, what)) from None


def lmp_of(ptr):
    from lammps import lammps
    return lammps(ptr=ptr)


def comm_of(lmp):
    try:
        from mpi4py import MPI
        comm = lmp.get_mpi_comm()
        return comm if comm is not None else MPI.COMM_WORLD
    except Exception:  # mpi4py missing: serial only
        return None


def gather_rows(comm, local):
    """Every rank's rows of `local` (an (m_k, ...) array of one dtype, C order), in rank order,
    as one array on every rank. Counted in rows (an MPI type of one row's bytes), so that
    MPI's int counts hold 2^31 rows a rank, not 2^31 bytes."""
    from mpi4py import MPI
    import numpy as np
    row = local.dtype.itemsize * int(np.prod(local.shape[1:], dtype=np.int64))
    counts = np.array(comm.allgather(len(local)), dtype=np.int64)
    out = np.empty((int(counts.sum()),) + local.shape[1:], dtype=local.dtype)
    if row == 0:  # rows without columns: nothing to move but their counts
        return out
    displs = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rowtype = MPI.BYTE.Create_contiguous(row).Commit()
    try:
        comm.Allgatherv([local, len(local), rowtype], [out, counts, displs, rowtype])
    finally:
        rowtype.Free()
    return out


def _words(arrays):
    """The arrays (of 8-byte items) one after another as one buffer of 8-byte words."""
    import numpy as np
    buf = np.empty(sum(a.size for a in arrays), dtype=np.int64)
    at = 0
    for a in arrays:
        if a.dtype.itemsize != 8:
            raise TypeError(f"lib: {a.dtype} is not an 8-byte type; packs are of 8-byte words")
        buf[at:at + a.size] = np.ascontiguousarray(a).reshape(-1).view(np.int64)
        at += a.size
    return buf


def _arrays_of(buf, rows, like):
    """Arrays shaped and typed as those of `like`, of `rows` rows each, read without a copy
    from the words `buf` (one process's part of a buffer _words made)."""
    import numpy as np
    out, at = [], 0
    for a, n in zip(like, rows):
        shape = (int(n),) + a.shape[1:]
        size = int(np.prod(shape, dtype=np.int64))
        out.append(buf[at:at + size].view(a.dtype).reshape(shape))
        at += size
    return tuple(out)


def _row_words(like):
    import numpy as np
    return np.array([int(np.prod(a.shape[1:], dtype=np.int64)) for a in like], dtype=np.int64)


def gather_arrays(comm, arrays):
    """Every process's `arrays` (a tuple of arrays of 8-byte items, of the same dtypes and
    trailing shapes on every process), as a list of tuples of arrays in rank order, on every
    process: one Allgather of the row counts and one Allgatherv of 8-byte words (MPI's int
    counts then hold 2^31 words a process; no pickling). The arrays are views of one
    receive buffer."""
    from mpi4py import MPI
    import numpy as np
    rows = np.array([len(a) for a in arrays], dtype=np.int64)
    every = np.empty((comm.size, len(arrays)), dtype=np.int64)
    comm.Allgather(rows, every)
    counts = every @ _row_words(arrays)
    displs = np.concatenate([[0], np.cumsum(counts)[:-1]])
    buf = _words(arrays)
    got = np.empty(int(counts.sum()), dtype=np.int64)
    comm.Allgatherv([buf, MPI.INT64_T], [got, counts, displs, MPI.INT64_T])
    return [_arrays_of(got[displs[q]:displs[q] + counts[q]], every[q], arrays)
            for q in range(comm.size)]


def pack_gather(comm):
    """The collective engine/ranks.py resolve_on_ranks and engine/rank_islands.py take
    (`allgather`): this process's packs (a list of tuples of arrays of one layout, e.g.
    pack_rows' triples) joined, and every process's gathered (gather_arrays: one Allgatherv,
    no pickling): [the list of every process's pack, in rank order]."""
    import numpy as np

    def allgather(here):
        joined = here[0] if len(here) == 1 else tuple(
            np.concatenate([pk[i] for pk in here]) for i in range(len(here[0])))
        return [gather_arrays(comm, joined)]
    return allgather


def pack_alltoall(comm):
    """The collective engine/rank_islands.py takes (`exchange`): this process's packs for each
    process (a list, one tuple of arrays per destination, every tuple of the same layout, e.g.
    pack_rows' triples) sent there, and the tuples every process sent this one returned, in
    source order: one Alltoall of the row counts and one Alltoallv of 8-byte words, counted as
    gather_arrays counts them (no pickling). The arrays are views of one receive buffer."""
    from mpi4py import MPI
    import numpy as np

    def exchange(by_dest):
        like = by_dest[0]
        send_rows = np.array([[len(a) for a in pk] for pk in by_dest], dtype=np.int64)
        recv_rows = np.empty_like(send_rows)
        comm.Alltoall(send_rows, recv_rows)
        row = _row_words(like)
        send, recv = send_rows @ row, recv_rows @ row
        buf = _words([a for pk in by_dest for a in pk])
        got = np.empty(int(recv.sum()), dtype=np.int64)
        sd = np.concatenate([[0], np.cumsum(send)[:-1]])
        rd = np.concatenate([[0], np.cumsum(recv)[:-1]])
        comm.Alltoallv([buf, send, sd, MPI.INT64_T], [got, recv, rd, MPI.INT64_T])
        return [_arrays_of(got[rd[q]:rd[q] + recv[q]], recv_rows[q], like)
                for q in range(len(by_dest))]
    return exchange


def rank(lmp):
    return lmp.extract_setting("world_rank")


def string_variable(lmp, name):
    """Text of an index/string-style variable, or None. The 2021 Python wrapper only reads
    equal- and atom-style variables, while its C call returns the text for other styles."""
    from lammps import constants
    if hasattr(constants, "LMP_VAR_STRING"):  # newer LAMMPS
        if not lmp.has_id("variable", name):
            return None  # undefined: LAMMPS 2025 raises on it instead of returning NULL
        val = lmp.extract_variable(name, None, constants.LMP_VAR_STRING)
        return None if val is None else str(val)
    f = lmp.lib.lammps_extract_variable
    f.restype = ctypes.c_void_p
    f.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_char_p]
    ptr = f(lmp.lmp, name.encode(), None)
    return None if not ptr else ctypes.string_at(ptr).decode()


def read_vars(lmp, names):
    """{name: text} of the given variables that the input defines."""
    out = {}
    for name in names:
        raw = string_variable(lmp, name)
        if raw is not None:
            out[name] = raw
    return out


def fail_setup(lmp, message, run=None):
    """Outside the time loop: one ERROR line on screen and in the log, then the input ends
    on every rank. `lmp -in`: quit 1. In-process (Simulation): the rest of the input is
    skipped (jump to its end label) and Simulation.run() raises, since quit would end the
    caller's process."""
    if run is not None and run.lock is not None:
        run.lock.release()
        run.lock = None
    # the screen gets the exact line from rank 0; the log a copy through LAMMPS's print,
    # which would expand $ (and, in 2025, refuses an odd number of '): through a string variable
    if rank(lmp) == 0:
        say(f"ERROR: {message}", run)
    text = message.replace('"', "'").replace("$", "(dollar)")
    lmp.command("variable agglom_error string none")
    setter = getattr(lmp, "set_string_variable", None) or lmp.set_variable  # 2025 | 2021
    setter("agglom_error", f"ERROR: {text}")
    lmp.command('print "${agglom_error}" screen no')
    if run is not None and run.api:
        run.failed = message
        if run.from_input:  # commands issued from Python (lammps/external.py) just stop
            lmp.command(f"jump SELF {END_LABEL}")
        return
    lmp.command("quit 1")


def _libc():
    try:
        return ctypes.CDLL(None)
    except OSError:  # no C library to reach: Python's own flush is all there is
        return None


_LIBC = _libc()

# glibc's mallopt parameter, and the threshold the run fixes (bytes): every block above it is
# mapped on its own, and given back to the system when freed
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 1 << 20


def give_back_large_blocks():
    """Fix the C library's mmap threshold at MMAP_THRESHOLD (glibc's mallopt): every array
    larger than 1 MB is mapped on its own and its pages go back to the system when it is
    freed. glibc otherwise raises the threshold to the largest mapped block freed (up to 32
    MB), so a run's later arrays of up to that size come from the heap, which keeps their
    pages once they are freed: the decomposed run at 10^6 spheres and np 2 (20 steps,
    bench/memory.py) peaked at 2002 B a sphere so, 1802 with the threshold fixed (1777 at
    128 kB, 1902 at 4 MB, set through glibc's environment). An array above the threshold
    costs a mapping and its page faults (17 us for 4 MB, measured; 440 kB arrays, a rank's
    per-row temporaries at 10^5, stay below it). Called at every agglom_setup (setting it
    again changes nothing). Returns whether it was set (False without glibc's mallopt:
    nothing changes there)."""
    f = getattr(_LIBC, "mallopt", None) if _LIBC is not None else None
    if f is None:
        return False
    return bool(f(M_MMAP_THRESHOLD, MMAP_THRESHOLD))


def proc_bytes(path, key):
    """The `key:` line of a /proc file that gives a size in kB (/proc/meminfo,
    /proc/self/status) in bytes, or None where it cannot be read."""
    try:
        with open(path) as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def peak_resident():
    """This process's largest resident size, bytes: VmHWM of /proc/self/status, the high-water
    mark of this program's own memory. getrusage's ru_maxrss keeps the largest size of the
    process before its exec as well: an lmp that a large Python process starts (the test
    suite's pytest, 1.9 GB late in the suite) reported the parent's size, not its own.
    ru_maxrss where /proc cannot be read."""
    peak = proc_bytes("/proc/self/status", "VmHWM")
    if peak is None:
        import resource
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return peak


def say(text, run=None):
    """Print whole lines beside LAMMPS's own screen output. LAMMPS writes through C stdio,
    which buffers when stdout is a file or a pipe, while Python writes through its own
    buffer: without care a line of ours lands inside a thermo row. So C's buffers are
    flushed first (fflush(NULL)), then our line goes out whole and flushed. Nothing for a
    `run` of Simulation(screen=False)."""
    if run is not None and run.quiet:
        return
    if _LIBC is not None:
        _LIBC.fflush(None)
    import sys
    sys.stdout.write(text + "\n")
    sys.stdout.flush()
