"""Checks of a run made in agglom_setup, before the box exists and before any file is opened:
the -var names given on the command line, the output paths, the memory the scene needs and
what a resume asks for. Each returns None or the one-line message (the -var, the value, the
limit and the fix); commands.setup gathers them over the ranks, so that every rank stops
together. Both backends call them through commands.setup.
"""
from __future__ import annotations

import os
import re

from ..formats import RESTART_FILE
from ..options import specs, unknown_message

# -vars of the layer itself: Simulation's marker and the bench inputs' root folder
LAYER_VARS = ("agglom_api", "agglom_own_vars", "agglom_root")

# Memory of one sphere, bytes, in every rank's process: the engine's replicated tables
# (engine/state.py: rigid state 24 doubles, per-atom tables, member lists, bonds of
# max_bonds slots), LAMMPS's per-atom storage (x, v, omega, radius, rmass, image, the three
# fix property/atom arrays, neighbor bins and list), the packing's grid and the candidate
# and contact work arrays. Measured with /usr/bin/time's maximum resident size of
# `lmp -in inputs/agglom.in -var steps 2` (serial, max_bonds 12, 2026-12-16): 407.7 MB at
# Ns 20000 and 483.4 MB at Ns 120000, i.e. 757 bytes a sphere over 392 MB (Python, numba,
# LAMMPS). The constants round that up: 600 + 16 * max_bonds bytes a sphere over 400 MB.
SPHERE_BYTES = 600
BOND_BYTES = 16
BASE_BYTES = 400e6


def command_line_vars(argv=None):
    """(names given with -var / -v, the -in file or None) of this process's command line
    (/proc/self/cmdline: LAMMPS embeds Python, whose sys.argv is not lmp's)."""
    if argv is None:
        try:
            with open("/proc/self/cmdline", "rb") as fh:
                argv = [a.decode(errors="replace") for a in fh.read().split(b"\0") if a]
        except OSError:
            return [], None
    names, infile = [], None
    for i, a in enumerate(argv[:-1]):
        if a in ("-var", "-v"):
            names.append(argv[i + 1])
        elif a in ("-in", "-i"):
            infile = argv[i + 1]
    return names, infile


def input_own_names(path):
    """Variable names an input file defines or uses itself (`variable NAME ...`, `${NAME}`,
    `v_NAME`) and the names listed in its `variable agglom_own_vars string "..."` line."""
    try:
        with open(path) as fh:
            text = fh.read()
    except (OSError, TypeError, UnicodeDecodeError):
        return set()
    own = set(re.findall(r"^\s*variable\s+(\S+)", text, re.M))
    own |= set(re.findall(r"\$\{(\w+)\}", text)) | set(re.findall(r"\bv_(\w+)", text))
    for listed in re.findall(r"^\s*variable\s+agglom_own_vars\s+string\s+\"([^\"]*)\"", text,
                             re.M):
        own |= set(listed.split())
    return own


def unknown_vars(argv=None, own_vars_text=None):
    """An unknown -var of the command line: neither an option (inputs/README.md), nor a
    variable that the -in file defines or uses itself, nor listed in agglom_own_vars."""
    names, infile = command_line_vars(argv)
    known = set(specs()) | set(LAYER_VARS)
    own = input_own_names(infile) if infile else set()
    if own_vars_text:
        own |= set(own_vars_text.split())
    for name in names:
        if name not in known and name not in own:
            return unknown_message(name) + (" (an input that takes -vars of its own names "
                                            "them in variable agglom_own_vars: "
                                            "inputs/README.md)")
    return None


def output_paths(opts):
    """[(-var name, path)] of every file the run will write, relative to the cwd."""
    out = [("history", opts.history), ("summary", opts.summary)]
    if opts.dump_every:
        out += [("dump_file", opts.dump_file), ("dump_file", opts.dump_file + ".json")]
    if opts.restart_every:
        out.append(("restart_every", f"{RESTART_FILE}.<step>"))
    return out


