"""The engine's dump files: a streaming pre-scan of their text, their FILE.json, and reading
them with MDAnalysis.

MDAnalysis fails deep inside on corrupt input and silently drops a truncated last frame; the
pre-scan (`scan_dump`) gives frame and line numbers instead, and every failure is a
`DumpError` of one line.
"""
from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..formats import dump_columns_text

#: The engine's dump command (the columns this module is built for): lammps_agglom.formats.
ENGINE_DUMP_COLUMNS = dump_columns_text()

# Columns read into ts.data. x y z are read here too (not only as ts.positions) because
# MDAnalysis stores positions as float32; ts.data holds float64.
_WANTED_COLUMNS = ("id", "i_agg", "radius", "x", "y", "z", "xu", "yu", "zu", "ix", "iy", "iz")


class DumpError(Exception):
    """A dump that cannot be (fully) analysed. ``str()`` is one line naming the file, and
    where known the frame (0-based), its step and the 1-based line number."""

    def __init__(self, path, message, frame=None, line=None, step=None, frames_done=None):
        self.path, self.message, self.frame, self.line = str(path), message, frame, line
        self.step, self.frames_done = step, frames_done
        super().__init__(self.one_line())

    def one_line(self) -> str:
        where = [self.path]
        if self.frame is not None:
            where.append(f"frame {self.frame}" + (f" (step {self.step})" if self.step is not None
                                                  else ""))
        if self.line is not None:
            where.append(f"line {self.line}")
        msg = ", ".join(where) + ": " + self.message
        if self.frames_done is not None:
            msg += f" [results kept for the {self.frames_done} frame(s) before it]"
        return msg



# --------------------------------------------------------------------------------------------
# Metadata and time
# --------------------------------------------------------------------------------------------

def meta_path(dump_path) -> Optional[str]:
    """The path of the scene metadata FILE.json beside dump FILE, or None if absent."""
    for cand in (str(dump_path) + ".json",
                 str(dump_path)[:-3] + ".json" if str(dump_path).endswith(".gz") else None):
        if cand and os.path.isfile(cand):
            return cand
    return None


def read_meta(dump_path) -> Optional[dict]:
    """The scene metadata FILE.json beside dump FILE, or None if absent. Raises DumpError if
    it is not a JSON object."""
    path = meta_path(dump_path)
    if path is None:
        return None
    try:
        with open(path) as fh:
            meta = json.load(fh)
    except (OSError, ValueError) as exc:
        raise DumpError(dump_path, f"{path} cannot be read as JSON ({exc}); delete it (T is "
                        "then NaN unless --time-per-step is given) or restore the run's own")
    if not isinstance(meta, dict):
        raise DumpError(dump_path, f"{path} is not a JSON object of scene parameters; delete "
                        "it or restore the run's own")
    return meta


def time_per_step_from_meta(meta: Optional[dict]) -> Optional[float]:
    """T per timestep, dt * V_o / d_o (dimensionless), or None if meta lacks them."""
    if not meta:
        return None
    try:
        d_o = meta.get("d_o")
        if d_o is None:  # d_o = L / (N_s Q_v)^(1/3), paper section 6
            d_o = meta["L"] / (meta["N_s"] * meta["Q_v"]) ** (1.0 / 3.0)
        return float(meta["dt"]) * float(meta["V_o"]) / float(d_o)
    except (KeyError, TypeError, ZeroDivisionError):
        return None



@dataclass
class DumpScan:
    """What a pre-scan found: ``n_frames`` complete frames before ``error`` (None if clean)."""

    path: str
    n_atoms: int = 0
    columns: tuple = ()
    periodic: bool = True
    n_frames: int = 0
    first_step: Optional[int] = None
    last_step: Optional[int] = None
    error: Optional[DumpError] = None
    #: box side lengths (m, float64) as [(first frame, (Lx, Ly, Lz)), ...], one entry per
    #: change (MDAnalysis keeps the box in float32, too coarse to unwrap by image flags)
    boxes: list = field(default_factory=list)

    def box(self, frame: int):
        """Box side lengths (m) of ``frame``, float64."""
        lengths = None
        for first, lens in self.boxes:
            if first > frame:
                break
            lengths = lens
        return None if lengths is None else np.array(lengths, dtype=float)


