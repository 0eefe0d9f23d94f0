"""`lammps-agglom stats`: aggregate statistics and plots from the engine's LAMMPS dump files.

    lammps-agglom stats DUMP [DUMP ...] --csv OUT.csv --plot OUT.png
    python analysis/cluster_stats.py DUMP ...      (the same, from a checkout)

Per frame: T, Q_a, Q_b, aggregate count, size distribution, radii of gyration (unwrapped),
fractal dimensions and a contact-cluster cross-check; CSV rows are written as frames are read.
--plot OUT.png writes OUT.png (Q_a, Q_b against T, runs overlaid, as the paper's Figs. 3-4),
OUT_sizes.png (final size distributions) and OUT_largest.png (largest aggregate in 3-D).
Every output is written to a temporary file beside it and moved into place (os.replace) at
the end, only when every dump gave at least one frame: a failed run leaves earlier outputs
untouched. Exit status: 0 on success, 1 if any dump could not be analysed to its end (one
ERROR line each; results before the bad frame are kept), 2 on bad usage (one ERROR line: an
option out of range, --time-per-step against a dump's .json, a --history of another run).
See docs/analysis.md.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import re
import sys
import warnings

import numpy as np

from .aggregate_analysis import (AGGREGATE_COLUMNS, FRAME_COLUMNS, PARAMETER_RANGES,
                                 AggregateAnalysis, parameter_problem)
from .consistency import (HISTORY_REQUIRED, history_scene, history_time_per_step,
                          results_difference, scene_difference, time_per_step_conflict)
from .contacts import DEFAULT_CONTACT_TOL
from .dump import DumpError, read_meta
from .geometry import DEFAULT_FRACTAL_MIN_SIZE

#: Scene parameters that may label a run, in order of preference.
LABEL_KEYS = ("Q_o", "Q_h", "Q_v", "N_s", "mu", "seed")
#: At most this many runs get a 3-D panel of their largest aggregate.
MAX_3D_PANELS = 6


def run_labels(dumps, metas):
    """Legend labels: the FILE.json parameters that differ between runs (all of Q_o, Q_h,
    seed for a single run); the file name where a run has no FILE.json. Also returns the
    parameters common to all runs, for the title."""
    keys = [k for k in LABEL_KEYS if any(m and k in m for m in metas)]
    with_meta = [m for m in metas if m]
    varying = [k for k in keys if len({repr(m.get(k)) for m in with_meta}) > 1]
    if not varying:
        varying = [k for k in ("Q_o", "Q_h", "seed") if k in keys]
    common = [k for k in keys if k not in varying and with_meta
              and len({repr(m.get(k)) for m in with_meta}) == 1 and k in with_meta[0]]
    labels = []
    for path, m in zip(dumps, metas):
        if m:
            labels.append(", ".join(f"{k}={m[k]:g}" if isinstance(m.get(k), (int, float))
                                    else f"{k}={m.get(k)}" for k in varying if k in m))
        else:
            labels.append(os.path.basename(path))
    if len(set(labels)) < len(labels):  # identical parameters: disambiguate by file name
        labels = [f"{lab} ({os.path.basename(p)})" if lab else os.path.basename(p)
                  for lab, p in zip(labels, dumps)]
    title = ", ".join(f"{k}={with_meta[0][k]:g}" if isinstance(with_meta[0][k], (int, float))
                      else f"{k}={with_meta[0][k]}" for k in common) if with_meta else ""
    return labels, title


def read_history(path):
    """The engine's history CSV as a dict of float arrays (columns step, T, Q_a, Q_b, ...)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    out = {}
    for k in rows[0]:
        try:
            out[k] = np.array([float(r[k]) for r in rows])
        except (TypeError, ValueError):
            pass
    return out


def _fmt(v):
    if isinstance(v, (np.floating, np.integer)):
        v = v.item()
    return v


