"""Restarts: the bodies file (every aggregate's record), the sidecar (run state that is not
per-atom, with the restart and bodies files' sizes and CRC-32s), their validation on -var
resume, pruning of old restarts, dump truncation."""
from __future__ import annotations

import errno
import json
import os
import time
import zlib

import numpy as np

from ..engine.state import BODY_FIELDS, aggregate_slots, body_record
from ..formats import RESTART_BODIES, RESTART_FILE, RESTART_PART, RESTARTS_KEPT, SIDECAR_FORMAT
from ..options import specs
from ..scene import SceneError
from .lib import AgglomError, os_error_text, rank, say, writing


def scene_id(run):
    """The values that define a scene, by -var name: a resume must repeat them exactly.
    Scene fields are read from the scene (the chain scene derives Qo, Ns, L, Qv)."""
    out = {}
    for spec in specs().values():
        if not spec.defines_scene:
            continue
        v = (getattr(run.scene, spec.scene_field) if spec.scene_field
             else getattr(run.opts, spec.name))
        # ints as ints (a seed keeps every digit); a format-2 sidecar's 12345.0 equals 12345
        out[spec.name] = v if isinstance(v, (str, int)) else float(v)
    return out


_NUM, _INT, _LIST, _TEXT = (int, float), (int,), (list,), (str,)
# The sidecar of SIDECAR_FORMAT (formats.py), key by key: the JSON types each must have.
SIDECAR_SCHEMA = dict(
    format=_TEXT, step=_INT, natoms=_INT, scene=(dict,), count=_LIST, dL_img=_LIST, P0=_LIST,
    L0=_LIST, ke0=_NUM, mtot=_NUM, pscale=_NUM, lscale=_NUM, ke=_NUM, step0=_INT,
    hist_every=_INT, last_hist=_INT + (type(None),), rebuilds=_INT, fallbacks=_INT,
    energy=_LIST, wall_seconds=_NUM, history=_TEXT, dump_every=_INT, file=_TEXT, bytes=_INT,
    crc32=_INT, bodies_bytes=_INT, bodies_crc32=_INT)
# Keys added within SIDECAR_FORMAT: checked where present; a sidecar written before one was
# added resumes with the value given here (what the run before it did not count). None yet
# in format 4.
SIDECAR_ADDED = {}


def schema_error(side):
    """What is wrong with a parsed sidecar (its format first, then each key), or None."""
    if not isinstance(side, dict):
        return "is not a JSON object"
    if side.get("format") != SIDECAR_FORMAT:
        return (f"has format {side.get('format')!r}, and this version reads "
                f"{SIDECAR_FORMAT!r}")
    added = {k: types for k, (types, _) in SIDECAR_ADDED.items() if k in side}
    for key, types in list(SIDECAR_SCHEMA.items()) + list(added.items()):
        if key not in side:
            return f"lacks the key {key!r}"
        v = side[key]
        if isinstance(v, bool) or not isinstance(v, types):
            return (f"has a wrong {key!r}: {type(v).__name__} "
                    f"{str(v)[:40]!r}, expected {' or '.join(t.__name__ for t in types)}")
    return None


def crc(path):
    value = 0
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(1 << 22)
            if not chunk:
                return value
            value = zlib.crc32(chunk, value)


RESTART_MAGIC = b"LammpS RestartT\0"  # a LAMMPS restart file's first 16 bytes


def lammps_version_of(path):
    """(the LAMMPS version that wrote restart file `path` as YYYYMMDD, its text), from the
    file's header (magic, endian and format-revision ints, then the version string); None
    when the header is not that."""
    import datetime
    import struct
    try:
        with open(path, "rb") as fh:
            head = fh.read(96)
        if not head.startswith(RESTART_MAGIC):
            return None
        _, _, flag, n = struct.unpack_from("<4i", head, len(RESTART_MAGIC))
        at = len(RESTART_MAGIC) + 16
        text = head[at:at + n].rstrip(b"\0").decode()
        return int(datetime.datetime.strptime(text, "%d %b %Y").strftime("%Y%m%d")), text
    except (OSError, ValueError, struct.error, UnicodeDecodeError):
        return None


def bodies_file(path):
    """The bodies file of restart file `path`: restart.agglom.<step>.bodies."""
    return path + RESTART_BODIES


