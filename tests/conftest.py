"""Options, marker skips and fixtures for every test; the shared helpers are in helpers.py."""
import pytest

from helpers import HAVE_LMP, HAVE_MPI, run_lmp


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", help="also run tests marked slow")
    parser.addoption("--run-pip", action="store_true",
                     help="also run tests marked pip: non-editable installs (scripts/test-pip.sh)")


def pytest_collection_modifyitems(config, items):
    skip_slow = pytest.mark.skip(reason="slow: run with --run-slow")
    skip_pip = pytest.mark.skip(reason="pip: run by scripts/test-pip.sh (--run-pip)")
    skip_lmp = pytest.mark.skip(reason="lmp not found: run scripts/setup.sh")
    skip_mpi = pytest.mark.skip(reason="mpirun not found")
    for item in items:
        if "slow" in item.keywords and not config.getoption("--run-slow"):
            item.add_marker(skip_slow)
        if "pip" in item.keywords and not config.getoption("--run-pip"):
            item.add_marker(skip_pip)
        if "lammps" in item.keywords and not HAVE_LMP:
            item.add_marker(skip_lmp)
        if "mpi" in item.keywords and not HAVE_MPI:
            item.add_marker(skip_mpi)


@pytest.fixture
def lmp_run(tmp_path):
    def _run(input_name="agglom.in", variables=None, np=1, **kw):
        return run_lmp(tmp_path, input_name, variables, np, **kw)
    _run.dir = tmp_path
    return _run
