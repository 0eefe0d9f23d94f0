"""Restarts: the sidecar (run state that is not per-atom, with the restart file's size and
CRC-32), its validation on -var resume, pruning of old restarts, dump truncation."""
from __future__ import annotations

import json
import os
import time
import zlib

import numpy as np

from ..formats import RESTART_FILE, RESTARTS_KEPT, SIDECAR_FORMAT
from ..options import specs
from ..scene import SceneError
from .lib import AgglomError, rank


def scene_id(run):
    """The values that define a scene, by -var name: a resume must repeat them exactly.
    Scene fields are read from the scene (the chain scene derives Qo, Ns, L, Qv)."""
    out = {}
    for spec in specs().values():
        if not spec.defines_scene:
            continue
        v = (getattr(run.scene, spec.scene_field) if spec.scene_field
             else getattr(run.opts, spec.name))
        out[spec.name] = v if isinstance(v, str) else float(v)
    return out


def crc(path):
    value = 0
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(1 << 22)
            if not chunk:
                return value
            value = zlib.crc32(chunk, value)


def read_sidecar(path, here):
    """Validate `-var resume FILE` before anything is opened: FILE and its sidecar FILE.json
    exist, FILE is the complete file the sidecar describes (size, CRC-32), and the scene is
    this one. Returns the sidecar dict; raises SceneError naming the problem and the fix."""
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
        assert side.get("format") == SIDECAR_FORMAT
    except Exception:
        raise SceneError(f"-var resume {path}: sidecar {side_path} is unreadable or not a "
                         "lammps-agglom sidecar; resume from an earlier restart")
    if os.path.getsize(path) != side["bytes"] or crc(path) != side["crc32"]:
        raise SceneError(f"-var resume {path} is corrupt: its size or checksum differs from "
                         f"{side_path}; resume from an earlier restart")
    for name, value in here.items():
        there = side["scene"].get(name)
        if there != value:
            raise SceneError(f"-var resume {path} is from another scene: {name} is {there!r} "
                             f"there and {value!r} here; resume with that run's -var values")
    return side


def atomic_write(path, text):
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def snapshot(run, step):
    """The run state that is not per-atom, at the end of `step` (rank 0), for the sidecar."""
    t = run.tables
    with open(run.opts.history) as fh:
        history = fh.read()
    return dict(format=SIDECAR_FORMAT, step=int(step), natoms=int(len(t.rad)),
                scene=scene_id(run), count=[int(c) for c in t.count],
                dL_img=[float(x) for x in t.dL_img], P0=[float(x) for x in run.P0],
                L0=[float(x) for x in run.L0], ke0=float(run.ke0), mtot=float(run.mtot),
                pscale=float(run.pscale), lscale=float(run.lscale), ke=float(run.ke),
                step0=int(run.step0), hist_every=int(run.hist_every),
                last_hist=run.last_hist, rebuilds=int(run.rebuilds),
                energy=[float(x) for x in run.energy],
                wall_seconds=run.wall_prev + time.time() - run.wall0, history=history)


def commit_restart(run):
    """Rank 0, once LAMMPS has closed restart.agglom.<step>: write its sidecar (atomically),
    with the file's size and CRC, so that only complete restart files are ever resumed."""
    side, run.pending = run.pending, None
    if side is None:
        return
    path = f"{RESTART_FILE}.{side['step']}"
    if not os.path.isfile(path):
        return
    side.update(file=path, bytes=os.path.getsize(path), crc32=crc(path))
    atomic_write(path + ".json", json.dumps(side, indent=1))
    kept = run.committed
    kept.append(path)
    while len(kept) > RESTARTS_KEPT:
        old = kept.pop(0)
        for f in (old + ".json", old):  # sidecar first: a restart without one is never used
            if os.path.exists(f):
                os.remove(f)


def truncate_dump(path, step, every):
    """Drop the frames a killed run wrote after the restart `step` (and the frame at `step`
    when the resumed run writes it again), so that the dump continues without duplicates."""
    if not os.path.isfile(path):
        return
    last = step - 1 if step % every == 0 else step
    with open(path, "rb+") as fh:
        pos = 0
        cut = None
        expect = False
        for line in fh:
            if expect:
                if int(line) > last:
                    cut = frame
                    break
                expect = False
            if line.startswith(b"ITEM: TIMESTEP"):
                frame = pos
                expect = True
            pos += len(line)
        if cut is not None:
            fh.truncate(cut)


def resume(lmp, run):
    """Tables from the restart's per-atom data, run state from its sidecar; the history is
    rewritten to the rows up to the restart step (a killed run may have written more)."""
    from .atoms import tables_from_lammps
    opts, side = run.opts, run.resume
    if lmp.get_natoms() != side["natoms"]:
        raise AgglomError(f"-var resume {opts.resume} holds {lmp.get_natoms()} atoms, its "
                          f"sidecar {side['natoms']}; resume from an earlier restart")
    if lmp.extract_global("ntimestep") != side["step"]:
        raise AgglomError(f"-var resume {opts.resume} is at step "
                          f"{lmp.extract_global('ntimestep')}, its sidecar at {side['step']}")
    try:
        t = tables_from_lammps(lmp, opts.max_bonds, [run.scene.L] * 3)
    except ValueError as exc:
        raise AgglomError(f"-var resume {opts.resume}: {exc}; resume from an earlier restart")
    t.count[:] = side["count"]
    t.dL_img[:] = side["dL_img"]
    run.tables = t
    run.P0, run.L0 = np.array(side["P0"]), np.array(side["L0"])
    run.ke0, run.mtot, run.pscale = side["ke0"], side["mtot"], side["pscale"]
    run.lscale, run.ke, run.step0 = side["lscale"], side["ke"], side["step0"]
    run.hist_every, run.rebuilds = side["hist_every"], side["rebuilds"]
    run.energy = np.array(side["energy"])
    run.wall0, run.wall_prev = time.time(), side["wall_seconds"]
    if side["last_hist"] is not None:
        run.last_hist = side["last_hist"]
    if rank(lmp) == 0:
        atomic_write(opts.history, side["history"])
        if opts.dump_every:
            truncate_dump(opts.dump_file, side["step"], opts.dump_every)
