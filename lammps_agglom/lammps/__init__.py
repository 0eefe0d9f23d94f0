"""How the engine is driven by LAMMPS (the callbacks and the commands around them)."""
