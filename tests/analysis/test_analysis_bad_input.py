"""The analysis's bad-input catalogue (docs/reliability.md, section 3, "Analysis"): every case
exits with its status and exactly one ERROR line, word for word the catalogue's, and leaves
the outputs of an earlier good run (CSVs and PNGs) byte for byte as they were; no temporary
file stays behind."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import HISTORY_HEADER, META, ROOT as REPO, known_scene, load_script, write

CLI = REPO / "analysis" / "cluster_stats.py"
OUT = ["--csv", "res.csv", "--plot", "res.png", "--no-progress"]
OUTPUTS = ("res.csv", "res_aggregates.csv", "res.png", "res_sizes.png", "res_largest.png")
QA, QB = 15 / 18, 8 / 18  # known_scene's Q_a, Q_b in every frame

cluster_stats = load_script("cluster_stats", "cluster_stats_cli")

# id: (arguments, exit status, the ERROR line)
CASES = {
    "stride_negative": (["run.dump", "--stride", "-1"], 2,
                        "ERROR: --stride -1 is invalid: it must be an integer >= 1 (analyse every "
                        "K-th frame); give e.g. --stride 1"),
    "stride_not_integer": (["run.dump", "--stride", "1.5"], 2,
                           "ERROR: --stride '1.5' is not an integer; give e.g. --stride 1"),
    "contact_tol_negative": (["run.dump", "--contact-tol", "-5"], 2,
                             "ERROR: --contact-tol -5 is invalid: it must be in [0, 1) (relative "
                             "contact tolerance for the dump's rounding); give e.g. "
                             "--contact-tol 1e-3"),
    "contact_tol_not_number": (["run.dump", "--contact-tol", "tight"], 2,
                               "ERROR: --contact-tol 'tight' is not a number; give e.g. "
                               "--contact-tol 1e-3"),
    "fractal_min_size_negative": (["run.dump", "--fractal-min-size", "-3"], 2,
                                  "ERROR: --fractal-min-size -3 is invalid: it must be an "
                                  "integer >= 2 (spheres of the smallest aggregate in the fractal "
                                  "fits; a free sphere has no dimension); give e.g. "
                                  "--fractal-min-size 10"),
    "agg_min_size_zero": (["run.dump", "--agg-min-size", "0"], 2,
                          "ERROR: --agg-min-size 0 is invalid: it must be an integer >= 1 (spheres "
                          "of the smallest aggregate in the per-aggregate CSV); give e.g. "
                          "--agg-min-size 2"),
    "time_per_step_negative": (["run.dump", "--time-per-step", "-1"], 2,
                               "ERROR: --time-per-step -1 is invalid: it must be finite and > 0 "
                               "(T per timestep, dt V_o / d_o); give e.g. --time-per-step 0.0106"),
    "radius_infinite": (["run.dump", "--radius", "inf"], 2,
                        "ERROR: --radius inf is invalid: it must be finite and > 0 (sphere "
                        "radius, m); give e.g. --radius 7.26e-5"),
    "time_per_step_against_json": (["run.dump", "--time-per-step", "0.5"], 2,
                                   "ERROR: --time-per-step 0.5 disagrees with run.dump.json, which "
                                   "gives T per step dt V_o / d_o = 0.05: T comes from that file "
                                   "when it exists; drop --time-per-step (it is for dumps without "
                                   "their .json)"),
    "history_other_scene": (["run.dump", "--history", "other/history.csv"], 2,
                            "ERROR: --history other/history.csv is not the run of run.dump: Q_o is "
                            "6.0 in other/summary.json and 4.0 in run.dump.json; give the history "
                            "written by the same run as the dump (or drop --history)"),
    "history_other_time_step": (["run.dump", "--history", "h_dt.csv"], 2,
                                "ERROR: --history h_dt.csv is not the run of run.dump: T per step "
                                "(T / step) is 0.1 in h_dt.csv and 0.05 (dt V_o / d_o) in "
                                "run.dump.json; give the history written by the same run as the "
                                "dump (or drop --history)"),
    "history_other_results": (["run.dump", "--history", "h_qa.csv"], 2,
                              "ERROR: --history h_qa.csv is not the run of run.dump: at step 10 "
                              "Q_a is 0.5 in the history and 0.833333 in the dump; give the "
                              "history written by the same run as the dump (or drop --history)"),
    "history_unpaired_other_scene": (["run.dump", "run.dump", "--history", "other/history.csv"],
                                     2, "ERROR: --history other/history.csv is not the run of any "
                                     "DUMP given: Q_o is 6.0 in other/summary.json and 4.0 in "
                                     "run.dump.json; give the history written by the same run as "
                                     "the dump (or drop --history)"),
    "history_missing": (["run.dump", "--history", "nope.csv"], 2,
                        "ERROR: --history nope.csv cannot be read: No such file or directory; "
                        "give the run's history.csv"),
    "history_not_a_history": (["run.dump", "--history", "run.dump"], 2,
                              "ERROR: --history run.dump is not an engine history: it has no rows "
                              "with the numeric columns step, T, Q_a, Q_b; give the history.csv "
                              "of a run (-var history)"),
    "dump_empty": (["empty.dump"], 1, "ERROR: empty.dump, line 1: empty dump (no frame)"),
    "one_of_two_dumps_empty": (["run.dump", "empty.dump"], 1,
                               "ERROR: empty.dump, line 1: empty dump (no frame)"),
    "json_not_json": (["badjson.dump"], 1,
                      "ERROR: badjson.dump: badjson.dump.json cannot be read as JSON (Expecting "
                      "property name enclosed in double quotes: line 1 column 2 (char 1)); delete "
                      "it (T is then NaN unless --time-per-step is given) or restore the run's "
                      "own"),
    "unwrap_images_without_flags": (["noimg.dump", "--unwrap", "images"], 1,
                                    "ERROR: noimg.dump: unwrapping by images needs ix iy iz (or "
                                    "xu yu zu) columns; add them to the dump, or unwrap by "
                                    "contacts (cluster_stats.py --unwrap contacts; "
                                    "unwrap='contacts' in Python)"),
    "json_of_another_run": (["stale.dump"], 1,
                            "ERROR: stale.dump: stale.dump.json is from another run: N_s is 1000 "
                            "there and the dump has 18 atoms; delete it or restore the dump's own"),
}


def _history(path, rows):
    Path(path).parent.mkdir(exist_ok=True)
    Path(path).write_text(HISTORY_HEADER + "".join(
        f"{s},{T!r},{qa!r},{qb!r},1.0,6,0,0,0,0\n" for s, T, qa, qb in rows))


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """A folder with a good dump (run.dump, its .json, its history.csv), the bad inputs of the
    cases, and the outputs of an earlier good run."""
    d = tmp_path_factory.mktemp("analysis_inputs")
    s = known_scene()
    frames = [s.text(step) for step in (0, 10, 20)]
    write(d / "run.dump", *frames, meta=META)  # T per step dt V_o / d_o = 0.05
    write(d / "nometa.dump", *frames)
    write(d / "empty.dump", "")
    write(d / "badjson.dump", *frames)
    (d / "badjson.dump.json").write_text("{oops")
    write(d / "stale.dump", *frames, meta={**META, "N_s": 1000})
    write(d / "noimg.dump", *[s.text(step, cols="id i_agg x y z vx vy vz radius")
                              for step in (0, 10)], meta=META)
    good = [(0, 0.0, QA, QB), (10, 0.5, QA, QB), (20, 1.0, QA, QB)]
    _history(d / "history.csv", good)
    _history(d / "other" / "history.csv", good)
    (d / "other" / "summary.json").write_text(json.dumps(
        {"T": 1.0, "Q_a": QA, "Q_b": QB, "impacts": 0, "scene": {**META, "Q_o": 6.0}}))
    _history(d / "h_dt.csv", [(0, 0.0, QA, QB), (10, 1.0, QA, QB)])
    _history(d / "h_qa.csv", [(0, 0.0, QA, QB), (10, 0.5, 0.5, QB)])
    out = [str(d / a) if a.startswith("res.") else a for a in OUT]
    assert cluster_stats.main([str(d / "run.dump"), "--history", str(d / "history.csv")]
                              + out) == 0
    return d


@pytest.fixture
def folder(template, tmp_path, monkeypatch):
    """A fresh copy of the template folder, as the working directory."""
    d = tmp_path / "work"
    shutil.copytree(template, d)
    monkeypatch.chdir(d)
    return d


def _cli(args, capsys):
    try:
        rc = cluster_stats.main(args)
    except SystemExit as exc:  # argparse's exit
        rc = exc.code
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("case", list(CASES))
def test_bad_analysis_input_one_error_line_and_earlier_outputs_kept(case, folder, capsys):
    args, status, message = CASES[case]
    capsys.readouterr()
    before = {p: (folder / p).read_bytes() for p in OUTPUTS}
    rc, err = _cli(args + OUT, capsys)
    assert rc == status, err
    assert [ln for ln in err.splitlines() if ln.startswith("ERROR")] == [message]
    assert "Traceback" not in err
    assert {p: (folder / p).read_bytes() for p in OUTPUTS} == before
    assert not [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_catalogue_lists_every_case_with_its_message():
    doc = (REPO / "docs" / "reliability.md").read_text()
    for case, (args, status, message) in CASES.items():
        assert f"| {case} | `{' '.join(args)}` | {status} | `{message}` |" in doc, case


def test_bad_usage_from_the_command_line(folder):
    """The same through the script: one line on stderr, status 2, nothing on stdout."""
    proc = subprocess.run([sys.executable, str(CLI), "run.dump", "--stride", "-1"] + OUT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [CASES["stride_negative"][2]]


def test_time_per_step_is_for_dumps_without_json(folder, capsys):
    from lammps_agglom.analysis import stats_from_dump
    rows = stats_from_dump("nometa.dump", time_per_step=0.5)
    assert [r["T"] for r in rows] == [0.0, 5.0, 10.0]
    # agreeing with the .json is accepted; T from the .json, step dt V_o / d_o
    want = [s * 1e-6 * 20.0 / 4e-4 for s in (0, 10, 20)]
    assert [r["T"] for r in stats_from_dump("run.dump", time_per_step=0.05)] == want
    with pytest.raises(ValueError, match="time_per_step 0.5 disagrees with run.dump.json"):
        stats_from_dump("run.dump", time_per_step=0.5)
    rc, err = _cli(["nometa.dump", "run.dump", "--time-per-step", "0.05", "--csv", "t.csv"],
                   capsys)
    assert rc == 0, err


def test_library_checks_the_same_ranges(folder):
    from lammps_agglom.analysis import AggregateAnalysis
    with pytest.raises(ValueError, match=r"contact_tol=-5 is invalid: it must be in \[0, 1\)"):
        AggregateAnalysis.from_dump("run.dump", contact_tol=-5)
    ana = AggregateAnalysis.from_dump("run.dump")
    with pytest.raises(ValueError, match="stride=-1 is invalid: it must be an integer >= 1"):
        ana.run(step=-1)


def test_unchecked_history_is_warned_about(folder, capsys):
    rc, err = _cli(["nometa.dump", "--history", "history.csv", "--no-progress"], capsys)
    assert rc == 0
    assert "warning: --history history.csv is not checked to be of the dumps' run" in err


def test_outputs_replace_earlier_ones_only_on_success(folder, capsys):
    before = (folder / "res.csv").read_text()
    rc, _ = _cli(["run.dump", "--stride", "2"] + OUT, capsys)  # a good run with other results
    assert rc == 0
    after = (folder / "res.csv").read_text()
    assert after != before and len(after.splitlines()) == 1 + 2  # frames 0 and 2
    assert not [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]
