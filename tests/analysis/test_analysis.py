"""Tests of the dump post-processing (lammps_agglom.analysis, lammps-agglom stats).

Synthetic dumps in the engine's format: `id i_agg x y z vx vy vz radius ix iy iz`, wrapped
positions plus image flags, periodic box.
"""
from __future__ import annotations

import csv
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lammps_agglom.analysis import (
    AggregateAnalysis, DumpError, NotRunError, aggregate_geometry, cluster_stats, contact_pairs,
    ensemble_dimension, mass_radius_dimension, scan_dump, stats_from_dump,
)
from lammps_agglom.stats import aggregate_stats

from helpers import DUMP_BOX, DUMP_COLS as COLS, DUMP_RADIUS, HISTORY_HEADER, META, ROOT as REPO
from helpers import Scene, chain_centres, fcc_ball, frame_text, known_scene, write

A = DUMP_RADIUS  # sphere radius, m
D = 2 * A        # touching distance of equal spheres
L = DUMP_BOX     # box side, m

CLI = REPO / "analysis" / "cluster_stats.py"


def chain(n, start, axis=0, spacing=0.999 * D):
    return chain_centres(n, start, spacing, axis)


def rg_exact(xu, radius=A):
    """Radius-aware mass-weighted Rg of equal spheres (m)."""
    xu = np.asarray(xu)
    return math.sqrt(np.mean(np.sum((xu - xu.mean(0)) ** 2, 1)) + 0.6 * radius ** 2)


# ---------------------------------------------------------------------------------------------
# Known clusters, periodic wrapping
# ---------------------------------------------------------------------------------------------

def test_known_clusters_with_periodic_wrapping(tmp_path):
    s = known_scene()
    dump = write(tmp_path / "a.dump", s.text(0), s.text(100), meta=META)
    assert "-1" in Path(dump).read_text().split("ITEM: ATOMS")[1]  # some image flags set
    rows = stats_from_dump(dump)
    assert len(rows) == 2
    r = rows[1]
    assert r["step"] == 100
    assert r["T"] == pytest.approx(100 * 1e-6 * 20.0 / 4e-4, rel=1e-12)
    assert r["n_spheres"] == 18
    assert r["Q_a"] == 15 / 18 and r["Q_b"] == 8 / 18
    assert r["n_aggregates"] == 6 and r["n_free"] == 3 and r["n_multi"] == 3
    assert r["largest"] == 8 and r["size_counts"] == "1:3 2:1 5:1 8:1"
    assert r["n_agg_id_mismatch"] == 0
    assert r["rg_largest"] == pytest.approx(rg_exact(np.array(s.pos[5:13])), rel=1e-9)
    # bonded spheres all touch: contact clusters are exactly the aggregates here
    assert r["n_contact_clusters"] == 6 and r["contact_match_fraction"] == 1.0
    assert r["n_split_aggregates"] == 0 and r["n_cross_contacts"] == 0
    assert r["n_contact_pairs"] == 4 + 12 + 1
    assert r["n_self_image_contacts"] == 0

    ana = AggregateAnalysis.from_dump(dump)
    ana.run()
    aggs = ana.final.aggregates
    by_id = dict(zip(aggs["agg_id"].tolist(), aggs["rg"].tolist()))
    assert set(by_id) == {1, 6, 14}
    assert by_id[1] == pytest.approx(rg_exact(np.array(s.pos[0:5])), rel=1e-9)
    assert by_id[14] == pytest.approx(rg_exact(np.array(s.pos[13:15])), rel=1e-9)
    # the largest aggregate comes back contiguous (unwrapped), as a cube of touching spheres
    c = ana.final.largest_centres
    assert np.ptp(c, axis=0) == pytest.approx([0.999 * D] * 3, rel=1e-9)


@pytest.mark.parametrize("unwrap,cols", [("images", COLS), ("contacts", COLS),
                                          (None, "id i_agg x y z radius"),
                                          (None, "id i_agg xu yu zu radius")])
