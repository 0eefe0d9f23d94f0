"""lammps-agglom render (analysis/render.py): pictures of the aggregates (OVITO, Tachyon renderer, Pillow for GIFs).

The colour logic is tested on its own; the pictures are rendered from a short aggregating run
(Q_h = 6 forms aggregates of tens of spheres by T = 2) and checked by their pixels: the image
size, the colours of the three largest aggregates, light grey for free spheres, the GIF's
frame count. Missing OVITO or Vulkan must give one ERROR line and exit status 2.
"""
import colorsys
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import ROOT, run_lmp

from lammps_agglom.analysis import render

RENDER = ROOT / "analysis" / "render.py"

HAVE_OVITO = importlib.util.find_spec("ovito") is not None
needs_ovito = pytest.mark.skipif(not HAVE_OVITO, reason="ovito not installed: run scripts/setup.sh")


# ---------------------------------------------------------------------------------------------
# Colours (no OVITO needed)
# ---------------------------------------------------------------------------------------------

def test_palette_is_distinct_and_not_grey():
    pal = render.palette(40)
    assert pal.shape == (40, 3)
    assert len({tuple(np.round(c, 3)) for c in pal}) == 40
    sat = np.array([colorsys.rgb_to_hsv(*c)[1] for c in pal])
    assert sat.min() > 0.4  # grey is kept for free spheres and the other aggregates


def test_slots_rank_by_size_then_id_and_follow_aggregates():
    # aggregate 5: 4 spheres, 1: 3, 9: 3, 7: 2, free spheres 2, 3, 4
    agg = [1, 1, 1, 2, 3, 4, 5, 5, 5, 5, 9, 9, 9, 7, 7]
    slots, ranked = render.assign_slots(agg, top=3)
    assert ranked == [(5, 4), (1, 3), (9, 3)]
    assert slots == {5: 0, 1: 1, 9: 2}
    # next frame: 1 grew, 9 fell out, 7 is new: 1 and 5 keep their colours, 7 takes 9's
    agg2 = [1, 1, 1, 1, 1, 2, 5, 5, 5, 5, 9, 9, 3, 7, 7] + [7]
    slots2, ranked2 = render.assign_slots(agg2, top=3, previous=slots)
    assert [a for a, _ in ranked2] == [1, 5, 7]
    assert slots2 == {1: 1, 5: 0, 7: 2}
    rgb, free = render.sphere_colours(agg2, slots2, top=3)
    pal = render.palette(3)
    assert np.allclose(rgb[0], pal[1]) and np.allclose(rgb[6], pal[0])
    assert np.allclose(rgb[13], pal[2])
    assert np.allclose(rgb[10], render.OTHER_RGB)  # 9: an aggregate, not among the top 3
    assert free.tolist() == [False] * 5 + [True] + [False] * 6 + [True] + [False] * 3
    assert np.allclose(rgb[free], render.FREE_RGB)


def test_unwrap_makes_aggregates_whole_with_their_centre_in_the_box():
    L = np.array([1.0, 2.0, 1.0])
    # aggregate 1 crosses the x face: one sphere dumped at 0.9 with ix = -1, one at 0.15;
    # aggregate 4 sits in the next image (both ix = 1); sphere 3 is free with iz = 2
    pos = np.array([[0.9, 0.5, 0.5], [0.15, 0.5, 0.5], [0.5, 1.0, 0.5], [0.3, 1.0, 0.2],
                    [0.4, 1.0, 0.2]])
    img = np.array([[-1, 0, 0], [0, 0, 0], [0, 0, 2], [1, 0, 0], [1, 0, 0]])
    out = render.unwrap_aggregates(pos, img, [1, 1, 3, 4, 4], (0.0, 0.0, 0.0), L)
    assert np.allclose(out[0], [-0.1, 0.5, 0.5]) and np.allclose(out[1], pos[1])
    assert np.allclose(out[2:], pos[2:])


def test_top_zero_colours_nothing():
    slots, ranked = render.assign_slots([1, 1, 2], top=0)
    assert slots == {} and ranked == []


# ---------------------------------------------------------------------------------------------
# One-line refusals
# ---------------------------------------------------------------------------------------------

def _run(args, env=None, pre="pass"):
    """render.py in a subprocess; ``pre`` is Python run before it (to simulate a machine)."""
    code = (f"import runpy, sys; {pre}; sys.argv = ['render.py'] + {list(map(str, args))!r}; "
            f"sys.exit(runpy.run_path({str(RENDER)!r}, run_name='__main__'))")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(os.environ, **(env or {})), timeout=300)


def _one_error_line(proc):
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ERROR: "), proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    return lines[0]


@pytest.fixture(scope="module")
def aggregating_dump(tmp_path_factory):
    """A short aggregating run: 1000 spheres, Q_h = 6, T = 2, 5 frames (steps 0..189)."""
    d = tmp_path_factory.mktemp("render")
    _, summary = run_lmp(d, "agglom.in", {"Qh": 6, "Tmax": 2, "dump_every": 50})
    assert summary["Q_b"] >= 0.03  # aggregates of tens of spheres, or the pictures test little
    return d / "dump.agglom"