RECORDS_CHUNK = 1 << 15  # records a write builds at a time: 10 MB, whatever the aggregates


def write_bodies(t, path, records=None):
    """Every aggregate's record (state.body_record: X, V, W, L, Q, I, P, c, reach,
    bond_ratio; full precision), in increasing aggregate id, into the .npy file `path`
    (rank 0: the tables are whole there). Built RECORDS_CHUNK rows at a time, so that a
    restart step's memory does not grow with the aggregates; or the given `records`, rows in
    that order (a decomposed run's, gathered)."""
    slots = aggregate_slots(t) if records is None else np.arange(len(records))
    header = dict(descr=np.lib.format.dtype_to_descr(np.dtype("<f8")), fortran_order=False,
                  shape=(len(slots), BODY_FIELDS))
    try:
        with writing(path, "-var restart_every"):
            with open(path, "wb") as fh:
                np.lib.format.write_array_header_1_0(fh, header)
                for a in range(0, len(slots), RECORDS_CHUNK):
                    rec = (body_record(t, slots[a:a + RECORDS_CHUNK]) if records is None
                           else records[a:a + RECORDS_CHUNK])
                    fh.write(np.ascontiguousarray(rec, dtype="<f8").tobytes())
                fh.flush()
                os.fsync(fh.fileno())
    except BaseException:
        _remove(path)  # a full disk: no half-written file stays
        raise


def _remove(*paths):
    """Remove those of `paths` that exist."""
    for f in paths:
        if os.path.exists(f):
            os.remove(f)


def read_bodies(path):
    """The records of bodies file `path` (validated by read_sidecar), mapped, not read whole:
    tables_from_atoms takes what it needs and checks their number and columns. Raises
    ValueError naming what is wrong."""
    try:
        rec = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as exc:
        raise ValueError(f"its bodies file {path} is not a records file ({exc})") from None
    if rec.dtype != np.float64 or rec.ndim != 2:
        raise ValueError(f"its bodies file {path} holds {rec.dtype} {rec.shape}, not rows of "
                         "doubles")
    return rec


def read_sidecar(path, here):
    """Validate `-var resume FILE` before anything is opened: FILE, its sidecar FILE.json and
    its bodies file FILE.bodies exist, FILE and FILE.bodies are the complete files the sidecar
    describes (size, CRC-32), and the scene is this one. Returns the sidecar dict; raises
    SceneError naming the problem and the fix."""
    if not os.path.isfile(path):
        raise SceneError(f"-var resume {path}: no such file; give a restart file written by "
                         f"-var restart_every ({RESTART_FILE}.<step>)")
    side_path = path + ".json"
    if not os.path.isfile(side_path):
        raise SceneError(f"-var resume {path} has no sidecar {side_path}: it was not written "
                         "by -var restart_every, or its run was killed while writing it; "
                         "resume from an earlier restart")
    try:
        with open(side_path) as fh:
            side = json.load(fh)
    except Exception:
        raise SceneError(f"-var resume {path}: sidecar {side_path} is unreadable or not a "
                         "lammps-agglom sidecar; resume from an earlier restart")
    bad = schema_error(side)
    if bad:
        raise SceneError(f"-var resume {path}: sidecar {side_path} {bad}; resume from an "
                         "earlier restart (or one written by this version)")
    if os.path.getsize(path) != side["bytes"] or crc(path) != side["crc32"]:
        raise SceneError(f"-var resume {path} is corrupt: its size or checksum differs from "
                         f"{side_path}; resume from an earlier restart")
    bodies = bodies_file(path)
    if not os.path.isfile(bodies):
        raise SceneError(f"-var resume {path} has no bodies file {bodies} (its aggregates' "
                         "records): it was moved or removed without it; copy it beside the "
                         "restart file, or resume from an earlier restart")
    if os.path.getsize(bodies) != side["bodies_bytes"] or crc(bodies) != side["bodies_crc32"]:
        raise SceneError(f"-var resume {path} is corrupt: the size or checksum of its bodies "
                         f"file {bodies} differs from {side_path}; resume from an earlier "
                         "restart")
    for name, value in here.items():
        there = side["scene"].get(name)
        if there != value:
            raise SceneError(f"-var resume {path} is from another scene: {name} is {there!r} "
                             f"there and {value!r} here; resume with that run's -var values")
    return side


