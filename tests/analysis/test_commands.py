"""`lammps-agglom stats` and `lammps-agglom render` give what the scripts analysis/cluster_stats.py
and analysis/render.py give: the same files, byte for byte, the same output and exit status;
and `lammps-agglom --help` lists the three subcommands."""
import importlib.util
import subprocess
import sys

import pytest

from helpers import HISTORY_HEADER, META, ROOT, known_scene, write

HAVE_OVITO = importlib.util.find_spec("ovito") is not None


def _both(tmp_path, script, command, args):
    """Run the script and the subcommand with `args` (OUT/ standing for each one's folder);
    returns {folder: (status, stdout, stderr, {file name: bytes})}."""
    out = {}
    for name, cmd in (("script", [sys.executable, ROOT / "analysis" / script]),
                      ("command", [sys.executable, "-m", "lammps_agglom.cli", command])):
        d = tmp_path / name
        d.mkdir()
        argv = [str(a).replace("OUT/", f"{d}/") for a in args]
        proc = subprocess.run([str(c) for c in cmd] + argv, cwd=tmp_path, capture_output=True,
                              text=True, timeout=300)
        files = {p.name: p.read_bytes() for p in sorted(d.iterdir())}
        out[name] = (proc.returncode, proc.stdout.replace(str(d), "OUT"),
                     proc.stderr.replace(str(d), "OUT"), files)
    return out


def _synthetic_run(tmp_path):
    s = known_scene()
    dump = write(tmp_path / "run.dump", *[s.text(step) for step in (0, 10, 20)], meta=META)
    hist = tmp_path / "history.csv"
    hist.write_text(HISTORY_HEADER + f"0,0.0,{15 / 18!r},{8 / 18!r},1.0,6,0,0,0,0\n"
                    f"20,1.0,{15 / 18!r},{8 / 18!r},0.9,6,3,1,2,0\n")
    return dump, hist


def test_stats_gives_the_scripts_files(tmp_path):
    dump, hist = _synthetic_run(tmp_path)
    out = _both(tmp_path, "cluster_stats.py", "stats",
                [dump, "--csv", "OUT/s.csv", "--plot", "OUT/s.png", "--history", hist,
                 "--no-progress"])
    assert out["script"][0] == 0, out["script"][2]
    assert set(out["script"][3]) == {"s.csv", "s_aggregates.csv", "s.png", "s_sizes.png",
                                     "s_largest.png"}
    assert out["command"] == out["script"]


def test_stats_refuses_bad_usage_as_the_script_does(tmp_path):
    dump, _ = _synthetic_run(tmp_path)
    out = _both(tmp_path, "cluster_stats.py", "stats", [dump, "--stride", "0", "--csv", "OUT/s.csv"])
    (status, stdout, stderr, files), again = out["script"], out["command"]
    assert status == 2 and stderr.startswith("ERROR: --stride 0 is invalid") and not files
    assert again == out["script"]


@pytest.mark.skipif(not HAVE_OVITO, reason="ovito not installed: run scripts/setup.sh")
def test_render_gives_the_scripts_picture(tmp_path):
    dump, _ = _synthetic_run(tmp_path)
    out = _both(tmp_path, "render.py", "render", [dump, "-o", "OUT/r.png", "--size", 64, 48,
                                                  "--top", 2])
    assert out["script"][0] == 0, out["script"][2]
    assert list(out["script"][3]) == ["r.png"]
    assert out["command"] == out["script"]


def test_help_lists_the_three_subcommands():
    proc = subprocess.run([sys.executable, "-m", "lammps_agglom.cli", "--help"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0
    assert "{run,stats,render}" in proc.stdout
    for name in ("run", "stats", "render"):
        assert f"\n    {name} " in proc.stdout, name
