"""The files a run writes, defined once: dump columns, history columns, restart names.

A leaf module (imports nothing): the LAMMPS layer, the input files (through the
agglom_dump_columns variable that lammps_agglom.lammps defines) and the analysis read these.
"""

# The dump of inputs/agglom.in (dump custom): tag, aggregate id, position (m), velocity (m/s),
# radius (m) and image flags, so that the analysis can unwrap aggregates across the box.
DUMP_COLUMNS = ("id", "i_agg", "x", "y", "z", "vx", "vy", "vz", "radius", "ix", "iy", "iz")

# history.csv: one row every 1 % of the run (lammps_agglom/lammps/output.py).
HISTORY_COLUMNS = ("step", "T", "Q_a", "Q_b", "ke_ratio", "aggregates", "impacts",
                   "adhesions", "rebounds", "bonds_broken")

RESTART_FILE = "restart.agglom"  # restart files restart.agglom.<step>, sidecars <file>.json
RESTART_PART = ".part"           # LAMMPS writes restart.agglom.<step>.part, renamed when whole
# restart.agglom.<step>.bodies: every aggregate's record (engine/state.py body_record), a .npy
# file written by rank 0 beside LAMMPS's restart file (docs/reliability.md "Restarts")
RESTART_BODIES = ".bodies"
# 4: the records in RESTART_BODIES, not per atom; 3: body frames (d2_frame); 2: dump_every
SIDECAR_FORMAT = "lammps-agglom restart sidecar 4"
RESTARTS_KEPT = 2                # committed restarts a run keeps (older ones it wrote go)


def dump_columns_text():
    """The columns as LAMMPS's dump custom and the analysis's messages spell them."""
    return " ".join(DUMP_COLUMNS)