def atomic_write(path, text):
    """`text` into `path` whole: a temporary file beside it, then renamed over it. A path that
    is not a regular file (-var summary /dev/null) is written in place: a rename would
    replace the device itself."""
    if os.path.exists(path) and not os.path.isfile(path):
        with open(path, "w") as fh:
            fh.write(text)
        return
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):  # a full disk: no half-written file stays
            os.remove(tmp)
        raise


def snapshot(run, step, records=None):
    """The run state that is not per-atom, at the end of `step` (rank 0), for the sidecar; the
    aggregates' records written now to the bodies file's .part (the tables move on before
    LAMMPS has closed its restart file and commit_restart writes the sidecar). records: in a
    decomposed run, every aggregate's record gathered on rank 0 (rank_driver.records)."""
    t = run.engine_tables()
    write_bodies(t, bodies_file(f"{RESTART_FILE}.{step}") + RESTART_PART, records)
    if run.near is not None:  # the near-pair count goes on from the restart
        run.near.flush(t)
    with open(run.opts.history) as fh:
        history = fh.read()
    return dict(format=SIDECAR_FORMAT, step=int(step), natoms=int(run.scene.N_s),
                scene=scene_id(run), count=[int(c) for c in t.count],
                dL_img=[float(x) for x in t.dL_img], P0=[float(x) for x in run.P0],
                L0=[float(x) for x in run.L0], ke0=float(run.ke0), mtot=float(run.mtot),
                pscale=float(run.pscale), lscale=float(run.lscale), ke=float(run.ke),
                step0=int(run.step0), hist_every=int(run.hist_every),
                last_hist=run.last_hist, rebuilds=int(run.rebuilds),
                fallbacks=int(run.fallbacks),
                energy=[float(x) for x in run.work.energy],
                wall_seconds=run.wall_prev + time.time() - run.wall0, history=history,
                dump_every=int(run.opts.dump_every))


def commit_restart(run):
    """Rank 0, once LAMMPS has closed restart.agglom.<step>.part: rename it to
    restart.agglom.<step> (a kill while LAMMPS writes leaves only a .part, never resumed),
    then write its sidecar (atomically) with the file's size and CRC, so that only complete
    restart files are ever resumed. Returns the restart's name, or None."""
    side, run.pending = run.pending, None
    if side is None:
        return None
    path = f"{RESTART_FILE}.{side['step']}"
    part = path + RESTART_PART
    bodies = bodies_file(path)
    if not os.path.isfile(part):
        _remove(bodies + RESTART_PART)
        return None
    if disk_full(part):
        # LAMMPS does not check its writes: on a full disk the file may be cut short
        _remove(part, bodies + RESTART_PART)
        raise AgglomError(os_error_text(OSError(errno.ENOSPC, "full"), path,
                                        "-var restart_every"))
    with writing(path, "-var restart_every"):
        os.replace(part, path)
        os.replace(bodies + RESTART_PART, bodies)
        side.update(file=path, bytes=os.path.getsize(path), crc32=crc(path),
                    bodies_bytes=os.path.getsize(bodies), bodies_crc32=crc(bodies))
    try:
        with writing(path + ".json", "-var restart_every"):
            atomic_write(path + ".json", json.dumps(side, indent=1))
    except AgglomError:
        for f in (path, bodies):  # never resumed without its sidecar: the space back
            os.remove(f)
        raise
    kept = run.committed
    kept.append(path)
    while len(kept) > RESTARTS_KEPT:
        old = kept.pop(0)
        _remove(old + ".json", old, bodies_file(old))  # sidecar first: never used without it
    return path


def disk_full(path):
    """No block left on the file system of `path` (for this user: root may use the
    reserved ones)."""
    try:
        st = os.statvfs(os.path.dirname(os.path.abspath(path)))
    except OSError:
        return False
    return (st.f_bfree if os.geteuid() == 0 else st.f_bavail) == 0


