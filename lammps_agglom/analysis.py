"""Post-processing of the engine's dump files: aggregate statistics with MDAnalysis.

The engine writes ``dump ID all custom N FILE id i_agg x y z vx vy vz radius ix iy iz``
(``dump_modify ID sort id``, periodic cube, ``units si``) and ``FILE.json`` beside it. This
module reads such dumps frame by frame and computes, per frame:

* the paper's Q_a, Q_b and the aggregate sizes, with :func:`lammps_agglom.stats.aggregate_stats`
  on the frame's ``i_agg`` (the same function the engine uses live, so they agree exactly);
* each aggregate's radius of gyration, unwrapped across the periodic boundaries by the image
  flags (or, without image flags, by a breadth-first walk over touching spheres);
* mass-radius fractal dimensions (an ensemble fit over aggregates, and one per large aggregate);
* a contact-based cross-check: clusters of touching spheres compared with the bonded aggregates.

Lengths are in metres (whatever the dump holds; MDAnalysis's nominal Angstrom is ignored),
T is the paper's dimensionless time. Only scalars per frame and the last frame's details are
kept, so memory does not grow with the number of frames. See docs/analysis.md.
"""
from __future__ import annotations

import functools
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from .formats import dump_columns_text
from .stats import aggregate_stats

#: The engine's dump command (the columns this module is built for): lammps_agglom.formats.
ENGINE_DUMP_COLUMNS = dump_columns_text()
#: Two spheres touch when their distance is below (a_i + a_j) * (1 + tol). Bonded spheres
#: overlap exactly (they bonded while overlapping and the aggregate is rigid); the tolerance
#: only absorbs the dump's rounding: LAMMPS writes floats with %g (6 digits), i.e. up to
#: ~2.5e-4 relative error on a distance of two radii at the paper's scale.
DEFAULT_CONTACT_TOL = 1e-3
#: Aggregates with at least this many spheres enter the fractal-dimension estimates.
DEFAULT_FRACTAL_MIN_SIZE = 10

#: Valid values of the analysis parameters, the one place both the library
#: (:class:`AggregateAnalysis`) and the command line (analysis/cluster_stats.py) check them:
#: name -> (int or float, lower bound, lower bound included, upper bound (excluded) or None,
#: meaning, a valid example for messages).
PARAMETER_RANGES = {
    "stride": (int, 1, True, None, "analyse every K-th frame", "1"),
    "agg_min_size": (int, 1, True, None, "spheres of the smallest aggregate in the "
                                         "per-aggregate CSV", "2"),
    "fractal_min_size": (int, 2, True, None, "spheres of the smallest aggregate in the fractal "
                                             "fits; a free sphere has no dimension", "10"),
    "contact_tol": (float, 0.0, True, 1.0, "relative contact tolerance for the dump's rounding",
                    "1e-3"),
    "time_per_step": (float, 0.0, False, None, "T per timestep, dt V_o / d_o", "0.0106"),
    "radius": (float, 0.0, False, None, "sphere radius, m", "7.26e-5"),
}


def parameter_problem(name, value) -> Optional[str]:
    """Why ``value`` is not a valid analysis parameter ``name`` ("must be ...", naming the
    range, see :data:`PARAMETER_RANGES`), or None when it is valid."""
    kind, lo, lo_in, hi, meaning, _ = PARAMETER_RANGES[name]
    if kind is int:
        ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= lo
        return None if ok else f"must be an integer >= {lo} ({meaning})"
    ok = isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(value) and (
        value >= lo if lo_in else value > lo) and (hi is None or value < hi)
    if ok:
        return None
    low = f">= {lo:g}" if lo_in else f"> {lo:g}"
    rng = f"finite and {low}" if hi is None else f"in {'[' if lo_in else '('}{lo:g}, {hi:g})"
    return f"must be {rng} ({meaning})"


def check_parameter(name, value):
    """Raise ValueError naming ``name``, ``value`` and the valid range if ``value`` is invalid."""
    why = parameter_problem(name, value)
    if why is not None:
        raise ValueError(f"{name}={value!r} is invalid: it {why}")
    return value

# Columns read into ts.data. x y z are read here too (not only as ts.positions) because
# MDAnalysis stores positions as float32; ts.data holds float64.
_WANTED_COLUMNS = ("id", "i_agg", "radius", "x", "y", "z", "xu", "yu", "zu", "ix", "iy", "iz")

