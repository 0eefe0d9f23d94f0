"""The LAMMPS layer: the one part of the package that talks to LAMMPS. It wires a run (the
commands, the callback mechanism), checks what LAMMPS and the -vars give before the run,
moves arrays between LAMMPS and the engine, and writes the outputs; the physics is the
engine's (lammps_agglom.engine), which this layer steps through its one entry (engine/entry.py:
the kernel of each step is the engine's choice) and never imports LAMMPS into.

Used from inputs/agglom.in (see inputs/README.md):
    python agglom_setup ...      commands.setup: read and validate -var values (RunOptions),
                                 begin the run, define agglom_* variables
    python agglom_scene ...      commands.create_scene: the atoms of the scene (or a restart's)
    fix ... python/move lammps_agglom.lammps.AgglomFix      fix.py: free flight, x written back
    fix ... python/invoke 1 post_force agglom_post_force    fix.py: contacts, impacts, outputs
    variable ... python agglom_*                            fix.py: thermo columns, stop test
    python agglom_finish ...     commands.finish: per-atom state back, summary JSON
Modules (docs/api.md): commands.py (the three invoked commands), fix.py (the time loop's
callbacks), run.py (the Run and its handle), lib.py (LAMMPS access, the failure path),
checks.py (the checks before the box exists), atoms.py (per-atom arrays, candidates),
restart.py, output.py, backend.py (which callback mechanism), wiring.py (the commands of a
run, for both mechanisms), external.py (the run through fix external), lock.py (the run lock).
"""
from .commands import create_scene, finish, setup
from .fix import (AgglomFix, post_force, v_aggregates, v_done, v_impacts, v_ke_ratio, v_Qa,
                  v_Qb, v_T)

__all__ = ["setup", "create_scene", "finish", "AgglomFix", "post_force", "v_T", "v_Qa", "v_Qb",
           "v_aggregates", "v_ke_ratio", "v_impacts", "v_done"]
