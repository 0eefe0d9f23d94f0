"""Touching spheres in a frame, the clusters they form, and how those compare with the
bonded aggregates (the contact cross-check of docs/analysis.md)."""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .geometry import minimum_image

#: Two spheres touch when their distance is below (a_i + a_j) * (1 + tol). Bonded spheres
#: overlap exactly (they bonded while overlapping and the aggregate is rigid); the tolerance
#: only absorbs the dump's rounding: LAMMPS writes floats with %g (6 digits), i.e. up to
#: ~2.5e-4 relative error on a distance of two radii at the paper's scale.
DEFAULT_CONTACT_TOL = 1e-3


def contact_pairs(x, radii, L, tol=DEFAULT_CONTACT_TOL, periodic=True):
    """Touching pairs i < j, |c_i - c_j| < (a_i + a_j)(1 + tol), with their distances (m).

    Candidates come from MDAnalysis ``self_capped_distance`` (box-aware, periodic; it works in
    float32, so the cut is widened slightly), the decision from float64 minimum-image distances.
    """
    from MDAnalysis.lib.distances import self_capped_distance

    x = np.asarray(x, dtype=float)
    radii = np.broadcast_to(np.asarray(radii, dtype=float), (len(x),))
    L = float(L)
    scale = float(radii.max())  # work in units of the largest radius: O(1) numbers
    xs = (np.mod(x, L) if periodic else x) / scale
    box = np.array([L / scale] * 3 + [90.0] * 3) if periodic else None
    cut = 2.0 * (1.0 + tol) * (1.0 + 1e-5)
    pairs = self_capped_distance(xs, cut, box=box, return_distances=False)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pairs) == 0:
        return pairs, np.zeros(0)
    pairs = np.sort(pairs, axis=1)
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    if periodic:
        d = minimum_image(d, L)
    dist = np.sqrt(np.sum(d * d, axis=1))
    keep = dist < (radii[pairs[:, 0]] + radii[pairs[:, 1]]) * (1.0 + tol)
    pairs, dist = pairs[keep], dist[keep]
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order], dist[order]


def contact_clusters(n, pairs):
    """Labels 0..k-1 of the connected components of the touching graph (scipy csgraph)."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


def compare_contacts(agg_labels, cc_labels) -> dict:
    """Compare contact clusters with bonded aggregates (both 0-based labels per sphere).

    ``contact_match_fraction``: spheres whose contact cluster is exactly their aggregate;
    ``n_split_aggregates``: aggregates spread over more than one contact cluster (bonded but
    not touching: 0 unless positions are inconsistent with the bonds); ``Q_b_contact``: the
    largest contact cluster over N_s (0 if no cluster has >= 2 spheres, as for Q_b).
    """
    agg_labels = np.asarray(agg_labels)
    cc_labels = np.asarray(cc_labels)
    n = agg_labels.size
    agg_size = np.bincount(agg_labels)[agg_labels]
    cc_count = np.bincount(cc_labels)
    cc_size = cc_count[cc_labels]
    joint_key = agg_labels.astype(np.int64) * (int(cc_labels.max()) + 1) + cc_labels
    _, joint_inv, joint_cnt = np.unique(joint_key, return_inverse=True, return_counts=True)
    joint = joint_cnt[joint_inv]
    match = (joint == agg_size) & (joint == cc_size)
    # aggregates spread over several contact clusters: count distinct (agg, cc) per agg
    agg_of_joint = np.unique(joint_key) // (int(cc_labels.max()) + 1)
    n_split = int(np.sum(np.bincount(agg_of_joint) > 1))
    big = cc_count.max()
    return {
        "n_contact_clusters": int(cc_count.size),
        "Q_b_contact": float(big / n) if big >= 2 else 0.0,
        "contact_match_fraction": float(match.mean()),
        "n_split_aggregates": n_split,
    }

