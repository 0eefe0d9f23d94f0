"""lammps-agglom: agglomeration and refragmentation in microscale granular flows."""
