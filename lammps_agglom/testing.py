"""Helpers shared by the tests (tests/) and the benchmarks (bench/), which must not import
each other: engine tables built from hand-placed reference aggregates."""
from .engine import state

#: box side [m] of tables_of: far larger than the clusters, so no periodic image is involved
ISOLATED_BOX = 1.0


def tables_of(aggs, max_bonds=12):
    """Replicated engine tables holding the given reference aggregates
    (:class:`lammps_agglom.aggregates.Aggregate`, sphere ids 0..N-1 in order) in
    ``ISOLATED_BOX``."""
    return state.tables_from_aggregates([(a, 0, 0.0) for a in aggs], max_bonds,
                                        [ISOLATED_BOX] * 3)
