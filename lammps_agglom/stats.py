"""Cluster statistics shared by the engine (live Q_a, Q_b) and by the dump analysis.

The paper's observables (section 6): Q_a = N_a / N_s, the fraction of spheres bonded to at
least one other; Q_b = N_b / N_s, the fraction in the largest aggregate. An aggregate is one
connected component of the bond graph, so a sphere is bonded iff its aggregate has >= 2
spheres: both observables follow from the per-sphere aggregate ids alone.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AggregateStats:
    """Q_a, Q_b (dimensionless), number of aggregates (free spheres count as aggregates of
    one) and the aggregate sizes in spheres, largest first."""

    Q_a: float
    Q_b: float
    n_aggregates: int
    sizes: np.ndarray


def _sizes(agg_ids):
    agg_ids = np.asarray(agg_ids)
    if agg_ids.size == 0:
        raise ValueError("aggregate_stats: no spheres (empty aggregate-id array)")
    if agg_ids.dtype.kind in "iu" and agg_ids.min() >= 0 and agg_ids.max() < 4 * agg_ids.size + 16:
        sizes = np.bincount(agg_ids)  # O(N): the engine's ids are small non-negative ints
        return agg_ids.size, sizes[sizes > 0]
    _, sizes = np.unique(agg_ids, return_counts=True)
    return agg_ids.size, sizes


def _fractions(n_s, sizes, largest):
    n_a = int(sizes[sizes >= 2].sum())
    return n_a / n_s, (int(largest) / n_s if largest >= 2 else 0.0)


def aggregate_stats(agg_ids) -> AggregateStats:
    """Statistics of one configuration from its per-sphere aggregate ids (any integers)."""
    n_s, sizes = _sizes(agg_ids)
    sizes = np.sort(sizes)[::-1]
    Q_a, Q_b = _fractions(n_s, sizes, sizes[0])
    return AggregateStats(Q_a=Q_a, Q_b=Q_b, n_aggregates=int(sizes.size), sizes=sizes)


def aggregate_fractions(agg_ids=None, sizes=None, bodies=None, n_s=None):
    """(Q_a, Q_b, number of aggregates) as aggregate_stats gives them, without sorting the
    sizes: what a history row or a thermo column needs, O(N). Give the per-sphere ids, or the
    aggregate sizes directly (any order; zeros, e.g. the engine's unused slots, are ignored),
    or the sizes of the aggregates of >= 2 spheres (`bodies`, any order) and the number of
    spheres n_s: the same values from the same integers, in O(bodies)."""
    if bodies is not None:
        bodies = np.asarray(bodies)
        n_a = int(bodies.sum())
        largest = int(bodies.max()) if len(bodies) else 1
        return n_a / n_s, (largest / n_s if largest >= 2 else 0.0), len(bodies) + n_s - n_a
    if sizes is None:
        n_s, sizes = _sizes(agg_ids)
        Q_a, Q_b = _fractions(n_s, sizes, sizes.max())
        return Q_a, Q_b, int(sizes.size)
    # counts without copying the sizes (a history row or thermo column every few steps):
    # the spheres in aggregates of >= 2 are all but the free ones
    sizes = np.asarray(sizes)
    n_s = int(sizes.sum())
    if n_s == 0:
        raise ValueError("aggregate_fractions: no spheres (all sizes zero)")
    largest = int(sizes.max())
    n_a = n_s - int(np.count_nonzero(sizes == 1))
    return n_a / n_s, (largest / n_s if largest >= 2 else 0.0), int(np.count_nonzero(sizes))
