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


def aggregate_stats(agg_ids) -> AggregateStats:
    """Statistics of one configuration from its per-sphere aggregate ids (any integers)."""
    agg_ids = np.asarray(agg_ids)
    n_s = agg_ids.size
    if n_s == 0:
        raise ValueError("aggregate_stats: no spheres (empty aggregate-id array)")
    if agg_ids.dtype.kind in "iu" and agg_ids.min() >= 0 and agg_ids.max() < 4 * n_s + 16:
        sizes = np.bincount(agg_ids)  # O(N): the engine's ids are small non-negative ints
        sizes = sizes[sizes > 0]
    else:
        _, sizes = np.unique(agg_ids, return_counts=True)
    sizes = np.sort(sizes)[::-1]
    n_a = int(sizes[sizes >= 2].sum())
    return AggregateStats(Q_a=n_a / n_s, Q_b=int(sizes[0]) / n_s if sizes[0] >= 2 else 0.0,
                          n_aggregates=int(sizes.size), sizes=sizes)