def _open_text(path):
    """Text stream of a dump, gzip/bz2 by extension (as MDAnalysis reads them)."""
    path = str(path)
    if path.endswith(".gz"):
        import gzip
        return gzip.open(path, "rt")
    if path.endswith(".bz2"):
        import bz2
        return bz2.open(path, "rt")
    return open(path, "r")


def scan_dump(path) -> DumpScan:
    """Check the structure of every frame (items, counts, column counts) in one streaming pass.

    Numbers in atom lines are not parsed here (that is the reader's job; see
    :func:`locate_bad_line`), only counted, so the scan costs a fraction of the reading.
    """
    scan = DumpScan(path=str(path))
    lineno = 0
    frame = 0
    step = None

    def fail(message, line):
        scan.error = DumpError(path, message, frame=frame, line=line, step=step)
        return scan

    try:
        fh = _open_text(path)
    except OSError as exc:
        scan.error = DumpError(path, f"cannot open: {exc.strerror or exc}")
        return scan
    with fh:
        try:
            while True:
                line = fh.readline()
                lineno += 1
                step = None
                if not line:
                    break
                if not line.strip() and frame > 0:
                    continue  # tolerate trailing blank lines
                if not line.startswith("ITEM: TIMESTEP"):
                    return fail(f"expected 'ITEM: TIMESTEP', found {line.strip()[:60]!r}", lineno)
                line = fh.readline()
                lineno += 1
                try:
                    step = int(line)
                except ValueError:
                    return fail(f"bad timestep {line.strip()[:40]!r} (file truncated?)", lineno)
                line = fh.readline()
                lineno += 1
                if not line.startswith("ITEM: NUMBER OF ATOMS"):
                    return fail(f"expected 'ITEM: NUMBER OF ATOMS', found {line.strip()[:60]!r}",
                                lineno)
                line = fh.readline()
                lineno += 1
                try:
                    n = int(line)
                except ValueError:
                    return fail(f"bad atom count {line.strip()[:40]!r} (file truncated?)", lineno)
                if frame == 0:
                    scan.n_atoms = n
                elif n != scan.n_atoms:
                    return fail(f"number of atoms changed from {scan.n_atoms} to {n}; MDAnalysis "
                                "needs a constant number (split the dump)", lineno)
                line = fh.readline()
                lineno += 1
                if not line.startswith("ITEM: BOX BOUNDS"):
                    return fail(f"expected 'ITEM: BOX BOUNDS', found {line.strip()[:60]!r}", lineno)
                flags = line.split()[3:]
                if frame == 0:
                    scan.periodic = all(fl == "pp" for fl in flags) if flags else True
                lengths = []
                for _ in range(3):
                    line = fh.readline()
                    lineno += 1
                    parts = line.split()
                    if len(parts) == 3:
                        return fail("triclinic box: only orthogonal periodic boxes are supported",
                                    lineno)
                    try:
                        lo, hi = (float(p) for p in parts)
                    except ValueError:
                        return fail(f"bad box bounds {line.strip()[:60]!r}", lineno)
                    if not hi > lo:
                        return fail(f"empty box ({lo} >= {hi})", lineno)
                    lengths.append(hi - lo)
                if not scan.boxes or scan.boxes[-1][1] != tuple(lengths):
                    scan.boxes.append((frame, tuple(lengths)))
                line = fh.readline()
                lineno += 1
                if not line.startswith("ITEM: ATOMS"):
                    return fail(f"expected 'ITEM: ATOMS ...', found {line.strip()[:60]!r}", lineno)
                cols = tuple(line.split()[2:])
                if frame == 0:
                    scan.columns = cols
                elif cols != scan.columns:
                    return fail("atom columns changed from '" + " ".join(scan.columns) + "' to '"
                                + " ".join(cols) + "'", lineno)
                ncol = len(cols)
                for k in range(n):
                    line = fh.readline()
                    if not line:
                        return fail(f"file ends after {k} of {n} atom lines (truncated)",
                                    lineno + k + 1 if k else lineno + 1)
                    if len(line.split()) != ncol or not line.endswith("\n"):
                        what = ("incomplete last line (truncated)" if not line.endswith("\n")
                                else f"expected {ncol} values, found {len(line.split())}")
                        return fail(what, lineno + k + 1)
                lineno += n
                if scan.first_step is None:
                    scan.first_step = step
                scan.last_step = step
                frame += 1
                scan.n_frames = frame
        except UnicodeDecodeError:
            return fail("not a text dump (undecodable bytes)", lineno)
        except (OSError, EOFError) as exc:  # e.g. a truncated .gz
            return fail(f"read error: {exc}", lineno)
    if frame == 0 and scan.error is None:
        scan.error = DumpError(path, "empty dump (no frame)", line=1)
    return scan