def test_aggregate_longer_than_half_box(tmp_path, unwrap, cols):
    """A chain of 0.9 L across the boundary: minimum image would fold it; image flags (and the
    contact BFS fallback, and dumped xu yu zu) keep it whole."""
    n = int(0.9 * L / (0.999 * D))
    s = Scene().add(chain(n, [0.1 * L, 0.0, 0.0]))
    s.add([[0, 1e-3, 1e-3]], bonded=False)
    dump = write(tmp_path / "long.dump", s.text(0, cols=cols))
    ana = AggregateAnalysis.from_dump(dump, unwrap=unwrap)
    ana.run()
    assert ana.unwrap == (unwrap or ("contacts" if "ix" not in cols and "xu" not in cols
                                     else "images"))
    expect = rg_exact(np.array(s.pos[:n]))
    assert ana.table["rg_largest"][0] == pytest.approx(expect, rel=1e-9)
    # it comes back contiguous, as long as it is
    assert np.ptp(ana.final.largest_centres[:, 0]) == pytest.approx((n - 1) * 0.999 * D, rel=1e-9)


def test_aggregate_spanning_the_box_touches_its_image(tmp_path):
    """A chain as long as the box touches its own periodic image: still contiguous by image
    flags, and the self-image contact is reported, not mistaken for a bond."""
    n = 21
    s = Scene().add(chain(n, [0.0, 0.0, 0.0], spacing=(L - 0.99 * D) / (n - 1)))  # gap 0.99 D
    dump = write(tmp_path / "span.dump", s.text(0))
    (r,) = stats_from_dump(dump)
    assert r["Q_b"] == 1.0 and r["n_contact_clusters"] == 1
    assert r["n_self_image_contacts"] == 1  # last sphere touches the first one's image
    assert r["n_contact_pairs"] == n
    assert r["rg_largest"] == pytest.approx(rg_exact(np.array(s.pos)), rel=1e-9)


def test_float64_positions_are_used(tmp_path):
    """MDAnalysis keeps positions in float32; the analysis reads x y z in float64."""
    rng = np.random.default_rng(3)
    c = fcc_ball(4 * D) + rng.normal(scale=1e-9, size=(1, 3)) + 1.234567891234e-4
    s = Scene().add(c)
    dump = write(tmp_path / "f64.dump", s.text(0))
    (r,) = stats_from_dump(dump, contacts=False)
    assert r["rg_largest"] == pytest.approx(rg_exact(c), rel=1e-12)


# ---------------------------------------------------------------------------------------------
# AnalysisBase = aggregate_stats, guarded results
# ---------------------------------------------------------------------------------------------