class Outputs:
    """The run's output files, each written to a temporary file in its own folder and moved
    over the final name (os.replace, atomic on one file system) by :meth:`commit`, or removed
    by :meth:`discard`: a run that fails leaves the files of an earlier run as they were."""

    def __init__(self):
        self.pending = []  # (temporary path, final path, open file)

    def open(self, path, mode="w"):
        """A new file that becomes ``path`` on commit. Raises OSError naming ``path``."""
        folder, name = os.path.split(os.path.abspath(path))
        tmp = os.path.join(folder, f".{name}.{os.getpid()}.tmp")
        try:
            fh = open(tmp, mode, newline="") if "b" not in mode else open(tmp, mode)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, path) from None
        self.pending.append((tmp, path, fh))
        return fh

    def reserve(self, path):
        """The temporary path (already created, so writable) that becomes ``path`` on commit,
        for writers that take a name (matplotlib)."""
        self.open(path, "wb").close()
        return self.pending[-1][0]

    def commit(self):
        for _, _, fh in self.pending:
            fh.close()
        for tmp, path, _ in self.pending:
            os.replace(tmp, path)
        self.pending = []

    def discard(self):
        for tmp, _, fh in self.pending:
            fh.close()
            try:
                os.remove(tmp)
            except OSError:
                pass
        self.pending = []


class CsvStreams:
    """Frame and aggregate CSVs, one row written (and flushed) per frame, into files of
    ``outputs`` (committed or discarded with them)."""

    def __init__(self, outputs, frame_path, agg_path):
        self.frame_fh = outputs.open(frame_path) if frame_path else None
        self.agg_fh = outputs.open(agg_path) if agg_path else None
        self.frame_w = self.agg_w = None
        if self.frame_fh:
            self.frame_w = csv.writer(self.frame_fh)
            self.frame_w.writerow(FRAME_COLUMNS)
        if self.agg_fh:
            self.agg_w = csv.writer(self.agg_fh)
            self.agg_w.writerow(AGGREGATE_COLUMNS)

    def callback(self, label, dump):
        def on_frame(row, aggs):
            if self.frame_w:
                self.frame_w.writerow([_fmt(row[c]) for c in FRAME_COLUMNS])
                self.frame_fh.flush()
            if self.agg_w:
                n = len(aggs["agg_id"])
                cols = []
                for c in AGGREGATE_COLUMNS:
                    if c == "run":
                        cols.append([label] * n)
                    elif c == "dump":
                        cols.append([dump] * n)
                    else:
                        v = aggs[c]
                        cols.append(v.tolist() if isinstance(v, np.ndarray) else [_fmt(v)] * n)
                self.agg_w.writerows(zip(*cols))
                self.agg_fh.flush()
        return on_frame


# ------------------------------------------------------------------------------------------
# Plots
# ------------------------------------------------------------------------------------------

def _save(fig, path, fmt):
    """Save to ``path`` (a temporary file of Outputs) in format ``fmt`` (the final name's
    suffix: the temporary name's is not)."""
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=120, format=fmt)
    plt.close(fig)


def _plot_paths(out_png):
    root, ext = os.path.splitext(out_png)
    ext = ext or ".png"
    return root + ext, root + "_sizes" + ext, root + "_largest" + ext


