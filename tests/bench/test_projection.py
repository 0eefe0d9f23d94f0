"""bench/projection.py: the islands of a run's steps against a partition of the box. One
subdomain has no island that crosses and sends nothing; eight have some that cross, fewer than
all, and every figure is counted. No time is asserted."""
import json
import subprocess
import sys

import pytest

from helpers import ROOT
from lammps_agglom import launch


@pytest.mark.lammps
def test_projection_counts_islands_against_subdomains(tmp_path):
    out = tmp_path / "p.json"
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "projection.py"), "--size",
                           "3000", "--steps", "60", "--every", "10", "--window", "60",
                           "--grids", "1", "2", "--json", str(out)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600, env=launch.env())
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rows = {r["grid"]: r for r in json.loads(out.read_text())["rows"]}
    one, eight = rows[1], rows[2]
    assert one["crossing_islands"] == 0 and one["bytes_max"] == 0
    assert 0 < eight["crossing_islands"] < 1 and 0 < eight["crossing_pairs"] < 1
    assert 0 < eight["bytes_mean"] <= eight["bytes_max"]
    assert one["largest_held"] == eight["largest_held"] >= 2