#: Per-frame output, in CSV column order (see docs/analysis.md for meanings and units).
FRAME_COLUMNS = (
    "run", "dump", "frame", "step", "T", "n_spheres", "Q_a", "Q_b", "n_aggregates", "n_free",
    "n_multi", "largest", "mean_size_multi", "rg_largest", "D_ensemble", "D_ensemble_n",
    "D_mass_largest", "n_contact_pairs", "n_cross_contacts", "n_contact_clusters",
    "Q_b_contact", "contact_match_fraction", "n_split_aggregates", "n_self_image_contacts",
    "n_agg_id_mismatch", "size_counts",
)
#: Per-aggregate output (one row per aggregate of at least ``agg_min_size`` spheres per frame).
AGGREGATE_COLUMNS = (
    "run", "dump", "frame", "step", "T", "agg_id", "size", "x_com", "y_com", "z_com", "rg",
    "rg_centres", "extent", "D_mass", "contact_cluster_size",
)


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


class NotRunError(RuntimeError):
    """A result was read before :meth:`AggregateAnalysis.run` was called."""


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


def time_per_step_conflict(dump_path, meta, given, name="time_per_step") -> Optional[str]:
    """T per timestep comes from FILE.json when it has dt, V_o, d_o (or L, N_s, Q_v); a given
    value is used only without them. A given value that disagrees with FILE.json (beyond
    1e-9 relative) is a conflict: returns the one-line reason naming both, else None."""
    from_meta = time_per_step_from_meta(meta)
    if given is None or from_meta is None or math.isclose(given, from_meta, rel_tol=1e-9):
        return None
    return (f"{name} {given:.10g} disagrees with {meta_path(dump_path)}, which gives T per "
            f"step dt V_o / d_o = {from_meta:.10g}: T comes from that file when it exists; drop {name} "
            "(it is for dumps without their .json)")


# --------------------------------------------------------------------------------------------
# Engine histories (history.csv) and the scene they belong to
# --------------------------------------------------------------------------------------------

#: A history's columns that the analysis needs.
HISTORY_REQUIRED = ("step", "T", "Q_a", "Q_b")


def history_scene(history_path, rows: dict) -> tuple:
    """(scene, source): the scene block of the summary.json beside a history whose last row
    it matches (same T, Q_a, Q_b, impacts: the summary of the run that wrote the history),
    and that summary's path; (None, None) if there is none."""
    path = os.path.join(os.path.dirname(str(history_path)), "summary.json")
    try:
        with open(path) as fh:
            summary = json.load(fh)
    except (OSError, ValueError):
        return None, None
    if not isinstance(summary, dict) or not isinstance(summary.get("scene"), dict):
        return None, None
    for key in ("T", "Q_a", "Q_b", "impacts"):
        if key not in rows or not len(rows[key]):
            continue
        v = summary.get(key)
        if not isinstance(v, (int, float)) or not math.isclose(float(rows[key][-1]), v,
                                                                rel_tol=1e-12, abs_tol=1e-15):
            return None, None  # another run's summary (or the history is not its run's)
    return summary["scene"], path


def history_time_per_step(rows: dict) -> Optional[float]:
    """T / step of a history's rows with step > 0 (dt V_o / d_o), or None without such rows."""
    step, T = rows.get("step"), rows.get("T")
    if step is None or T is None:
        return None
    k = np.flatnonzero(step > 0)
    return float(T[k[-1]] / step[k[-1]]) if len(k) else None


def scene_difference(history_path, rows, scene, scene_src, dump_path, meta) -> Optional[str]:
    """How a history differs from the scene of a dump (its FILE.json ``meta``), as "X is a
    there and b in FILE.json", or None when nothing that both record differs. Compared: every
    key the history's summary scene (``scene``, from ``scene_src``) and FILE.json both hold,
    then T per step (T / step of the history against dt V_o / d_o)."""
    if not meta:
        return None
    src = meta_path(dump_path)
    for key, there in (scene or {}).items():
        here = meta.get(key)
        if key == "dump_every" or here is None:
            continue
        if isinstance(there, (int, float)) and isinstance(here, (int, float)):
            same = math.isclose(there, here, rel_tol=1e-12) or (there == here)
        else:
            same = there == here
        if not same:
            return f"{key} is {there!r} in {scene_src} and {here!r} in {src}"
    h_tps, d_tps = history_time_per_step(rows), time_per_step_from_meta(meta)
    if h_tps is not None and d_tps is not None and not math.isclose(h_tps, d_tps, rel_tol=1e-9):
        return (f"T per step (T / step) is {h_tps:.10g} in {history_path} and {d_tps:.10g} "
                f"(dt V_o / d_o) in {src}")
    return None