def plot_histories(runs, histories, title, path, fmt=None):
    """Q_a (top) and Q_b (bottom) against T, one line per run (paper Figs. 3 and 4)."""
    import matplotlib.pyplot as plt

    use_T = all(np.all(np.isfinite(r["T"])) for r in runs if len(r["T"]))
    fig, (ax_a, ax_b) = plt.subplots(2, 1, sharex=True, figsize=(6.4, 6.4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, r in enumerate(runs):
        if not len(r["T"]):
            continue
        col = colors[i % len(colors)]
        x = r["T"] if use_T else r["step"]
        ax_a.plot(x, r["Q_a"], "-", color=col, label=r["label"])
        ax_b.plot(x, r["Q_b"], "-", color=col, label=r["label"])
    for j, (hpath, h, pair) in enumerate(histories):
        if not h or "Q_a" not in h:
            continue
        col = colors[pair % len(colors)] if pair is not None else "k"
        x = h.get("T") if use_T else h.get("step")
        if x is None:
            continue
        lab = f"history {os.path.basename(hpath)}"
        ax_a.plot(x, h["Q_a"], "--", color=col, lw=1, label=lab)
        ax_b.plot(x, h["Q_b"], "--", color=col, lw=1, label=lab)
    ax_a.set_ylabel("$Q_a = N_a/N_s$")
    ax_b.set_ylabel("$Q_b = N_b/N_s$")
    ax_b.set_xlabel("$T = t\\,V_o/d_o$" if use_T else "timestep")
    for ax in (ax_a, ax_b):
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    ax_a.legend(fontsize=8, loc="best")
    if title:
        ax_a.set_title(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path, fmt)


#: Up to this largest size the histogram has one bar per size; beyond, log-spaced bins.
MAX_LINEAR_SIZE = 20


def size_bins(max_size: int) -> np.ndarray:
    """Bin edges for aggregate sizes 1..max_size: one bin per size up to MAX_LINEAR_SIZE,
    else integer edges growing by about sqrt(2) (1, 2, 3, 4, 6, 8, 11, 16, ...), each bin
    [lo, hi) holding whole sizes."""
    if max_size <= MAX_LINEAR_SIZE:
        return np.arange(1, max_size + 2) - 0.5
    edges = [1]
    while edges[-1] <= max_size:
        edges.append(max(edges[-1] + 1, int(round(edges[-1] * math.sqrt(2)))))
    return np.array(edges, dtype=float) - 0.5


def plot_sizes(runs, path, fmt=None):
    """Final-frame size distribution as histograms: the number of aggregates, and the fraction
    of spheres they hold, per size bin (one bar per size for small aggregates, log-spaced bins
    otherwise). Tick labels are whole sizes."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, MaxNLocator, NullFormatter

    finals = [r for r in runs if r["final"] is not None]
    max_size = max((int(r["final"].stats.sizes.max()) for r in finals), default=1)
    edges = size_bins(max(max_size, 4))  # a bar stays a bar when all are free
    log_x = max_size > MAX_LINEAR_SIZE
    fig, (ax_n, ax_f) = plt.subplots(1, 2, figsize=(10, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, r in enumerate(finals):
        fin = r["final"]
        sizes = fin.stats.sizes
        n_s = sizes.sum()
        tag = f"{r['label']} (T={fin.T:.3g})" if math.isfinite(fin.T) else \
            f"{r['label']} (step {fin.step})"
        counts, _ = np.histogram(sizes, bins=edges)
        frac, _ = np.histogram(sizes, bins=edges, weights=sizes / n_s)
        col = colors[i % len(colors)]
        fill = len(finals) == 1  # one run: filled bars; several: outlines that overlay
        for ax, h in ((ax_n, counts), (ax_f, frac)):
            ax.stairs(h, edges, fill=fill, alpha=0.6 if fill else 1.0, color=col, lw=1.5,
                      label=tag)
    ax_n.set_yscale("log")
    ax_n.set_ylim(bottom=0.7)
    for ax in (ax_n, ax_f):
        if log_x:
            ax.set_xscale("log")
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_formatter(NullFormatter())
        else:
            ax.xaxis.set_major_locator(MaxNLocator(integer=True, nbins=10, min_n_ticks=1))
        ax.set_xlim(edges[0], edges[-1])
        ax.set_xlabel("aggregate size $N$ (spheres)")
        ax.grid(alpha=0.3, which="major")
    ax_n.set_ylabel("number of aggregates")
    ax_f.set_ylabel("fraction of spheres in aggregates of size $N$")
    ax_n.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    if finals:
        ax_n.legend(fontsize=8)
    fig.suptitle("size distribution, final frame" + (" (log-spaced bins)" if log_x else ""))
    fig.tight_layout()
    _save(fig, path, fmt)


def plot_largest(runs, path, fmt=None):
    """3-D scatter of each run's largest final aggregate, spheres drawn (approximately) to
    scale, in micrometres about the centre of mass (paper Fig. 1)."""
    import matplotlib.pyplot as plt

    runs = [r for r in runs if r["final"] is not None][:MAX_3D_PANELS]
    n = max(len(runs), 1)
    ncol = min(n, 3)
    nrow = math.ceil(n / ncol)
    panel = 4.5
    fig = plt.figure(figsize=(panel * ncol, panel * nrow))
    for i, r in enumerate(runs):
        fin = r["final"]
        ax = fig.add_subplot(nrow, ncol, i + 1, projection="3d")
        c = fin.largest_centres
        a = fin.largest_radii
        m = a ** 3
        c = (c - (m[:, None] * c).sum(0) / m.sum()) * 1e6  # um about the centre of mass
        a_um = a * 1e6
        half = max(float(np.max(np.abs(c) + a_um[:, None])), float(a_um.max()))
        for set_lim in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
            set_lim(-half, half)
        ax.set_box_aspect((1, 1, 1))
        # marker diameter in points: the cube (side 2*half) spans ~65% of the panel width
        pts_per_um = 0.65 * panel * 72 / (2 * half)
        ax.scatter(c[:, 0], c[:, 1], c[:, 2], s=(2 * a_um * pts_per_um) ** 2, c=c[:, 2],
                   cmap="viridis", edgecolors="k", linewidths=0.3, alpha=0.9, depthshade=True)
        ax.set_xlabel("x (µm)")
        ax.set_ylabel("y (µm)")
        ax.set_zlabel("z (µm)")
        tinfo = f"T={fin.T:.3g}" if math.isfinite(fin.T) else f"step {fin.step}"
        ax.set_title(f"{r['label']}\nlargest: {len(a)} spheres, {tinfo}", fontsize=9, pad=14)
    if not runs:
        fig.text(0.5, 0.5, "no frame analysed", ha="center")
    fig.subplots_adjust(left=0.02, right=0.95, bottom=0.04, top=0.9, wspace=0.15, hspace=0.2)
    _save(fig, path, fmt)


# ------------------------------------------------------------------------------------------

class Parser(argparse.ArgumentParser):
    """argparse with bad usage as one line, like the engine's bad -var lines: ``ERROR: --stride
    -1 is invalid: it must be an integer >= 1 (...)``, exit status 2."""

    def error(self, message):
        m = re.match(r"argument (\S+): (.*)", message, re.S)
        if m and m.group(2).startswith(m.group(1).split("/")[0] + " "):
            self.exit(2, f"ERROR: {m.group(2)}\n")  # a validator's line: it names the option
        self.exit(2, f"ERROR: {message}; see {self.prog} --help\n")


def _option_value(name):
    """argparse type= for the option --NAME (name as in PARAMETER_RANGES): a number in its
    valid range, else ArgumentTypeError naming the option, the value and the range."""
    option = "--" + name.replace("_", "-")
    kind, example = PARAMETER_RANGES[name][0], PARAMETER_RANGES[name][-1]

    def convert(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{option} {text!r} is not {'an integer' if kind is int else 'a number'}; "
                f"give e.g. {option} {example}") from None
        why = parameter_problem(name, value)
        if why is not None:
            raise argparse.ArgumentTypeError(
                f"{option} {text} is invalid: it {why}; give e.g. {option} {example}")
        return value
    convert.__name__ = name
    return convert


def build_parser(prog="cluster_stats.py"):
    p = Parser(
        prog=prog,
        description="Aggregate statistics (Q_a, Q_b, sizes, radii of gyration, fractal "
                    "dimension, contact cross-check) from lammps-agglom dump files.")
    p.add_argument("dumps", nargs="+", metavar="DUMP",
                   help="dump files (dump custom ... id i_agg x y z vx vy vz radius ix iy iz); "
                        "FILE.json beside each gives T and the run's parameters")
    p.add_argument("--csv", metavar="OUT.csv", help="per-frame CSV (one row per frame and dump)")
    p.add_argument("--agg-csv", metavar="PATH",
                   help="per-aggregate CSV (default: OUT_aggregates.csv beside --csv)")
    p.add_argument("--no-agg-csv", action="store_true", help="do not write the per-aggregate CSV")
    p.add_argument("--agg-min-size", type=_option_value("agg_min_size"), default=2, metavar="N",
                   help="per-aggregate CSV rows for aggregates of at least N spheres (default 2)")
    p.add_argument("--plot", metavar="OUT.png",
                   help="write OUT.png (Q_a, Q_b vs T), OUT_sizes.png, OUT_largest.png")
    p.add_argument("--history", nargs="+", default=[], metavar="HIST.csv",
                   help="engine history CSVs to overlay (dashed); paired with the dumps in "
                        "order when as many are given; each must be of a dump's run")
    p.add_argument("--time-per-step", type=_option_value("time_per_step"), metavar="X",
                   help="T per timestep for dumps without FILE.json (else the step is "
                        "reported); an error where it disagrees with a FILE.json")
    p.add_argument("--radius", type=_option_value("radius"), metavar="A",
                   help="sphere radius (m) if the dump has no radius column and no FILE.json")
    p.add_argument("--contact-tol", type=_option_value("contact_tol"),
                   default=DEFAULT_CONTACT_TOL, metavar="TOL",
                   help="touching if distance < (a_i+a_j)(1+TOL), TOL in [0, 1) "
                        "(default %(default)g)")
    p.add_argument("--no-contacts", action="store_true",
                   help="skip the contact-cluster cross-check (faster)")
    p.add_argument("--unwrap", choices=("images", "contacts"),
                   help="unwrap aggregates by image flags (default when ix iy iz are dumped) "
                        "or by a BFS over touching spheres with minimum image")
    p.add_argument("--fractal-min-size", type=_option_value("fractal_min_size"),
                   default=DEFAULT_FRACTAL_MIN_SIZE, metavar="N",
                   help="aggregates of at least N >= 2 spheres enter the fractal fits "
                        "(default %(default)d)")
    p.add_argument("--stride", type=_option_value("stride"), default=1, metavar="K",
                   help="analyse every K-th frame (K >= 1)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: when stderr is a terminal)")
    return p


class UsageError(Exception):
    """Inputs that do not go together (exit status 2, one ERROR line, nothing written)."""


def load_histories(paths, dumps, metas):
    """[(path, rows, pair)] of the --history files, each checked to be of a dump's run: a
    history paired with a dump (as many histories as dumps) must match that dump's scene, an
    unpaired one the scene of some dump (scene_difference). Raises UsageError. Returns also
    the warnings for histories whose scene cannot be compared with anything."""
    out, notes = [], []
    paired = len(paths) == len(dumps)
    for j, path in enumerate(paths):
        try:
            rows = read_history(path)
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise UsageError(f"--history {path} cannot be read: "
                             f"{getattr(exc, 'strerror', None) or exc}; give the run's "
                             "history.csv") from None
        missing = [c for c in HISTORY_REQUIRED if c not in rows]
        if not rows or missing:
            raise UsageError(f"--history {path} is not an engine history: it has no rows "
                             f"with the numeric columns {', '.join(missing or HISTORY_REQUIRED)}"
                             "; give the history.csv of a run (-var history)")
        scene, src = history_scene(path, rows)
        candidates = [j] if paired else range(len(dumps))
        diffs = [scene_difference(path, rows, scene, src, dumps[k], metas[k])
                 for k in candidates]
        # comparable: a dump's .json, and the history's scene or its T per step
        comparable = any(metas[k] for k in candidates) and (
            scene is not None or history_time_per_step(rows) is not None)
        if comparable and all(d is not None for d, k in zip(diffs, candidates) if metas[k]):
            first = next(d for d in diffs if d is not None)
            whose = f"the run of {dumps[j]}" if paired else "the run of any DUMP given"
            raise UsageError(f"--history {path} is not {whose}: {first}; give the history "
                             "written by the same run as the dump (or drop --history)")
        if not comparable:
            notes.append(f"warning: --history {path} is not checked to be of the dumps' run: "
                         "there is no DUMP.json, or neither its run's summary.json beside it "
                         "nor a row past step 0 to compare")
        out.append((path, rows, j if paired else None))
    return out, notes


def main(argv=None, prog="cluster_stats.py") -> int:
    args = build_parser(prog).parse_args(argv)
    if args.no_contacts and args.unwrap == "contacts":
        print("ERROR: --unwrap contacts needs the contact detection; drop --no-contacts",
              file=sys.stderr)
        return 2
    agg_path = None
    if args.csv and not args.no_agg_csv:
        agg_path = args.agg_csv or os.path.splitext(args.csv)[0] + "_aggregates.csv"
    elif args.agg_csv and not args.no_agg_csv:
        agg_path = args.agg_csv
    progress = sys.stderr.isatty() if args.progress is None else args.progress

    n_failed = 0
    metas, bad_meta = [], set()
    for d in args.dumps:
        try:
            metas.append(read_meta(d))
        except DumpError as exc:
            print(f"ERROR: {exc.one_line()}", file=sys.stderr)
            metas.append(None)
            bad_meta.add(d)
            n_failed += 1
    try:
        for d, m in zip(args.dumps, metas):
            conflict = time_per_step_conflict(d, m, args.time_per_step, "--time-per-step")
            if conflict:
                raise UsageError(conflict)
        histories, notes = load_histories(args.history, args.dumps, metas)
    except UsageError as exc:
        print(f"ERROR: {exc}", file=sys.stderr)
        return 2
    for note in notes:
        print(note, file=sys.stderr)
    labels, title = run_labels(args.dumps, metas)

    outputs = Outputs()
    try:
        streams = CsvStreams(outputs, args.csv, agg_path)
        plot_tmp = ([(outputs.reserve(p), os.path.splitext(p)[1][1:] or "png")
                     for p in _plot_paths(args.plot)] if args.plot else None)
    except OSError as exc:
        outputs.discard()
        print(f"ERROR: cannot write {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 1
    try:
        runs = []
        for dump, label in zip(args.dumps, labels):
            run = {"label": label, "dump": dump, "T": np.zeros(0), "step": np.zeros(0),
                   "Q_a": np.zeros(0), "Q_b": np.zeros(0), "final": None}
            runs.append(run)
            if dump in bad_meta:
                continue
            try:
                ana = AggregateAnalysis.from_dump(
                    dump, time_per_step=args.time_per_step, radius=args.radius,
                    contact_tol=args.contact_tol, contacts=not args.no_contacts,
                    unwrap=args.unwrap, fractal_min_size=args.fractal_min_size,
                    agg_min_size=args.agg_min_size, run_label=label,
                    on_frame=streams.callback(label, dump))
                if ana.time_per_step is None:
                    print(f"warning: {dump}: no {dump}.json and no --time-per-step; T is "
                          "reported as NaN, plots use the timestep", file=sys.stderr)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)  # MDAnalysis reader chatter
                    try:
                        ana.run(step=args.stride, verbose=progress)
                    finally:
                        if getattr(ana, "_has_run", False):
                            t = ana.table
                            run.update(T=t["T"], step=t["step"], Q_a=t["Q_a"], Q_b=t["Q_b"],
                                       final=ana.final)
            except DumpError as exc:
                n_failed += 1
                print(f"ERROR: {exc.one_line()}", file=sys.stderr)
            except OSError as exc:
                n_failed += 1
                print(f"ERROR: {dump}: {exc.strerror or exc}", file=sys.stderr)
        for path, rows, pair in histories:
            if pair is not None and len(runs[pair]["step"]):
                r = runs[pair]
                diff = results_difference(rows, r["step"], r["Q_a"], r["Q_b"])
                if diff:
                    raise UsageError(f"--history {path} is not the run of {r['dump']}: {diff}; "
                                     "give the history written by the same run as the dump "
                                     "(or drop --history)")
        empty = [r["dump"] for r in runs if r["final"] is None]
        if empty:
            outputs.discard()
            if args.csv or agg_path or args.plot:
                print(f"note: nothing written: no frame analysed in {', '.join(empty)}; "
                      "earlier output files are unchanged", file=sys.stderr)
            return 1
        if plot_tmp:
            import matplotlib

            matplotlib.use("Agg")
            (p_hist, f_hist), (p_sizes, f_sizes), (p_big, f_big) = plot_tmp
            plot_histories(runs, histories, title, p_hist, f_hist)
            plot_sizes(runs, p_sizes, f_sizes)
            plot_largest(runs, p_big, f_big)
        outputs.commit()
    except UsageError as exc:
        outputs.discard()
        print(f"ERROR: {exc}", file=sys.stderr)
        return 2
    except BaseException:
        outputs.discard()  # an interrupted or crashed run leaves no partial outputs either
        raise
    return 1 if n_failed else 0


if __name__ == "__main__":
    sys.exit(main())
