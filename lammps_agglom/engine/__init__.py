"""The compiled engine: replicated tables and the numba kernels of one time step.

Shared by all (leaves: they import nothing else from the package):
    jit.py       the compilation flags: the kernel and inline decorators of every kernel
    tables.py    the replicated tables' layout (Tables, TablesRef, as_ref, empty_tables), the
                 event counters' and the audit's indices and every status and error code
    params.py    the packed parameter vector: material, options and the section 9 readings

Data flow of a step (one module each):
    state.py     filled tables: free spheres, chains, reference aggregates, LAMMPS's atoms
    flight.py    free flight of every aggregate (docs/model.md section 2), sphere positions
    exchange.py  positions to LAMMPS each step; the per-atom durable copy and image flags
    contacts.py  candidate pairs from LAMMPS -> touching pairs of different aggregates
    impacts.py   one impact, paper eqs. 1-8 solved exactly (the hot path of resolve_impact)
    records.py   a body's record: exact masses, lab inertia, principal axes, a record built
                 from its members (docs/model.md section 1)
    topology.py  merge (eq. 9), restructuring (section 5) and split, at the cost of the
                 smaller part
    step.py      the sequential, rank-independent resolution of a step's contacts (section 6)
    prestep.py   the section 9 reading `contacts prestep` (its own loop, step.py's pieces)
    entry.py     the one entry of a driver (the LAMMPS layer): a run's Work, the kernel of its
                 steps chosen from the parameters, and one call per callback (fly, step,
                 warm_up)
    calls.py     the kernels entry.py calls every step, given the tables behind one reference
                 (a call from Python unboxes a TablesRef in 1 us, a Tables in 8)
Checks, off the normal path:
    audit.py         the bookkeeping audit (AGGLOM_AUDIT_RECORDS=1): records rebuilt from
                     their members and compared after every event
    energy_check.py  -var check_energy 1: every impact's kinetic energy before and after
None of these imports lammps: the LAMMPS layer is lammps_agglom.lammps.
"""