def _random_frames(n=200, frames=4, seed=0):
    rng = np.random.default_rng(seed)
    ids = np.arange(1, n + 1)
    texts, aggs = [], []
    for f in range(frames):
        # random partition into groups, 30% of spheres freed; aggregate id = smallest member
        group = rng.integers(0, n // 3, size=n)
        group[rng.random(n) < 0.3] = -1  # free spheres keep i_agg == id
        agg = ids.copy()
        for g in np.unique(group[group >= 0]):
            agg[group == g] = ids[group == g].min()
        pos = rng.uniform(-L / 2, L / 2, size=(n, 3))
        texts.append(frame_text(10 * f, ids, agg, pos, A))
        aggs.append(agg)
    return texts, aggs


def test_analysisbase_equals_aggregate_stats(tmp_path):
    texts, aggs = _random_frames()
    dump = write(tmp_path / "rand.dump", *texts)
    ana = AggregateAnalysis.from_dump(dump, contacts=False)
    with pytest.raises(NotRunError, match="run"):
        ana.Q_a
    with pytest.raises(NotRunError):
        ana.final
    ana.run()
    assert len(ana.Q_a) == len(aggs)
    for f, agg in enumerate(aggs):
        st = aggregate_stats(agg)
        assert ana.Q_a[f] == st.Q_a and ana.Q_b[f] == st.Q_b      # exact, same function
        assert ana.n_aggregates[f] == st.n_aggregates
    assert np.array_equal(ana.final.stats.sizes, aggregate_stats(aggs[-1]).sizes)
    assert np.isnan(ana.T).all()  # no FILE.json, no time_per_step
    assert list(ana.steps) == [0, 10, 20, 30]


def test_time_per_step_option_and_free_spheres_only(tmp_path):
    ids = np.arange(1, 6)
    pos = np.stack([np.arange(5) * 5 * D, np.zeros(5), np.zeros(5)], 1)
    dump = write(tmp_path / "free.dump", frame_text(40, ids, ids, pos, A))
    (r,) = stats_from_dump(dump, time_per_step=0.5)
    assert r["T"] == 20.0
    assert r["Q_a"] == 0.0 and r["Q_b"] == 0.0 and r["n_aggregates"] == 5
    assert math.isnan(r["rg_largest"]) and math.isnan(r["D_ensemble"])


def test_engine_convention_violation_is_counted(tmp_path):
    s = known_scene()
    s.agg[0:5] = [3] * 5  # aggregate id not its smallest member id
    dump = write(tmp_path / "conv.dump", s.text(0))
    (r,) = stats_from_dump(dump)
    assert r["n_agg_id_mismatch"] == 1 and r["Q_a"] == 15 / 18


# ---------------------------------------------------------------------------------------------
# Contact cross-check
# ---------------------------------------------------------------------------------------------

def test_contact_clusters_differ_from_aggregates(tmp_path):
    """Known differences: two bonded dimers touching without a bond (across the periodic
    boundary), and two free spheres overlapping while they rebound."""
    h = L / 2
    s = Scene()
    s.add([[h - 1.5 * D, 0, 0], [h - 0.5 * D, 0, 0]])           # dimer agg 1, ends at +x edge
    s.add([[h + 0.499 * D, 0, 0], [h + 1.498 * D, 0, 0]])       # dimer agg 3, across the edge
    s.add([[0, 1e-3, 0]], bonded=False)                         # free sphere 5
    s.add([[0, 1e-3 + 0.98 * D, 0]], bonded=False)              # free 6 overlapping 5 (rebound)
    s.add([[-1e-3, -1e-3, -1e-3]], bonded=False)                # isolated free sphere 7
    dump = write(tmp_path / "cc.dump", s.text(0))
    (r,) = stats_from_dump(dump)
    assert r["n_aggregates"] == 5 and r["Q_b"] == 2 / 7 and r["Q_a"] == 4 / 7
    assert r["n_contact_pairs"] == 2 + 1 + 1
    assert r["n_cross_contacts"] == 2          # dimer-dimer and the rebounding pair
    assert r["n_contact_clusters"] == 3        # {1,2,3,4}, {5,6}, {7}
    assert r["Q_b_contact"] == 4 / 7
    assert r["contact_match_fraction"] == 1 / 7  # only sphere 7
    assert r["n_split_aggregates"] == 0        # contact clusters are unions of aggregates
    ana = AggregateAnalysis.from_dump(dump)
    ana.run()
    assert ana.final.aggregates["contact_cluster_size"].tolist() == [4, 4]


def test_contact_tolerance():
    x = np.array([[0, 0, 0], [2 * A * (1 + 5e-4), 0, 0], [0, 2 * A * (1 + 2e-3), 0]])
    pairs, dist = contact_pairs(x, A, L)
    assert pairs.tolist() == [[0, 1]]
    assert dist[0] == pytest.approx(2 * A * (1 + 5e-4), rel=1e-12)
    assert contact_pairs(x, A, L, tol=0.0)[0].shape == (0, 2)
    assert contact_pairs(x, A, L, tol=3e-3)[0].tolist() == [[0, 1], [0, 2]]


# ---------------------------------------------------------------------------------------------
# Fractal dimension
# ---------------------------------------------------------------------------------------------

def test_mass_radius_dimension_chain_and_compact():
    assert mass_radius_dimension(chain(80, [0, 0, 0]), A) == pytest.approx(1.0, abs=0.1)
    ball = fcc_ball(14 * A)
    assert len(ball) > 1000
    assert mass_radius_dimension(ball, A) == pytest.approx(3.0, abs=0.15)
    assert math.isnan(mass_radius_dimension(chain(5, [0, 0, 0]), A))  # too small to fit


def test_ensemble_dimension_through_the_pipeline(tmp_path):
    """Frame of straight chains of 10..60 spheres: D ~ 1; frame of compact FCC balls: D ~ 3."""
    big = 0.05  # m: room for all of them
    s1 = Scene()
    for k, n in enumerate((10, 15, 20, 30, 45, 60)):
        s1.add(chain(n, [-0.01, -big / 2 + (k + 0.5) * big / 7, 0]))
    s2 = Scene()
    for k, R in enumerate((3, 4, 5, 6, 8)):
        s2.add(fcc_ball(R * D) + [-big / 2 + (k + 0.5) * big / 5, 0, 0])
    d1 = write(tmp_path / "chains.dump", s1.text(0, L=big, lo=-big / 2))
    d2 = write(tmp_path / "balls.dump", s2.text(0, L=big, lo=-big / 2))
    (r1,) = stats_from_dump(d1)
    (r2,) = stats_from_dump(d2)
    assert r1["D_ensemble_n"] == 6 and r1["D_ensemble"] == pytest.approx(1.0, abs=0.1)
    assert r1["D_mass_largest"] == pytest.approx(1.0, abs=0.15)
    assert r2["D_ensemble_n"] == 5 and r2["D_ensemble"] == pytest.approx(3.0, abs=0.2)
    assert r2["n_contact_clusters"] == 5 and r2["contact_match_fraction"] == 1.0
    # fewer than 3 aggregates above the size cut: no estimate
    assert math.isnan(ensemble_dimension([50, 100], [1.0, 2.0])[0])


def test_radius_aware_rg_of_a_free_sphere():
    M, com, rg, rgc, ext = aggregate_geometry(np.array([0]), np.zeros((1, 3)), np.array([A]))
    assert rg[0] == pytest.approx(math.sqrt(0.6) * A) and rgc[0] == 0.0 and ext[0] == A


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------

def _three_frames():
    s = known_scene()
    return [s.text(0), s.text(10), s.text(20)]


def test_truncated_dump_keeps_earlier_frames(tmp_path):
    f = _three_frames()
    cut = f[2][: len(f[2]) - 150]  # ends in the middle of an atom line
    dump = write(tmp_path / "trunc.dump", f[0], f[1], cut)
    scan = scan_dump(dump)
    assert scan.n_frames == 2 and scan.error.frame == 2
    seen = []
    ana = AggregateAnalysis.from_dump(dump, on_frame=lambda row, a: seen.append(row["step"]))
    with pytest.raises(DumpError) as exc:
        ana.run()
    assert seen == [0, 10]
    assert exc.value.frame == 2 and exc.value.step == 20 and exc.value.frames_done == 2
    n_lines = len(Path(dump).read_text().splitlines())
    assert exc.value.line == n_lines
    assert "truncated" in str(exc.value)
    assert list(ana.steps) == [0, 10] and ana.complete is False  # partial results available

    out = tmp_path / "out.csv"
    proc = subprocess.run([sys.executable, str(CLI), dump, "--csv", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("ERROR:")]
    assert len(errors) == 1 and "frame 2 (step 20)" in errors[0] and f"line {n_lines}" in errors[0]
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    assert [r["step"] for r in rows] == ["0", "10"]


def test_frame_cut_at_a_line_boundary(tmp_path):
    f = _three_frames()
    lines = f[1].splitlines(keepends=True)
    dump = write(tmp_path / "cut.dump", f[0], "".join(lines[:15]))
    with pytest.raises(DumpError, match=r"frame 1 \(step 10\), line 43: file ends after 6 of 18"):
        AggregateAnalysis.from_dump(dump).run()


def test_corrupt_number_reports_its_line(tmp_path):
    f = _three_frames()
    lines = f[1].splitlines(keepends=True)
    parts = lines[12].split()
    parts[2] = "1.2.3e-4"  # x of the 4th atom of frame 1
    lines[12] = " ".join(parts) + "\n"
    dump = write(tmp_path / "bad.dump", f[0], "".join(lines), f[2])
    assert scan_dump(dump).error is None  # structure is fine: the reader finds it
    ana = AggregateAnalysis.from_dump(dump)
    with pytest.raises(DumpError) as exc:
        ana.run()
    assert exc.value.frame == 1 and exc.value.step == 10 and exc.value.line == 27 + 13
    assert "column 'x': cannot parse '1.2.3e-4'" in str(exc.value)
    assert len(ana.Q_a) == 1


@pytest.mark.parametrize("col,value,match", [(2, "nan?", "line 13: column 'x': cannot parse"),
                                             (1, "1.5", "i_agg holds non-integer values")])
def test_corrupt_first_frame(tmp_path, col, value, match):
    lines = known_scene().text(0).splitlines(keepends=True)
    parts = lines[12].split()
    parts[col] = value
    lines[12] = " ".join(parts) + "\n"
    dump = write(tmp_path / "bad0.dump", "".join(lines))
    with pytest.raises(DumpError, match=match) as exc:
        AggregateAnalysis.from_dump(dump).run()
    assert exc.value.frame == 0


def test_garbage_between_frames(tmp_path):
    f = _three_frames()
    dump = write(tmp_path / "g.dump", f[0], "garbage\n", f[1])
    with pytest.raises(DumpError, match="line 28: expected 'ITEM: TIMESTEP'"):
        AggregateAnalysis.from_dump(dump).run()


def test_missing_i_agg_column(tmp_path, capsys):
    s = known_scene()
    dump = write(tmp_path / "noagg.dump", s.text(0, cols="id x y z vx vy vz radius ix iy iz"))
    with pytest.raises(DumpError, match="no 'i_agg' column"):
        AggregateAnalysis.from_dump(dump)
    rc = cluster_stats.main([dump, "--csv", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert rc == 1
    (line,) = [ln for ln in err.splitlines() if ln.startswith("ERROR:")]
    assert "no 'i_agg' column" in line and "dump ID all custom N FILE id i_agg x y z" in line


def test_missing_radius_uses_meta_or_fails(tmp_path):
    s = known_scene()
    text = s.text(0, cols="id i_agg x y z ix iy iz")
    with pytest.raises(DumpError, match="no 'radius' column"):
        AggregateAnalysis.from_dump(write(tmp_path / "nor.dump", text))
    (r,) = stats_from_dump(write(tmp_path / "nor2.dump", text, meta=META))
    assert r["n_contact_pairs"] == 17


def test_empty_and_missing_files(tmp_path, capsys):
    empty = write(tmp_path / "empty.dump", "")
    rc = cluster_stats.main([empty, str(tmp_path / "nope.dump")])
    err = capsys.readouterr().err
    assert rc == 1
    assert len([ln for ln in err.splitlines() if ln.startswith("ERROR:")]) == 2
    assert "empty dump" in err and "cannot open" in err


# ---------------------------------------------------------------------------------------------
# CLI outputs
# ---------------------------------------------------------------------------------------------

def test_cli_csv_and_plots(tmp_path, capsys):
    dumps, hists = [], []
    for q_o in (2.0, 4.0):
        s = known_scene()
        frames = [s.text(step) for step in (0, 10, 20)]
        dumps.append(write(tmp_path / f"run_q{q_o:g}.dump", *frames, meta={**META, "Q_o": q_o}))
        h = tmp_path / f"hist_q{q_o:g}.csv"
        # the dump's own run: Q_a = 15/18, Q_b = 8/18 as in its frames, T / step = 0.05
        h.write_text(HISTORY_HEADER + f"0,0.0,{15 / 18!r},{8 / 18!r},1.0,6,0,0,0,0\n"
                     f"20,1.0,{15 / 18!r},{8 / 18!r},0.9,6,3,1,2,0\n")
        hists.append(str(h))
    out = tmp_path / "res.csv"
    png = tmp_path / "res.png"
    rc = cluster_stats.main(dumps + ["--csv", str(out), "--plot", str(png),
                                     "--history", *hists, "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6
    assert list(rows[0]) == list(cluster_stats.FRAME_COLUMNS)
    assert [r["run"] for r in rows] == ["Q_o=2"] * 3 + ["Q_o=4"] * 3
    assert float(rows[0]["Q_b"]) == 8 / 18
    with open(tmp_path / "res_aggregates.csv") as fh:
        aggs = list(csv.DictReader(fh))
    assert len(aggs) == 6 * 3 and {a["size"] for a in aggs} == {"2", "5", "8"}
    for p in ("res.png", "res_sizes.png", "res_largest.png"):
        assert (tmp_path / p).stat().st_size > 10_000


def test_size_bins_hold_whole_sizes():
    # small aggregates: one bin per size; large: log-spaced integer bins covering every size
    assert cluster_stats.size_bins(4).tolist() == [0.5, 1.5, 2.5, 3.5, 4.5]
    edges = cluster_stats.size_bins(458)
    assert edges[0] == 0.5 and edges[-1] > 458 and np.all(np.diff(edges) >= 1)
    assert np.all(edges % 1 == 0.5) and len(edges) < 25
    counts, _ = np.histogram(np.arange(1, 459), bins=edges)
    assert counts.sum() == 458


def test_run_labels():
    metas = [{**META, "Q_h": 0.5}, {**META, "Q_h": 0.25}, None]
    labels, title = cluster_stats.run_labels(["a.dump", "b.dump", "c.dump"], metas)
    assert labels == ["Q_h=0.5", "Q_h=0.25", "c.dump"]
    assert "Q_o=4" in title and "seed=1" in title
    labels, _ = cluster_stats.run_labels(["a.dump"], [META])
    assert labels == ["Q_o=4, Q_h=0.5, seed=1"]


# ---------------------------------------------------------------------------------------------
# Agreement with the engine's own history (needs the engine; filled in by its developer)
# ---------------------------------------------------------------------------------------------

@pytest.mark.lammps
def test_engine_history_agrees_with_dump(tmp_path):
    """Q_a, Q_b from the dump's i_agg equal the engine's live history at the same steps."""
    inp = REPO / "inputs" / "agglom.in"
    if not inp.exists():
        pytest.skip("inputs/agglom.in does not exist yet (engine not written)")
    lmp = shutil.which("lmp")
    if lmp is None:
        pytest.skip("lmp not on PATH")
    # a short run: 100 spheres to T = 2, dumped every 10 steps; AGGLOM_TEST_LMP_ARGS adds or
    # overrides -var settings (see inputs/README.md)
    args = ["-var", "Ns", "100", "-var", "Tmax", "2", "-var", "dump_every", "10",
            "-var", "dump_file", "run.dump", "-var", "history", "history.csv", "-log", "none"]
    args += os.environ.get("AGGLOM_TEST_LMP_ARGS", "").split()
    env = dict(os.environ, OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    if sys.prefix != sys.base_prefix:  # lmp's embedded Python sees the venv through this
        env["VIRTUAL_ENV"] = sys.prefix
    proc = subprocess.run([lmp, "-in", str(inp), *args], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    dump, hist = tmp_path / "run.dump", tmp_path / "history.csv"
    assert dump.is_file() and Path(str(dump) + ".json").is_file() and hist.is_file()
    rows = stats_from_dump(dump)
    h = cluster_stats.read_history(hist)
    by_step = {int(s): k for k, s in enumerate(h["step"])}
    matched = 0
    for r in rows:
        k = by_step.get(r["step"])
        if k is None:
            continue
        matched += 1
        assert r["Q_a"] == pytest.approx(h["Q_a"][k], abs=1e-12)
        assert r["Q_b"] == pytest.approx(h["Q_b"][k], abs=1e-12)
        assert r["n_split_aggregates"] == 0  # bonded spheres touch
    assert matched > 0
