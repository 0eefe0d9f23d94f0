"""The compiled engine: replicated tables and the numba kernels of one time step.

Data flow of a step (one module each):
    state.py     flat replicated tables (spheres by tag, aggregates by id) <-> per-atom arrays
    flight.py    free flight of every aggregate (docs/model.md section 2), sphere positions
    contacts.py  candidate pairs from LAMMPS -> touching pairs of different aggregates
    impacts.py   one impact, paper eqs. 1-8 solved exactly (the hot path of resolve_impact)
    topology.py  merge (eq. 9), restructuring (section 5) and split
    step.py      the sequential, rank-independent resolution of a step's contacts (section 6)
None of these imports lammps: the glue is lammps_agglom.lammps_glue.
"""