def results_difference(rows, steps, Q_a, Q_b) -> Optional[str]:
    """The first step at which a history's Q_a or Q_b differs (beyond 1e-12) from a dump's
    analysis (steps, Q_a, Q_b arrays), as "at step s Q_a is a in the history and b in the
    dump", or None. Both are aggregate_stats of the same i_agg, so one run's agree exactly."""
    index = {int(s): k for k, s in enumerate(rows["step"])}
    for s, qa, qb in zip(steps, Q_a, Q_b):
        k = index.get(int(s))
        if k is None:
            continue
        for name, h, d in (("Q_a", rows["Q_a"][k], qa), ("Q_b", rows["Q_b"][k], qb)):
            if abs(h - d) > 1e-12:
                return f"at step {int(s)} {name} is {h:.6g} in the history and {d:.6g} in the dump"
    return None


# --------------------------------------------------------------------------------------------
# Light pre-validation of the dump text (MDAnalysis fails deep inside on corrupt input, and
# silently drops a truncated last frame; this gives frame and line numbers instead).
# --------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------
# Geometry: unwrapping, radii of gyration, fractal dimensions, contacts
# --------------------------------------------------------------------------------------------

def minimum_image(d, L):
    """Displacements ``d`` (..., 3) reduced to the nearest periodic image (box side(s) L)."""
    L = np.asarray(L, dtype=float)
    return d - L * np.round(d / L)


def unwrap_by_images(x, images, L):
    """Unwrapped positions x + image * L (m); the engine keeps aggregates contiguous so."""
    return np.asarray(x, dtype=float) + np.asarray(images, dtype=float) * np.asarray(L, float)


