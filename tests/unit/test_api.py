"""The Python API without a run: options checked before LAMMPS starts, the public names and
the version, and what importing the package loads (no numba, no LAMMPS, the excepthook left
alone). Runs: tests/lammps/test_simulation.py."""
import subprocess
import sys

import pytest


def test_options_are_checked_before_lammps_starts():
    from lammps_agglom import OptionError, Simulation
    with pytest.raises(OptionError, match=r"^-var Qoo is unknown.*did you mean -var Qo\?"):
        Simulation(Qoo=9)
    with pytest.raises(OptionError, match=r"^-var Ns 1 is invalid: it must be an integer >= 2"):
        Simulation(Ns=1)
    assert Simulation(Qo=5, Ns=400).cmdargs()[-2:] == ["b", "0.0"]
    # the callback is checked at once too (it was accepted until run())
    with pytest.raises(OptionError, match=r"^callback 'foo' is invalid: it must be auto, "
                                          r"python or external"):
        Simulation(callback="foo")
    assert "-screen" not in Simulation().cmdargs()
    assert Simulation(screen=False).cmdargs()[:6] == ["-log", "log.lammps", "-var", "agglom_api",
                                                      "1", "-screen"]


def test_importing_the_package_leaves_the_excepthook_alone():
    proc = subprocess.run([sys.executable, "-c", "import sys, lammps_agglom, lammps_agglom.lammps;"
                           " print(sys.excepthook is sys.__excepthook__)"],
                          capture_output=True, text=True, timeout=120)
    assert proc.stdout.strip() == "True", proc.stderr


def test_public_api_is_named():
    import lammps_agglom
    assert set(lammps_agglom.__all__) == {"Simulation", "SimulationError", "SimulationInterrupted",
                                          "RunOptions", "OptionError"}
    assert issubclass(lammps_agglom.SimulationInterrupted, KeyboardInterrupt)


def test_version_is_the_packages(capsys):
    import lammps_agglom
    from lammps_agglom import cli
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"lammps-agglom {lammps_agglom.__version__}\n"
    assert lammps_agglom.__version__.count(".") == 2


def test_importing_loads_neither_numba_nor_lammps():
    modules = ("lammps_agglom", "lammps_agglom.analysis", "lammps_agglom.analysis.cluster_stats",
               "lammps_agglom.analysis.render", "lammps_agglom.cli")
    code = (f"import sys, {', '.join(modules)}; "
            "print(sorted(m for m in ('numba', 'lammps', 'mpi4py') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.stdout.strip() == "[]", (modules, proc.stdout + proc.stderr)


def test_the_production_path_does_not_import_the_reference_physics():
    code = ("import sys, lammps_agglom.lammps, lammps_agglom.scene, lammps_agglom.cli; "
            "print([m for m in ('lammps_agglom.impact', 'lammps_agglom.aggregates') "
            "if m in sys.modules])")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert proc.stdout.strip() == "[]", proc.stdout + proc.stderr


def test_run_help_lists_every_var_with_its_default_and_range(capsys):
    from lammps_agglom import cli
    from lammps_agglom.options import _fmt_default, specs
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name, spec in specs().items():
        assert f"-var {name} (default {_fmt_default(spec.default)}" in text, name
        assert spec.must() in text and " ".join(spec.doc.split()) in text, name