def _writable(path, probe_tag):
    """None if `path` can be written without changing anything now, else the reason. An
    existing file is opened for appending (nothing written); for a new one a probe file is
    created beside it and removed (a per-rank name: ranks may share the folder)."""
    if os.path.isdir(path):
        return "it is a folder"
    if os.path.exists(path):
        try:
            with open(path, "a"):
                pass
        except OSError as exc:
            return exc.strerror or str(exc)
        return None
    folder = os.path.dirname(path) or "."
    if not os.path.isdir(folder):
        return f"its folder {folder} does not exist"
    probe = os.path.join(folder, f".agglom-probe-{probe_tag}")
    try:
        with open(probe, "w"):
            pass
        os.remove(probe)
    except OSError as exc:
        return f"its folder {folder} is not writable ({exc.strerror or exc})"
    return None


def unwritable_output(opts, rank=0):
    tag = f"{os.getpid()}-{rank}"
    for name, path in output_paths(opts):
        if name == "restart_every":
            why = _writable(os.path.join(".", f".{RESTART_FILE}"), tag)
            if why:
                return (f"-var restart_every {opts.restart_every}: restart files "
                        f"{RESTART_FILE}.<step> go to the current folder {os.getcwd()}, and "
                        f"{why.replace('its folder . ', 'it ')}; run in a writable folder or "
                        "give -var restart_every 0")
            continue
        why = _writable(path, tag)
        if why:
            value = getattr(opts, name)
            example = os.path.basename(value) or value
            if os.path.isdir(value):
                example = os.path.join(value, os.path.basename(specs()[name].default))
            return (f"-var {name} {value} cannot be written: {path}: {why}; give a file in a "
                    f"writable folder (e.g. -var {name} {example})")
    return None


def mem_available():
    """MemAvailable of /proc/meminfo in bytes, or None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def memory_needed(n, max_bonds, ranks_here=1):
    """Estimated bytes for n spheres on one node holding ranks_here ranks (each rank holds
    the replicated tables)."""
    return ranks_here * (BASE_BYTES + n * (SPHERE_BYTES + BOND_BYTES * max_bonds))


def too_much_memory(opts, n, ranks_here=1, available=None):
    """The message when n spheres need more memory than this machine has available."""
    available = mem_available() if available is None else available
    need = memory_needed(n, opts.max_bonds, ranks_here)
    if available is None or need <= available:
        return None
    name, value = ("N", opts.N) if opts.scene == "chain" else ("Ns", opts.Ns)
    per = (SPHERE_BYTES + BOND_BYTES * opts.max_bonds) / 1e3
    fit = max(2, int((available / ranks_here - BASE_BYTES) /
                     (SPHERE_BYTES + BOND_BYTES * opts.max_bonds)))
    return (f"-var {name} {value} needs about {need / 1e9:.3g} GB of memory ({n} spheres x "
            f"{per:.3g} kB x {ranks_here} rank(s) on this node, plus {BASE_BYTES / 1e6:.0f} MB "
            f"a rank) and this machine has {available / 1e9:.3g} GB available (MemAvailable); "
            f"give at most about {fit} spheres here, or run on a machine with more memory")


def resume_past_limit(opts, side, nsteps):
    """A resume whose restart is already at or past this run's last step runs nothing."""
    step = side["step"]
    if step < nsteps:
        return None
    return (f"-var resume {opts.resume} is at step {step}, already at or past this run's limit "
            f"of {nsteps} steps (-var Tmax {opts.Tmax:g}, -var steps {opts.steps}): nothing "
            "would run and the summary and history would be overwritten; give a larger -var "
            "Tmax or -var steps to continue it")


def resume_dump_every(opts, side):
    """A resume continues its run's dump, one series with one period (DUMP.json records
    it): a different dump_every is refused."""
    there = side.get("dump_every", 0)
    if there == opts.dump_every or not there or not opts.dump_every or \
            not os.path.exists(opts.dump_file):
        return None
    return (f"-var resume {opts.resume} continues a dump written every {there} steps, and "
            f"-var dump_every is {opts.dump_every}: give -var dump_every {there}, or a new "
            "-var dump_file to start a fresh dump")
