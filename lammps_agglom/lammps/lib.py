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


def pack_gather(comm):
    """The collective engine/ranks.py resolve_on_ranks takes (`allgather`): this process's
    packed rows of a set (pack_rows' triples) joined, and every process's gathered as arrays
    (gather_rows: Allgatherv, no pickling), as one pack."""
    import numpy as np

    def allgather(here):
        joined = [np.ascontiguousarray(np.vstack([pk[i] for pk in here])) for i in range(3)]
        return [[tuple(gather_rows(comm, a) for a in joined)]]
    return allgather


def pack_alltoall(comm):
    """The collective engine/rank_islands.py takes (`exchange`): this process's packed rows for
    each process (a list, one pack_rows triple per destination, every triple of the same
    columns) sent there, and the triples every process sent this one returned, in source
    order (Alltoallv of each array, counted in rows as gather_rows counts them; no
    pickling)."""
    from mpi4py import MPI
    import numpy as np

    def exchange(by_dest):
        out = [[None] * 3 for _ in by_dest]
        for i in range(3):
            parts = [np.ascontiguousarray(pk[i]) for pk in by_dest]
            like = parts[0]
            row = like.dtype.itemsize * int(np.prod(like.shape[1:], dtype=np.int64))
            send = np.array([len(a) for a in parts], dtype=np.int64)
            recv = np.empty_like(send)
            comm.Alltoall(send, recv)
            buf = np.concatenate(parts) if len(parts) > 1 else parts[0]
            got = np.empty((int(recv.sum()),) + like.shape[1:], dtype=like.dtype)
            sd = np.concatenate([[0], np.cumsum(send)[:-1]])
            rd = np.concatenate([[0], np.cumsum(recv)[:-1]])
            if row:  # an array without columns has nothing to move but its counts
                rowtype = MPI.BYTE.Create_contiguous(row).Commit()
                try:
                    comm.Alltoallv([buf, send, sd, rowtype], [got, recv, rd, rowtype])
                finally:
                    rowtype.Free()
            for q in range(len(by_dest)):
                out[q][i] = got[rd[q]:rd[q] + recv[q]]
        return [tuple(pk) for pk in out]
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
