"""`AggregateAnalysis`: per-frame aggregate statistics of an engine dump, an MDAnalysis
`AnalysisBase` (results in `self.results`), and the checks of its parameters.

Per frame: Q_a, Q_b and the sizes with lammps_agglom.stats.aggregate_stats on the frame's
i_agg (the function the engine uses live, so they agree exactly); each aggregate's radius of
gyration, unwrapped by the image flags or by touching spheres (geometry.py); fractal
dimensions; the contact cross-check (contacts.py). Only scalars per frame and the last frame's
details are kept, so memory does not grow with the number of frames.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from ..stats import aggregate_stats
from .consistency import time_per_step_conflict
from .contacts import DEFAULT_CONTACT_TOL, compare_contacts, contact_clusters, contact_pairs
from .dump import (DumpError, DumpScan, locate_bad_line, meta_path, missing_column_message,
                   open_dump, read_meta, scan_dump, time_per_step_from_meta)
from .geometry import (DEFAULT_FRACTAL_MIN_SIZE, aggregate_geometry, ensemble_dimension,
                       mass_radius_dimension, minimum_image, unwrap_by_contacts,
                       unwrap_by_images)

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



class NotRunError(RuntimeError):
    """A result was read before :meth:`AggregateAnalysis.run` was called."""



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