def truncate_dump(path, step, every):
    """Keep the dump's complete frames up to the restart `step` (but the frame at `step`,
    which the resumed run writes again) and cut the rest: frames a killed run wrote after
    the restart, and a frame torn by a kill or a full disk, which would join the frames
    appended after it to a broken one (the analysis stops at a tear). Returns the line that
    says what was cut, or None."""
    if not os.path.isfile(path):
        return None
    last = step - 1 if step % every == 0 else step
    kept, cut, torn, after = None, None, None, 0
    with open(path, "rb") as fh:
        while True:
            start = fh.tell()
            frame = _frame(fh)
            if frame is None:  # the end of the file
                break
            fstep, whole = frame
            if fstep is not None and fstep > last:  # from the restart step on: the resumed
                cut = start if cut is None else cut  # run writes these again
                after += 1
                if not whole:
                    break
            elif not whole:
                cut, torn = start, ("?" if fstep is None else fstep)
                break
            else:
                kept = fstep
    if cut is None:
        return None
    with open(path, "rb+") as fh:
        fh.truncate(cut)
    removed = ([f"a torn frame (step {torn})"] if torn is not None else []) + \
        ([f"{after} frame(s) of steps after {last}"] if after else [])
    head = f"after its frame of step {kept}" if kept is not None else "to no frame"
    return (f"agglom: resume: {path} cut {head}, its last complete frame up to the restart "
            f"step {step} (removed {' and '.join(removed)}); the resumed run appends from "
            f"step {step}")


def _frame(fh):
    """(step or None, whole) of the dump frame at fh's position, or None at the end. A frame
    is whole when its header, its box and its NUMBER OF ATOMS rows, each of as many columns
    as its ATOMS line names, are all there, each line ending with a newline."""
    line = fh.readline()
    if not line:
        return None
    if line != b"ITEM: TIMESTEP\n":
        return None, False
    step = _int_line(fh.readline())
    if step is None or fh.readline() != b"ITEM: NUMBER OF ATOMS\n":
        return step, False
    n = _int_line(fh.readline())
    if n is None or not fh.readline().startswith(b"ITEM: BOX BOUNDS"):
        return step, False
    for _ in range(3):
        if not fh.readline().endswith(b"\n"):
            return step, False
    head = fh.readline()
    if not head.startswith(b"ITEM: ATOMS") or not head.endswith(b"\n"):
        return step, False
    ncols = len(head.split()) - 2
    for _ in range(n):
        row = fh.readline()
        if not row.endswith(b"\n") or len(row.split()) != ncols:
            return step, False
    return step, True


def _int_line(line):
    try:
        return int(line) if line.endswith(b"\n") else None
    except ValueError:
        return None


def resume(lmp, run):
    """Tables from the restart's per-atom data and its bodies file, run state from its
    sidecar; the history is rewritten to the rows up to the restart step (a killed run may
    have written more)."""
    from .atoms import tables_from_lammps
    opts, side = run.opts, run.resume
    if lmp.get_natoms() != side["natoms"]:
        raise AgglomError(f"-var resume {opts.resume} holds {lmp.get_natoms()} atoms, its "
                          f"sidecar {side['natoms']}; resume from an earlier restart")
    if lmp.extract_global("ntimestep") != side["step"]:
        raise AgglomError(f"-var resume {opts.resume} is at step "
                          f"{lmp.extract_global('ntimestep')}, its sidecar at {side['step']}")
    try:
        records = read_bodies(bodies_file(opts.resume))
        t = tables_from_lammps(lmp, opts.max_bonds, [run.scene.L] * 3, records=records)
        del records
    except ValueError as exc:
        raise AgglomError(f"-var resume {opts.resume}: {exc}; resume from an earlier restart")
    t.count[:len(side["count"])] = side["count"]  # a sidecar from before a counter was added
    t.dL_img[:] = side["dL_img"]
    run.tables = t
    run.P0, run.L0 = np.array(side["P0"]), np.array(side["L0"])
    run.ke0, run.mtot, run.pscale = side["ke0"], side["mtot"], side["pscale"]
    run.lscale, run.ke, run.step0 = side["lscale"], side["ke"], side["step0"]
    run.hist_every, run.rebuilds = side["hist_every"], side["rebuilds"]
    run.fallbacks = side["fallbacks"]  # contacts prestep
    run.wall0, run.wall_prev = time.time(), side["wall_seconds"]
    if side["last_hist"] is not None:
        run.last_hist = side["last_hist"]
    if rank(lmp) == 0:
        with writing(opts.history, "-var history"):
            atomic_write(opts.history, side["history"])
        if opts.dump_every:
            with writing(opts.dump_file, "-var dump_file"):
                line = truncate_dump(opts.dump_file, side["step"], opts.dump_every)
            if line:
                say(line, run)
