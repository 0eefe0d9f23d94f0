"""Checks of a run made in agglom_setup, before the box exists and before any file is opened:
the -var names given on the command line, the output paths, the memory the scene needs and
what a resume asks for. Each returns None or the one-line message (the -var, the value, the
limit and the fix); commands.setup gathers them over the ranks, so that every rank stops
together. Both backends call them through commands.setup.
"""
from __future__ import annotations

import os
import re

from ..formats import RESTART_BODIES, RESTART_FILE
from ..options import repeated_message, specs, unknown_message
from .lib import proc_bytes

# -vars of the layer itself: Simulation's marker and the bench inputs' root folder
LAYER_VARS = ("agglom_api", "agglom_own_vars", "agglom_root")

# Memory, bytes: fitted to the summary's memory.peak_bytes (the sum of the ranks' largest
# resident sizes, set-up included) of `python bench/memory.py --sizes 100000 1000000 --np 1 2
# --steps 100` (2026-12-17, the records in the restart's bodies file, max_bonds 12), as
# ranks x (base + n x per-rank bytes) + n x shared bytes: a rank's base 261 MB (420 MB in the
# first run on a machine, which compiles the kernels), 560 B a sphere in every rank (the
# replicated tables and scratch, with the table pages 100 steps touch) and 569-633 B an atom
# of LAMMPS's storage (atom_style sphere, fix agglom, ghosts, neighbor lists) shared out over
# the ranks. The constants cover the first run's base, the tables' pages that later events
# touch (the frame pool's 264 B a body: up to 132 B a sphere in a scene of dimers) and 14 %
# more for LAMMPS's share; bench/results/memory-fit-1e6.json holds the runs.
BASE_BYTES = 450e6     # a rank
# A rank whose kernels numba compiles (a first run on a machine, or after an engine source
# changed: engine.entry.compiled is False) holds LLVM's compilation besides: a first run of Ns
# 1000 peaked at 0.85 GB (Qv 0.2) and 1.04 GB (Qv 1e-5) against 0.40 GB with the kernels
# cached, 0.45-0.64 GB more.
COMPILE_BYTES = 0.8e9  # a rank, while numba compiles
SPHERE_BYTES = 600     # a sphere, in every rank (replicated tables)
BOND_BYTES = 8         # a bond slot of a sphere, in every rank
ATOM_BYTES = 720       # an atom of LAMMPS's storage, shared out over the ranks
# LAMMPS's neighbor bins and atom-sort bins (lammps_bin), an int each: 1.5 GB measured for
# the 1.9e8 bins of Ns 1000 at -var Qv 1e-5 when they were half the neighbor cutoff (7.9 bytes
# a bin). Its atom sort refuses more than MAX_BINS.
BIN_BYTES = 10
MAX_BINS = 2 ** 31 - 1


def command_line(argv=None):
    """This process's command line (/proc/self/cmdline: LAMMPS embeds Python, whose sys.argv
    is not lmp's), or argv; [] where it cannot be read."""
    if argv is not None:
        return list(argv)
    try:
        with open("/proc/self/cmdline", "rb") as fh:
            return [a.decode(errors="replace") for a in fh.read().split(b"\0") if a]
    except OSError:
        return []


def command_line_vars(argv=None):
    """(names given with -var / -v, the -in file or None) of the command line."""
    argv = command_line(argv)
    names, infile = [], None
    for i, a in enumerate(argv[:-1]):
        if a in ("-var", "-v"):
            names.append(argv[i + 1])
        elif a in ("-in", "-i"):
            infile = argv[i + 1]
    return names, infile


def command_line_log(argv=None):
    """The log file LAMMPS writes (-log / -l FILE, default log.lammps), or None (-log none)."""
    argv = command_line(argv)
    log = "log.lammps"
    for i, a in enumerate(argv[:-1]):
        if a in ("-log", "-l"):
            log = argv[i + 1]
    return None if log == "none" else log


def repeated_var(argv=None):
    """A -var given more than once: lmp takes the first value, lammps-agglom run took the
    last; neither is what the other reading expects, so both refuse it."""
    argv = command_line(argv)
    seen = {}
    for i, a in enumerate(argv[:-1]):
        if a in ("-var", "-v"):
            seen.setdefault(argv[i + 1], []).append(argv[i + 2] if i + 2 < len(argv) else "")
    return next((repeated_message(name, values) for name, values in seen.items()
                 if len(values) > 1), None)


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


def writable(path, probe_tag):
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
            why = writable(os.path.join(".", f".{RESTART_FILE}"), tag)
            if why:
                return (f"-var restart_every {opts.restart_every}: restart files "
                        f"{RESTART_FILE}.<step> go to the current folder {os.getcwd()}, and "
                        f"{why.replace('its folder . ', 'it ')}; run in a writable folder or "
                        "give -var restart_every 0")
            continue
        why = writable(path, tag)
        if why:
            value = getattr(opts, name)
            example = os.path.basename(value) or value
            if os.path.isdir(value):
                example = os.path.join(value, os.path.basename(specs()[name].default))
            return (f"-var {name} {value} cannot be written: {path}: {why}; give a file in a "
                    f"writable folder (e.g. -var {name} {example})")
    return None


