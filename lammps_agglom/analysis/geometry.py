"""Geometry of the aggregates in a frame: unwrapping across the periodic box, centres of mass,
radii of gyration and mass-radius fractal dimensions (lengths in m)."""
from __future__ import annotations

import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

#: Aggregates with at least this many spheres enter the fractal-dimension estimates.
DEFAULT_FRACTAL_MIN_SIZE = 10


def minimum_image(d, L):
    """Displacements ``d`` (..., 3) reduced to the nearest periodic image (box side(s) L)."""
    L = np.asarray(L, dtype=float)
    return d - L * np.round(d / L)


def unwrap_by_images(x, images, L):
    """Unwrapped positions x + image * L (m); the engine keeps aggregates contiguous so."""
    return np.asarray(x, dtype=float) + np.asarray(images, dtype=float) * np.asarray(L, float)


def unwrap_by_contacts(x, L, labels, pairs):
    """Bond-free fallback: unwrap each aggregate by a breadth-first walk over touching pairs.

    ``labels`` are per-sphere aggregate labels, ``pairs`` touching pairs (k, 2). Each sphere is
    placed at its BFS parent plus their minimum-image separation, so an aggregate comes out
    contiguous whatever its extent. Parts of one aggregate that do not touch (should not happen:
    bonded spheres touch) are placed by minimum image from the aggregate's first part. An
    aggregate touching its own periodic image has no unique unwrapping this way (the walk may
    cross the self-contact); image flags are authoritative.
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    out = x.copy()
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    intra = pairs[labels[pairs[:, 0]] == labels[pairs[:, 1]]]
    g = coo_matrix((np.ones(len(intra)), (intra[:, 0], intra[:, 1])), shape=(n, n)).tocsr()
    ncomp, comp = connected_components(g, directed=False)
    # first sphere of each component = BFS root
    order = np.argsort(comp, kind="stable")
    starts = np.r_[0, np.flatnonzero(np.diff(comp[order])) + 1]
    roots = order[starts]
    sizes = np.diff(np.r_[starts, n])
    first_root_of_label = {}
    for root, size in zip(roots, sizes):
        lab = labels[root]
        if lab in first_root_of_label:
            ref = first_root_of_label[lab]
            out[root] = out[ref] + minimum_image(x[root] - x[ref], L)
        else:
            first_root_of_label[lab] = root
        if size == 1:
            continue
        bfs, pred = breadth_first_order(g, root, directed=False, return_predecessors=True)
        for node in bfs[1:]:
            p = pred[node]
            out[node] = out[p] + minimum_image(x[node] - x[p], L)
    return out


def aggregate_geometry(labels, centres, radii):
    """Per-aggregate mass (relative, sum a^3), centre of mass (m), radius of gyration (m).

    ``labels`` are 0..n_agg-1 per sphere, ``centres`` unwrapped (n, 3). Mass is a^3 (one
    density). Two radii of gyration: ``rg`` counts each sphere as a solid ball (own 3/5 a^2
    added, so a free sphere has sqrt(3/5) a), ``rg_centres`` as a point mass at its centre.
    ``extent`` is the largest |c - X| + a.
    """
    labels = np.asarray(labels)
    n_agg = int(labels.max()) + 1
    m = np.asarray(radii, dtype=float) ** 3
    M = np.bincount(labels, m, n_agg)
    com = np.stack([np.bincount(labels, m * centres[:, k], n_agg) for k in range(3)], 1) / M[:, None]
    d2 = np.sum((centres - com[labels]) ** 2, axis=1)
    rg_c2 = np.bincount(labels, m * d2, n_agg) / M
    rg2 = rg_c2 + np.bincount(labels, m * 0.6 * np.asarray(radii, float) ** 2, n_agg) / M
    extent = np.zeros(n_agg)
    np.maximum.at(extent, labels, np.sqrt(d2) + radii)
    return M, com, np.sqrt(rg2), np.sqrt(rg_c2), extent


def mass_radius_dimension(centres, radii, r_min=None, r_max=None, n_points=12) -> float:
    """Per-aggregate mass-radius dimension D_m: slope of log M(R) against log R, where M(R) is
    the mass (a^3) of spheres whose centres lie within R of the aggregate's centre of mass.

    R runs over ``n_points`` log-spaced values from ``r_min`` (default 2 sphere diameters:
    below that M(R) is a handful of spheres) to ``r_max`` (default the point-mass radius of
    gyration: beyond it M(R) saturates at the aggregate's edge). NaN if that range is shorter
    than a factor 1.5. A straight chain gives ~1, a compact ball ~3.
    """
    centres = np.asarray(centres, dtype=float)
    radii = np.broadcast_to(np.asarray(radii, dtype=float), (len(centres),))
    m = radii ** 3
    com = (m[:, None] * centres).sum(0) / m.sum()
    dist = np.sqrt(np.sum((centres - com) ** 2, axis=1))
    if r_min is None:
        r_min = 4.0 * radii.mean()
    if r_max is None:
        r_max = math.sqrt(float((m * dist ** 2).sum() / m.sum()))
    if not (r_max >= 1.5 * r_min):
        return float("nan")
    order = np.argsort(dist)
    cum = np.cumsum(m[order])
    R = np.geomspace(r_min, r_max, n_points)
    k = np.searchsorted(dist[order], R, side="right")
    ok = k > 0
    if ok.sum() < 3:
        return float("nan")
    return float(np.polyfit(np.log(R[ok]), np.log(cum[k[ok] - 1]), 1)[0])


def ensemble_dimension(sizes, rg, min_size=DEFAULT_FRACTAL_MIN_SIZE):
    """Ensemble mass-radius dimension: slope D of log N against log Rg over the aggregates with
    at least ``min_size`` spheres (N ~ Rg^D). Returns (D, number of aggregates used); D is NaN
    with fewer than 3 such aggregates or sizes spanning less than a factor 1.5."""
    sizes = np.asarray(sizes, dtype=float)
    rg = np.asarray(rg, dtype=float)
    sel = sizes >= min_size
    n_used = int(sel.sum())
    if n_used < 3 or sizes[sel].max() < 1.5 * sizes[sel].min():
        return float("nan"), n_used
    return float(np.polyfit(np.log(rg[sel]), np.log(sizes[sel]), 1)[0]), n_used