@pytest.mark.lammps
def test_missing_ovito_is_one_line_exit_2(aggregating_dump, tmp_path):
    # sys.modules[name] = None makes `import ovito` raise ImportError, as on a machine without it
    proc = _run([aggregating_dump, "-o", tmp_path / "a.png"], pre="sys.modules['ovito'] = None")
    assert proc.returncode == 2
    line = _one_error_line(proc)
    assert "ovito" in line and "pip install" in line and "scripts/setup.sh" in line
    assert not (tmp_path / "a.png").exists()


@needs_ovito
@pytest.mark.lammps
def test_missing_vulkan_driver_is_one_line_exit_2(aggregating_dump, tmp_path):
    # The loader reads only the drivers VK_ICD_FILENAMES names: none, as without mesa-vulkan-drivers
    proc = _run([aggregating_dump, "-o", tmp_path / "a.png", "--size", 64, 64],
                env={"VK_ICD_FILENAMES": str(tmp_path / "none.json")})
    assert proc.returncode == 2
    line = _one_error_line(proc)
    assert "Vulkan" in line and "libvulkan1 mesa-vulkan-drivers" in line


@pytest.mark.parametrize("args, words", [
    (["-o", "x.jpg"], ".png"),
    (["--all", "-o", "x.png"], ".gif"),
    (["--frame", "0", "-o", "x.gif"], ".png"),
    (["--frame", "7", "-o", "x.png"], "valid 0..4"),
    (["--top", "-1", "-o", "x.png"], ">= 0"),
])
@pytest.mark.lammps
def test_bad_usage_is_one_line_exit_2(aggregating_dump, tmp_path, args, words):
    proc = _run([aggregating_dump] + [tmp_path / a if a.startswith("x.") else a for a in args])
    assert proc.returncode == 2
    assert words in _one_error_line(proc)


@pytest.mark.lammps
def test_paths_are_checked_before_any_frame_is_rendered(aggregating_dump, tmp_path):
    """An output in a missing folder is refused at once (it was a PIL traceback after every
    frame had been rendered), and a folder given as the dump is called a folder."""
    proc = _run([aggregating_dump, "--all", "-o", "/nonexistent/dir/x.gif"])
    assert proc.returncode == 2
    assert _one_error_line(proc) == ("ERROR: -o /nonexistent/dir/x.gif: its folder "
                                     "/nonexistent/dir does not exist; create it or give -o in "
                                     "an existing folder")
    proc = _run([tmp_path, "-o", tmp_path / "x.png"])
    assert proc.returncode == 1
    assert _one_error_line(proc) == (f"ERROR: {tmp_path} is a folder, not a dump file; give "
                                     f"the dump itself, e.g. {tmp_path / 'dump.agglom'}")


# ---------------------------------------------------------------------------------------------
# Pictures
# ---------------------------------------------------------------------------------------------

def _hsv(img):
    a = np.asarray(img.convert("RGB"), dtype=float).reshape(-1, 3) / 255.0
    mx, mn = a.max(1), a.min(1)
    sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-9), 0.0)
    hue = np.array([colorsys.rgb_to_hsv(*p)[0] for p in a[sat > 0.35]])
    return a, mx, sat, hue


def _pixels_of_hue(hue, rgb):
    h = colorsys.rgb_to_hsv(*rgb)[0]
    d = np.abs(hue - h)
    return int(np.sum(np.minimum(d, 1 - d) < 0.025))


@needs_ovito
@pytest.mark.lammps
def test_png_shows_the_largest_aggregates_and_grey_free_spheres(aggregating_dump, tmp_path):
    from PIL import Image

    out = tmp_path / "agg.png"
    proc = _run([aggregating_dump, "-o", out, "--size", 240, 200, "--top", 3])
    assert proc.returncode == 0, proc.stderr
    with Image.open(out) as img:
        assert img.size == (240, 200) and img.format == "PNG"
        a, value, sat, hue = _hsv(img)
    n = value.size
    for rgb in render.palette(3):  # blue, orange, green: the three largest, by rank
        assert _pixels_of_hue(hue, rgb) > 0.002 * n
    grey = (sat < 0.06) & (value > 0.55) & (value < 0.97)  # light grey, not white background
    assert grey.sum() > 0.02 * n
    assert (value > 0.99).sum() > 0.1 * n  # white background around the box


@needs_ovito
@pytest.mark.lammps
def test_gif_has_one_frame_per_dump_frame(aggregating_dump, tmp_path):
    from PIL import Image

    out = tmp_path / "agg.gif"
    proc = _run([aggregating_dump, "--all", "-o", out, "--size", 96, 80, "--top", 3,
                 "--no-label", "--unwrap"])
    assert proc.returncode == 0, proc.stderr
    with Image.open(out) as img:
        assert img.format == "GIF" and img.size == (96, 80)
        assert img.n_frames == 5
        img.seek(0)  # step 0: every sphere is free, nothing is coloured
        first_sat = _hsv(img)[2]
        img.seek(4)  # step 189: aggregates
        last_sat = _hsv(img)[2]
    assert (first_sat > 0.35).sum() == 0
    assert (last_sat > 0.35).sum() > 0.01 * last_sat.size