def output_files(opts, log_file):
    """[(what, -var name or None, path)] of every file the run writes: its outputs and the
    log. Devices (-var history /dev/null) are no one's file: left out, they may be shared."""
    out = [(f"-var history {opts.history}", "history", opts.history),
           (f"-var summary {opts.summary}", "summary", opts.summary)]
    if opts.dump_every:
        out += [(f"-var dump_file {opts.dump_file}", "dump_file", opts.dump_file),
                (f"the dump's scene file {opts.dump_file}.json (-var dump_file "
                 f"{opts.dump_file})", "dump_file", opts.dump_file + ".json")]
    if log_file:
        out.append((f"LAMMPS's log file {log_file} (-log {log_file})", None, log_file))
    return [o for o in out if not os.path.exists(o[2]) or os.path.isfile(o[2])]


def restart_glob():
    """The restart files of a run in this folder (always written: an interrupt writes one,
    docs/reliability.md), as one name (lock entries compare it)."""
    return os.path.join(os.path.realpath("."), f"{RESTART_FILE}.*")


def colliding_outputs(opts, log_file):
    """Two outputs that are one file (history, summary, dump, its .json, the log), or an
    output named like the restart files: one would overwrite the other."""
    files = output_files(opts, log_file)
    here = os.path.realpath(".")
    for k, (what, name, path) in enumerate(files):
        real = os.path.realpath(path)
        if name and os.path.dirname(real) == here and \
                os.path.basename(real).startswith(RESTART_FILE + "."):
            return (f"{what} is named like the restart files {RESTART_FILE}.<step> (and their "
                    f".json, {RESTART_BODIES} and .part) that a run writes in this folder "
                    "with -var restart_every and at an interrupt; give another name, e.g. "
                    f"-var {name} "
                    f"{_free_name(name, files)}")
        for what2, name2, path2 in files[:k]:
            if real == os.path.realpath(path2) or _same_file(path, path2):
                fix = _fix_of(opts, name2, name)
                return (f"{what2} and {what} are the same file {path}: one would overwrite "
                        f"the other; give each output its own file, e.g. -var {fix} "
                        f"{_free_name(fix, files)}")
    return None


def _same_file(a, b):
    try:
        return os.path.samefile(a, b)  # hard links, and paths through other links
    except OSError:
        return False


def _fix_of(opts, first, second):
    """The -var to rename: the one of the two that was changed from its default (the log
    has no -var); the second where both were."""
    names = [n for n in (first, second) if n]
    changed = [n for n in names if getattr(opts, n) != specs()[n].default]
    return (changed or names)[-1]


def _free_name(name, files):
    """A name for -var `name` that no other output has: its default, or run2_<default>."""
    taken = {os.path.realpath(p) for _, _, p in files}
    for candidate in (specs()[name].default, "run2_" + specs()[name].default):
        if os.path.realpath(candidate) not in taken and not (
                name == "dump_file" and os.path.realpath(candidate + ".json") in taken):
            return candidate
    return "run2_" + specs()[name].default


def mem_available():
    """MemAvailable of /proc/meminfo in bytes, or None."""
    return proc_bytes("/proc/meminfo", "MemAvailable")


def _rank_base(compiling):
    """A rank's bytes before its spheres: BASE_BYTES, and COMPILE_BYTES while numba compiles."""
    return BASE_BYTES + (COMPILE_BYTES if compiling else 0.0)


def memory_needed(n, max_bonds, ranks_here=1, ranks=None, bins=0, compiling=False):
    """Estimated bytes of n spheres on a node that holds ranks_here of the run's `ranks`
    ranks (default: all of them): each rank's base (and COMPILE_BYTES where numba compiles
    the kernels: compiling) and replicated tables, and the node's share of LAMMPS's per-atom
    storage and of its `bins` neighbor and sort bins."""
    ranks = ranks_here if ranks is None else ranks
    return ranks_here * (_rank_base(compiling) + n * (SPHERE_BYTES + BOND_BYTES * max_bonds)) + \
        (n * ATOM_BYTES + bins * BIN_BYTES) * ranks_here / ranks


def lammps_bin(run):
    """The side of LAMMPS's neighbor bins and atom-sort bins, m (the input's `agglom_bin`,
    wiring.NEIGHBOR): the whole neighbor cutoff, 2 a_max + skin. LAMMPS's default bin, half the
    cutoff, makes eight times as many bins, an int or two each: at Qv 0.2 that is about ten
    bins a sphere, 65 B a sphere of the run's peak at 10^6 spheres (docs/engine.md, Memory per
    sphere), for the same pairs (the engine orders them by tags)."""
    return run.cut + run.opts.contact_skin * run.rmax