def unwrap_by_contacts(x, L, labels, pairs):
    """Bond-free fallback: unwrap each aggregate by a breadth-first walk over touching pairs.

    ``labels`` are per-sphere aggregate labels, ``pairs`` touching pairs (k, 2). Each sphere is
    placed at its BFS parent plus their minimum-image separation, so an aggregate comes out
    contiguous whatever its extent. Parts of one aggregate that do not touch (should not happen:
    bonded spheres touch) are placed by minimum image from the aggregate's first part. An
    aggregate touching its own periodic image has no unique unwrapping this way (the walk may
    cross the self-contact); image flags are authoritative.
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    out = x.copy()
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    intra = pairs[labels[pairs[:, 0]] == labels[pairs[:, 1]]]
    g = coo_matrix((np.ones(len(intra)), (intra[:, 0], intra[:, 1])), shape=(n, n)).tocsr()
    ncomp, comp = connected_components(g, directed=False)
    # first sphere of each component = BFS root
    order = np.argsort(comp, kind="stable")
    starts = np.r_[0, np.flatnonzero(np.diff(comp[order])) + 1]
    roots = order[starts]
    sizes = np.diff(np.r_[starts, n])
    first_root_of_label = {}
    for root, size in zip(roots, sizes):
        lab = labels[root]
        if lab in first_root_of_label:
            ref = first_root_of_label[lab]
            out[root] = out[ref] + minimum_image(x[root] - x[ref], L)
        else:
            first_root_of_label[lab] = root
        if size == 1:
            continue
        bfs, pred = breadth_first_order(g, root, directed=False, return_predecessors=True)
        for node in bfs[1:]:
            p = pred[node]
            out[node] = out[p] + minimum_image(x[node] - x[p], L)
    return out


def aggregate_geometry(labels, centres, radii):
    """Per-aggregate mass (relative, sum a^3), centre of mass (m), radius of gyration (m).

    ``labels`` are 0..n_agg-1 per sphere, ``centres`` unwrapped (n, 3). Mass is a^3 (one
    density). Two radii of gyration: ``rg`` counts each sphere as a solid ball (own 3/5 a^2
    added, so a free sphere has sqrt(3/5) a), ``rg_centres`` as a point mass at its centre.
    ``extent`` is the largest |c - X| + a.
    """
    labels = np.asarray(labels)
    n_agg = int(labels.max()) + 1
    m = np.asarray(radii, dtype=float) ** 3
    M = np.bincount(labels, m, n_agg)
    com = np.stack([np.bincount(labels, m * centres[:, k], n_agg) for k in range(3)], 1) / M[:, None]
    d2 = np.sum((centres - com[labels]) ** 2, axis=1)
    rg_c2 = np.bincount(labels, m * d2, n_agg) / M
    rg2 = rg_c2 + np.bincount(labels, m * 0.6 * np.asarray(radii, float) ** 2, n_agg) / M
    extent = np.zeros(n_agg)
    np.maximum.at(extent, labels, np.sqrt(d2) + radii)
    return M, com, np.sqrt(rg2), np.sqrt(rg_c2), extent


def mass_radius_dimension(centres, radii, r_min=None, r_max=None, n_points=12) -> float:
    """Per-aggregate mass-radius dimension D_m: slope of log M(R) against log R, where M(R) is
    the mass (a^3) of spheres whose centres lie within R of the aggregate's centre of mass.

    R runs over ``n_points`` log-spaced values from ``r_min`` (default 2 sphere diameters:
    below that M(R) is a handful of spheres) to ``r_max`` (default the point-mass radius of
    gyration: beyond it M(R) saturates at the aggregate's edge). NaN if that range is shorter
    than a factor 1.5. A straight chain gives ~1, a compact ball ~3.
    """
    centres = np.asarray(centres, dtype=float)
    radii = np.broadcast_to(np.asarray(radii, dtype=float), (len(centres),))
    m = radii ** 3
    com = (m[:, None] * centres).sum(0) / m.sum()
    dist = np.sqrt(np.sum((centres - com) ** 2, axis=1))
    if r_min is None:
        r_min = 4.0 * radii.mean()
    if r_max is None:
        r_max = math.sqrt(float((m * dist ** 2).sum() / m.sum()))
    if not (r_max >= 1.5 * r_min):
        return float("nan")
    order = np.argsort(dist)
    cum = np.cumsum(m[order])
    R = np.geomspace(r_min, r_max, n_points)
    k = np.searchsorted(dist[order], R, side="right")
    ok = k > 0
    if ok.sum() < 3:
        return float("nan")
    return float(np.polyfit(np.log(R[ok]), np.log(cum[k[ok] - 1]), 1)[0])


def ensemble_dimension(sizes, rg, min_size=DEFAULT_FRACTAL_MIN_SIZE):
    """Ensemble mass-radius dimension: slope D of log N against log Rg over the aggregates with
    at least ``min_size`` spheres (N ~ Rg^D). Returns (D, number of aggregates used); D is NaN
    with fewer than 3 such aggregates or sizes spanning less than a factor 1.5."""
    sizes = np.asarray(sizes, dtype=float)
    rg = np.asarray(rg, dtype=float)
    sel = sizes >= min_size
    n_used = int(sel.sum())
    if n_used < 3 or sizes[sel].max() < 1.5 * sizes[sel].min():
        return float("nan"), n_used
    return float(np.polyfit(np.log(rg[sel]), np.log(sizes[sel]), 1)[0]), n_used


def contact_pairs(x, radii, L, tol=DEFAULT_CONTACT_TOL, periodic=True):
    """Touching pairs i < j, |c_i - c_j| < (a_i + a_j)(1 + tol), with their distances (m).

    Candidates come from MDAnalysis ``self_capped_distance`` (box-aware, periodic; it works in
    float32, so the cut is widened slightly), the decision from float64 minimum-image distances.
    """
    from MDAnalysis.lib.distances import self_capped_distance

    x = np.asarray(x, dtype=float)
    radii = np.broadcast_to(np.asarray(radii, dtype=float), (len(x),))
    L = float(L)
    scale = float(radii.max())  # work in units of the largest radius: O(1) numbers
    xs = (np.mod(x, L) if periodic else x) / scale
    box = np.array([L / scale] * 3 + [90.0] * 3) if periodic else None
    cut = 2.0 * (1.0 + tol) * (1.0 + 1e-5)
    pairs = self_capped_distance(xs, cut, box=box, return_distances=False)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pairs) == 0:
        return pairs, np.zeros(0)
    pairs = np.sort(pairs, axis=1)
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    if periodic:
        d = minimum_image(d, L)
    dist = np.sqrt(np.sum(d * d, axis=1))
    keep = dist < (radii[pairs[:, 0]] + radii[pairs[:, 1]]) * (1.0 + tol)
    pairs, dist = pairs[keep], dist[keep]
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order], dist[order]


def contact_clusters(n, pairs):
    """Labels 0..k-1 of the connected components of the touching graph (scipy csgraph)."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


def compare_contacts(agg_labels, cc_labels) -> dict:
    """Compare contact clusters with bonded aggregates (both 0-based labels per sphere).

    ``contact_match_fraction``: spheres whose contact cluster is exactly their aggregate;
    ``n_split_aggregates``: aggregates spread over more than one contact cluster (bonded but
    not touching: 0 unless positions are inconsistent with the bonds); ``Q_b_contact``: the
    largest contact cluster over N_s (0 if no cluster has >= 2 spheres, as for Q_b).
    """
    agg_labels = np.asarray(agg_labels)
    cc_labels = np.asarray(cc_labels)
    n = agg_labels.size
    agg_size = np.bincount(agg_labels)[agg_labels]
    cc_count = np.bincount(cc_labels)
    cc_size = cc_count[cc_labels]
    joint_key = agg_labels.astype(np.int64) * (int(cc_labels.max()) + 1) + cc_labels
    _, joint_inv, joint_cnt = np.unique(joint_key, return_inverse=True, return_counts=True)
    joint = joint_cnt[joint_inv]
    match = (joint == agg_size) & (joint == cc_size)
    # aggregates spread over several contact clusters: count distinct (agg, cc) per agg
    agg_of_joint = np.unique(joint_key) // (int(cc_labels.max()) + 1)
    n_split = int(np.sum(np.bincount(agg_of_joint) > 1))
    big = cc_count.max()
    return {
        "n_contact_clusters": int(cc_count.size),
        "Q_b_contact": float(big / n) if big >= 2 else 0.0,
        "contact_match_fraction": float(match.mean()),
        "n_split_aggregates": n_split,
    }


# --------------------------------------------------------------------------------------------
# The analysis
# --------------------------------------------------------------------------------------------

@dataclass
class FrameDetails:
    """The last analysed frame in full: per-aggregate table (dict of arrays, AGGREGATE_COLUMNS
    without the run columns), the AggregateStats, and the largest aggregate's spheres."""

    frame: int
    step: int
    T: float
    stats: object
    aggregates: dict
    largest_ids: np.ndarray
    largest_centres: np.ndarray  # unwrapped, (n, 3), m
    largest_radii: np.ndarray  # m
    n_contact_pairs: float = float("nan")


def _requires_run(func):
    """freud-style guard: a result property raises NotRunError until run() has finished."""

    @functools.wraps(func)
    def wrapper(self):
        if not getattr(self, "_has_run", False):
            raise NotRunError(f"AggregateAnalysis.{func.__name__} is not available until "
                              "run() has been called")
        return func(self)

    return property(wrapper)


try:  # MDAnalysis is needed for the analysis class, not for the helpers above
    from MDAnalysis.analysis.base import AnalysisBase as _AnalysisBase
except ImportError:  # pragma: no cover
    _AnalysisBase = object


class AggregateAnalysis(_AnalysisBase):
    """Per-frame aggregate statistics of an engine dump (MDAnalysis ``AnalysisBase``).

    Build it with :meth:`from_dump` (pre-scans the text, checks the columns, reads FILE.json)
    or from a Universe opened with ``additional_columns`` including ``i_agg``. After
    :meth:`run`, results are the guarded properties (``table``, ``Q_a``, ``Q_b``, ``T``,
    ``steps``, ``n_aggregates``, ``final``) and ``self.results``.

    Parameters (lengths in m)
    ----------
    radius : sphere radius when the dump has no ``radius`` column.
    time_per_step : T per timestep for a dump without FILE.json (from_dump takes it from
        FILE.json, dt V_o / d_o, when that exists); without either T is NaN.
    Each numeric parameter is checked against :data:`PARAMETER_RANGES` (ValueError).
    contact_tol : relative contact tolerance, see :data:`DEFAULT_CONTACT_TOL`.
    contacts : compute the contact cross-check (needed for the fallback unwrapping).
    unwrap : "images" (image flags; default when present) or "contacts" (BFS over touching
        spheres, minimum image).
    fractal_min_size : smallest aggregate in the fractal fits.
    on_frame : callback(row: dict, aggregate_rows: dict of arrays) after each frame, to stream.
    """

    def __init__(self, universe, *, radius=None, time_per_step=None,
                 contact_tol=DEFAULT_CONTACT_TOL, contacts=True, unwrap=None,
                 fractal_min_size=DEFAULT_FRACTAL_MIN_SIZE, agg_min_size=2,
                 on_frame: Optional[Callable] = None, run_label="", dump_path=None,
                 scan: Optional[DumpScan] = None, meta=None, verbose=False):
        for name, value in (("radius", radius), ("time_per_step", time_per_step),
                            ("contact_tol", contact_tol), ("fractal_min_size", fractal_min_size),
                            ("agg_min_size", agg_min_size)):
            if value is not None:
                check_parameter(name, value)
        super().__init__(universe.trajectory, verbose=verbose)
        self.universe = universe
        self.dump_path = str(dump_path or universe.trajectory.filename)
        self.scan = scan
        self.meta = meta
        self.radius = radius
        self.time_per_step = time_per_step
        self.contact_tol = float(contact_tol)
        self.contacts = bool(contacts)
        self.unwrap = unwrap
        self.fractal_min_size = int(fractal_min_size)
        self.agg_min_size = int(agg_min_size)
        self.on_frame = on_frame
        self.run_label = run_label
        self.complete = None
        self.error = None
        self._has_run = False

    @classmethod
    def from_dump(cls, path, *, time_per_step=None, radius=None, **kwargs):
        """Pre-scan ``path``, check its columns, read FILE.json, open it with MDAnalysis.

        Raises DumpError if no frame can be analysed (missing column, corrupt first frame, a
        FILE.json of another run), ValueError if ``time_per_step`` disagrees with FILE.json
        (:func:`time_per_step_conflict`) or a parameter is out of range.
        A corrupt later frame is reported by :meth:`run` after the frames before it.
        """
        scan = scan_dump(path)
        cols = scan.columns
        if scan.n_frames == 0:
            raise scan.error
        for name in ("id", "i_agg"):
            if name not in cols:
                raise DumpError(path, missing_column_message(path, cols, name))
        if not ({"x", "y", "z"} <= set(cols) or {"xu", "yu", "zu"} <= set(cols)):
            raise DumpError(path, missing_column_message(path, cols, "x"))
        meta = read_meta(path)
        n_meta = (meta or {}).get("N_s")
        if isinstance(n_meta, (int, float)) and n_meta != scan.n_atoms:
            raise DumpError(path, f"{meta_path(path)} is from another run: N_s is {n_meta!r} "
                            f"there and the dump has {scan.n_atoms} atoms; delete it or "
                            "restore the dump's own")
        conflict = time_per_step_conflict(path, meta, time_per_step)
        if conflict:
            raise ValueError(conflict)
        if "radius" not in cols and radius is None:
            radius = (meta or {}).get("r")
            if radius is None:
                raise DumpError(path, missing_column_message(path, cols, "radius"))
        if time_per_step_from_meta(meta) is not None:  # FILE.json holds T per step
            time_per_step = time_per_step_from_meta(meta)
        try:
            u = open_dump(path, scan)
        except Exception as exc:  # first frame parsed by the scan but not by MDAnalysis
            _, line, msg = locate_bad_line(path, 0, cols, scan.n_atoms)
            msg = msg or f"MDAnalysis cannot read it: {type(exc).__name__}: {exc}"
            raise DumpError(path, msg, frame=0, line=line, step=scan.first_step) from None
        return cls(u, time_per_step=time_per_step, radius=radius, dump_path=path, scan=scan,
                   meta=meta, **kwargs)

    # ---- AnalysisBase hooks ---------------------------------------------------------------

    def run(self, start=None, stop=None, step=None, frames=None, verbose=None,
            progressbar_kwargs=None, **kwargs):
        """Analyse the frames; stops before a corrupt frame and then raises DumpError, with the
        results of the frames before it concluded and available."""
        if step is not None:
            check_parameter("stride", step)
        self._has_run = False
        n_ok = self.scan.n_frames if self.scan is not None else None
        reaches_bad = False
        if n_ok is not None and self.scan.error is not None and frames is None:
            reaches_bad = stop is None or stop > n_ok
            stop = n_ok if stop is None else min(stop, n_ok)
        self._n_done = 0
        self._run_step = step or 1
        self._run_start = start or 0
        self._in_frame = False
        try:
            super().run(start=start, stop=stop, step=step, frames=frames, verbose=verbose,
                        progressbar_kwargs=progressbar_kwargs or {}, **kwargs)
        except DumpError as exc:  # from _single_frame: data inconsistent with the model
            self._finish_partial()
            self.error = exc
            raise
        except Exception as exc:  # the reader failed on a frame the scan accepted
            if self._in_frame:  # no: the analysis itself failed (a bug): keep the traceback
                raise
            self._finish_partial()
            bad_frame = self._run_start + self._n_done * self._run_step
            step_no = line = msg = None
            if self.scan is not None:
                try:
                    step_no, line, msg = locate_bad_line(self.dump_path, bad_frame,
                                                         self.scan.columns, self.scan.n_atoms)
                except Exception:  # noqa: BLE001 - best effort only
                    pass
            msg = msg or f"MDAnalysis failed reading it: {type(exc).__name__}: {exc}"
            self.error = DumpError(self.dump_path, msg, frame=bad_frame, line=line,
                                   step=step_no, frames_done=self._n_done)
            raise self.error from None
        self.complete = not reaches_bad
        if reaches_bad:
            err = self.scan.error
            self.error = DumpError(err.path, err.message, frame=err.frame, line=err.line,
                                   step=err.step, frames_done=self._n_done)
            raise self.error
        return self

    def _finish_partial(self):
        # results of the frames before the failure stay available
        if getattr(self, "_scalars", None) is not None:
            self._conclude()
        self.complete = False

    def _prepare(self):
        data = self._trajectory.ts.data
        if "i_agg" not in data:
            cols = self.scan.columns if self.scan else tuple(data)
            raise DumpError(self.dump_path, missing_column_message(self.dump_path, cols, "i_agg"))
        if self.unwrap is None:
            self.unwrap = "images" if all(k in data for k in ("ix", "iy", "iz")) or "xu" in data \
                else "contacts"
        if self.unwrap == "images" and not (all(k in data for k in ("ix", "iy", "iz"))
                                            or "xu" in data):
            raise DumpError(self.dump_path, "unwrapping by images needs ix iy iz (or xu yu zu) "
                            "columns; add them to the dump, or unwrap by contacts "
                            "(cluster_stats.py --unwrap contacts; unwrap='contacts' in Python)")
        if self.unwrap == "contacts":
            self.contacts = True
        if self.radius is None and "radius" not in data:
            raise DumpError(self.dump_path, missing_column_message(self.dump_path, tuple(data),
                                                                   "radius"))
        self._periodic = self.scan.periodic if self.scan is not None else True
        self._scalars = {c: [] for c in FRAME_COLUMNS if c not in ("run", "dump", "size_counts")}
        self._final = None

    def _frame_arrays(self, ts):
        data = ts.data
        n = ts.n_atoms
        ids = (np.rint(data["id"]).astype(np.int64) if "id" in data
               else np.sort(self.universe.atoms.ids))
        agg_f = np.asarray(data["i_agg"], dtype=float)
        agg = np.rint(agg_f).astype(np.int64)
        if not np.all(agg == agg_f):
            raise ValueError("i_agg holds non-integer values")
        radii = (np.asarray(data["radius"], dtype=float) if "radius" in data
                 else np.full(n, float(self.radius)))
        L = self.scan.box(ts.frame) if self.scan is not None else None
        if L is None:
            L = np.asarray(ts.dimensions[:3], dtype=float)  # float32 precision only
        if "xu" in data and "x" not in data:
            unwrapped = np.stack([data["xu"], data["yu"], data["zu"]], 1).astype(float)
            wrapped = unwrapped
        else:
            wrapped = (np.stack([data["x"], data["y"], data["z"]], 1).astype(float) if "x" in data
                       else ts.positions.astype(float))
            unwrapped = None
            if self.unwrap == "images":
                if "xu" in data:
                    unwrapped = np.stack([data["xu"], data["yu"], data["zu"]], 1).astype(float)
                else:
                    img = np.stack([data["ix"], data["iy"], data["iz"]], 1)
                    unwrapped = unwrap_by_images(wrapped, img, L)
        return ids, agg, radii, L, wrapped, unwrapped

    def _single_frame(self):
        self._in_frame = True
        self._analyse_frame(self._ts)
        self._in_frame = False

    def _analyse_frame(self, ts):
        try:
            ids, agg, radii, L, wrapped, unwrapped = self._frame_arrays(ts)
        except ValueError as exc:
            self._in_frame = False
            raise DumpError(self.dump_path, str(exc), frame=ts.frame,
                            step=int(ts.data.get("step", -1)), frames_done=self._n_done) from None
        step = int(ts.data["step"])
        T = step * self.time_per_step if self.time_per_step is not None else float("nan")
        n = len(ids)

        st = aggregate_stats(agg)  # the engine's own function, on the frame's i_agg
        agg_ids, labels = np.unique(agg, return_inverse=True)
        sizes = np.bincount(labels)

        # The aggregate id must be its smallest atom id (engine convention): count violations
        min_id = np.full(agg_ids.size, np.iinfo(np.int64).max)
        np.minimum.at(min_id, labels, ids)
        n_mismatch = int(np.sum(min_id != agg_ids))

        row = {"frame": ts.frame, "step": step, "T": T, "n_spheres": n, "Q_a": st.Q_a,
               "Q_b": st.Q_b, "n_aggregates": st.n_aggregates,
               "n_free": int(np.sum(sizes == 1)), "n_multi": int(np.sum(sizes >= 2)),
               "largest": int(st.sizes[0]), "n_agg_id_mismatch": n_mismatch}
        multi = sizes[sizes >= 2]
        row["mean_size_multi"] = float(multi.mean()) if multi.size else float("nan")

        cc_size_of_agg = np.full(agg_ids.size, -1)
        if self.contacts:
            pairs, _ = contact_pairs(wrapped, radii, L[0], self.contact_tol, self._periodic)
            cc = contact_clusters(n, pairs)
            same = labels[pairs[:, 0]] == labels[pairs[:, 1]]
            row["n_contact_pairs"] = int(len(pairs))
            row["n_cross_contacts"] = int(np.sum(~same))
            row.update(compare_contacts(labels, cc))
            if unwrapped is None:
                unwrapped = unwrap_by_contacts(wrapped, L, labels, pairs)
            # intra-aggregate touching pairs whose unwrapped separation is not their minimum-
            # image separation: the aggregate touches its own periodic image (or the image
            # flags are inconsistent)
            ip = pairs[same]
            du = unwrapped[ip[:, 1]] - unwrapped[ip[:, 0]]
            dm = minimum_image(wrapped[ip[:, 1]] - wrapped[ip[:, 0]], L)
            row["n_self_image_contacts"] = int(np.sum(np.any(np.abs(du - dm) > 0.25 * L, axis=1)))
            cc_size_of_agg[labels] = np.bincount(cc)[cc]
        else:
            for c in ("n_contact_pairs", "n_cross_contacts", "n_contact_clusters", "Q_b_contact",
                      "contact_match_fraction", "n_split_aggregates", "n_self_image_contacts"):
                row[c] = float("nan")
        M, com, rg, rg_c, extent = aggregate_geometry(labels, unwrapped, radii)

        # fractal dimensions
        D_ens, n_ens = ensemble_dimension(sizes, rg, self.fractal_min_size)
        D_mass = np.full(agg_ids.size, np.nan)
        big = np.flatnonzero(sizes >= self.fractal_min_size)
        if big.size:
            order = np.argsort(labels, kind="stable")
            starts = np.r_[0, np.cumsum(sizes)]
            for a in big:
                members = order[starts[a]:starts[a + 1]]
                D_mass[a] = mass_radius_dimension(unwrapped[members], radii[members])
        # largest aggregate (ties: smallest id)
        a_big = int(np.argmax(sizes))
        row["rg_largest"] = float(rg[a_big]) if sizes[a_big] >= 2 else float("nan")
        row["D_ensemble"], row["D_ensemble_n"] = D_ens, n_ens
        row["D_mass_largest"] = float(D_mass[a_big])
        s_vals, s_cnt = np.unique(sizes, return_counts=True)
        row["size_counts"] = " ".join(f"{s}:{c}" for s, c in zip(s_vals, s_cnt))
        row["run"], row["dump"] = self.run_label, self.dump_path

        keep = sizes >= self.agg_min_size
        agg_table = {"frame": np.full(int(keep.sum()), ts.frame), "step": step, "T": T,
                     "agg_id": agg_ids[keep], "size": sizes[keep], "x_com": com[keep, 0],
                     "y_com": com[keep, 1], "z_com": com[keep, 2], "rg": rg[keep],
                     "rg_centres": rg_c[keep], "extent": extent[keep], "D_mass": D_mass[keep],
                     "contact_cluster_size": cc_size_of_agg[keep]}

        for c in self._scalars:
            self._scalars[c].append(row[c])
        members_big = np.flatnonzero(labels == a_big)
        self._final = FrameDetails(
            frame=ts.frame, step=step, T=T, stats=st, aggregates=agg_table,
            largest_ids=ids[members_big], largest_centres=unwrapped[members_big],
            largest_radii=radii[members_big], n_contact_pairs=row["n_contact_pairs"])
        if self.on_frame is not None:
            self.on_frame(row, agg_table)
        self._n_done += 1

    def _conclude(self):
        table = {}
        for c, vals in self._scalars.items():
            arr = np.asarray(vals)
            table[c] = arr.astype(float) if arr.dtype == object else arr
        self.results.table = table
        self.results.Q_a = table["Q_a"]
        self.results.Q_b = table["Q_b"]
        self.results.final = self._final
        self._has_run = True

    # ---- guarded results (freud pattern) ----------------------------------------------------

    @_requires_run
    def table(self):
        """Per-frame scalars: dict of arrays keyed by FRAME_COLUMNS (no run/dump/size_counts)."""
        return self.results.table

    @_requires_run
    def Q_a(self):
        """Fraction of spheres bonded to at least one other, per frame."""
        return self.results.table["Q_a"]

    @_requires_run
    def Q_b(self):
        """Fraction of spheres in the largest aggregate (0 if none has >= 2), per frame."""
        return self.results.table["Q_b"]

    @_requires_run
    def T(self):
        """Dimensionless time T = step dt V_o / d_o per frame (NaN if unknown)."""
        return self.results.table["T"]

    @_requires_run
    def steps(self):
        """Timestep of each frame (``step`` is AnalysisBase's frame stride)."""
        return self.results.table["step"]

    @_requires_run
    def n_aggregates(self):
        """Number of aggregates per frame (free spheres count as aggregates of one)."""
        return self.results.table["n_aggregates"]

    @_requires_run
    def final(self) -> FrameDetails:
        """Details of the last analysed frame (None if no frame was analysed)."""
        return self.results.final


def stats_from_dump(dump_path, **kwargs) -> list:
    """Per-frame dicts (FRAME_COLUMNS) of a whole dump, e.g. to compare with the engine's
    history. Raises DumpError on a corrupt dump."""
    rows = []
    ana = AggregateAnalysis.from_dump(dump_path, on_frame=lambda row, _a: rows.append(row),
                                      **kwargs)
    ana.run()
    return rows