def locate_bad_line(path, frame: int, columns, n_atoms: int):
    """(step, line number, message) for the first atom line of ``frame`` whose numbers do not
    parse; line and message are None if all parse. Used after the reader has failed on a frame
    that the structural scan accepted."""
    ints = {"id", "ix", "iy", "iz", "type", "mol"}
    lines_per_frame = n_atoms + 9  # frames before were checked: each has exactly this many
    with _open_text(path) as fh:
        for _ in range(frame * lines_per_frame + 1):
            fh.readline()
        try:
            step = int(fh.readline())
        except ValueError:
            step = None
        for _ in range(7):
            fh.readline()
        first = frame * lines_per_frame + 10
        for k in range(n_atoms):
            parts = fh.readline().split()
            for name, text in zip(columns, parts):
                try:
                    int(text) if name in ints else float(text)
                except ValueError:
                    return step, first + k, f"column {name!r}: cannot parse {text[:30]!r}"
    return step, None, None


def missing_column_message(path, columns, name) -> str:
    """How to fix a dump that lacks a column the analysis needs."""
    have = " ".join(columns) or "(none)"
    if name == "i_agg":
        return (f"no 'i_agg' column (columns are: {have}). i_agg is the per-sphere aggregate id "
                "(the integer of fix property/atom); add it to the dump command: "
                f"dump ID all custom N FILE {ENGINE_DUMP_COLUMNS}")
    if name == "id":
        return (f"no 'id' column (columns are: {have}); add 'id' to the dump command: "
                f"dump ID all custom N FILE {ENGINE_DUMP_COLUMNS}")
    if name == "radius":
        return (f"no 'radius' column (columns are: {have}) and no radius in {path}.json; add "
                f"'radius' to the dump command or pass a radius")
    return (f"no coordinates (x y z or xu yu zu) among the columns: {have}; use: "
            f"dump ID all custom N FILE {ENGINE_DUMP_COLUMNS}")


def open_dump(path, scan: Optional[DumpScan] = None, columns=_WANTED_COLUMNS):
    """An MDAnalysis Universe on the dump with ``columns`` (those the dump has) in ``ts.data``,
    float64 as written, in id order."""
    import MDAnalysis as mda

    scan = scan or scan_dump(path)
    cols = [c for c in columns if c in scan.columns]
    with warnings.catch_warnings():
        # No type/mass columns: MDAnalysis guesses them; we use radius**3 as mass anyway.
        warnings.filterwarnings("ignore", message="Guessed all Masses")
        warnings.filterwarnings("ignore", message="Set all atom types")
        return mda.Universe(str(path), format="LAMMPSDUMP", additional_columns=cols, dt=1.0)


def dump_frames(path) -> list:
    """Every frame of a dump as ``[(step, {column: values})]``: all the dump's columns, float64
    as written, atoms in id order. A damaged dump raises its :class:`DumpError`."""
    scan = scan_dump(path)
    if scan.error is not None:
        raise scan.error
    u = open_dump(path, scan, columns=scan.columns)
    return [(int(ts.data["step"]), {c: np.array(ts.data[c], dtype=float) for c in scan.columns})
            for ts in u.trajectory]