def lammps_bins(run):
    """LAMMPS's neighbor bins of the box (and as many atom-sort bins), of side lammps_bin: a
    dilute box (-var Qv 1e-5) holds many. Their number grows as Ns / Qv. The chain scene's box
    is its own (inputs/chain_impact.in): 0."""
    if run.opts.scene == "chain":
        return 0.0
    return (run.scene.L / lammps_bin(run)) ** 3


def too_dilute(run):
    """A box of more bins than LAMMPS counts (its "Too many atom sorting bins")."""
    bins = lammps_bins(run)
    if bins <= MAX_BINS:
        return None
    opts = run.opts
    qv = opts.Qv * bins / MAX_BINS * 1.01
    fewer = int(opts.Ns * MAX_BINS / bins)
    fix = (f"give at most about {fewer} spheres at this Qv" if qv > specs()["Qv"].hi else
           f"give -var Qv {qv:.2g} or more" + (f", or at most about {fewer} spheres"
                                                 if fewer >= 2 else ""))
    return (f"-var Qv {opts.Qv:g} with -var Ns {opts.Ns} makes a box of {bins:.3g} neighbor bins "
            f"(one neighbor cutoff wide; their number grows as Ns / Qv), over LAMMPS's limit of "
            f"{MAX_BINS}; {fix}")


def too_big(run, ranks_here, ranks):
    """The memory, or the bins a dilute box needs beyond LAMMPS's limit: the bins first where
    they are most of the memory (the fix is Qv), else the memory first (the fix is Ns)."""
    bins = lammps_bins(run)
    need = memory_needed(run.scene.N_s, run.opts.max_bonds, ranks_here, ranks, bins,
                         run.compiling)
    first = too_dilute(run) if bins * BIN_BYTES * ranks_here / ranks > 0.5 * need else None
    return first or too_much_memory(run.opts, run.scene.N_s, ranks_here, ranks,
                                    bins=bins, compiling=run.compiling) or too_dilute(run)


def too_much_memory(opts, n, ranks_here=1, ranks=None, available=None, bins=0,
                    compiling=False):
    """The message when n spheres need more memory than this node has available (compiling:
    numba compiles the kernels, COMPILE_BYTES a rank more)."""
    ranks = ranks_here if ranks is None else ranks
    available = mem_available() if available is None else available
    need = memory_needed(n, opts.max_bonds, ranks_here, ranks, bins, compiling)
    if available is None or need <= available:
        return None
    name, value = ("N", opts.N) if opts.scene == "chain" else ("Ns", opts.Ns)
    per = SPHERE_BYTES + BOND_BYTES * opts.max_bonds
    share = ATOM_BYTES + BIN_BYTES * bins / n  # bins grow with Ns at a given Qv
    fit = max(0, int((available - ranks_here * _rank_base(compiling)) /
                     (ranks_here * per + share * ranks_here / ranks)))
    binned = bins * BIN_BYTES * ranks_here / ranks
    in_bins = (f", and {binned / 1e9:.3g} GB for LAMMPS's {bins:.3g} neighbor and sort bins of "
               f"the box at -var Qv {opts.Qv:g}") if binned > 0.1 * need else ""
    dilute = ", a larger -var Qv" if binned > 0.5 * need else ""
    return (f"-var {name} {value} needs about {need / 1e9:.3g} GB of memory on this node "
            f"({ranks_here} of the run's {ranks} rank(s) here, each {BASE_BYTES / 1e6:.0f} MB "
            f"and {per / 1e3:.3g} kB a sphere, and {ATOM_BYTES / 1e3:.3g} kB an atom shared "
            f"out over the ranks{in_bins}) and this machine has {available / 1e9:.3g} GB "
            f"available (MemAvailable); give at most about {fit} spheres here{dilute}, fewer "
            "ranks on this node, or a machine with more memory")


def resume_from_newer_lammps(opts, version):
    """A restart written by a newer LAMMPS than this one (`version`, YYYYMMDD), which this
    one cannot read (the pip path's LAMMPS 2025 against Debian's 2021): LAMMPS would stop in
    read_restart with an error of its own, which in-process ends the interpreter."""
    from .restart import lammps_version_of
    import datetime
    got = lammps_version_of(opts.resume)
    if got is None or got[0] <= version:
        return None
    here = datetime.datetime.strptime(str(version), "%Y%m%d")
    return (f"-var resume {opts.resume} was written by LAMMPS {got[1]}, newer than this "
            f"LAMMPS ({here.day} {here:%b %Y}), which cannot read its restart files; resume it with the "
            "LAMMPS that wrote it (lammps-agglom run in the pip path's venv, for instance)")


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
