"""Impacts per second of the engine's hot path against the reference resolve_impact/collide.

    python bench/impact.py [--pairs 20000]

Contacts are resolved one after another, as the engine does in a step: many independent
pairs placed far apart in one set of tables, handed to engine.step.resolve_contacts in one
call (sphere-sphere: free spheres; aggregate-aggregate: random bonded clusters of 1-8
spheres, with adhesions, rebounds, restructuring and splits as they come). The baseline is
the pure-numpy reference (aggregates.collide, which calls impact.resolve_impact) on the same
pairs, measured in the same run; the ratio is printed.
"""
import argparse
import time

import numpy as np

from lammps_agglom import aggregates as ref
from lammps_agglom.engine import params, state
from lammps_agglom.engine.step import resolve_contacts
from lammps_agglom.impact import Material


def build(pairs, spacing):
    """Tables with each contact pair in its own cell of a cubic lattice, far from the others."""
    side = int(np.ceil(len(pairs) ** (1 / 3)))
    placed, contacts, base = [], [], 0
    for k, (A, B, i, j) in enumerate(pairs):
        offset = spacing * np.array([k % side, (k // side) % side, k // side ** 2], float)
        placed += [(A, base, offset), (B, base, offset)]
        contacts.append((min(i, j) + base, max(i, j) + base))
        base += A.n_spheres + B.n_spheres
    t = state.tables_from_aggregates(placed, 12, [side * spacing * 2] * 3)
    return t, np.array(contacts, dtype=np.int64)


def pair_set(rng, count, max_spheres):
    out = []
    for _ in range(count):
        A, B, i, j = ref.random_contact_pair(rng, float(rng.choice([2.0, 5.0, 10.0, 20.0])),
                                             max_spheres=max_spheres)
        out.append((A, B, i, j))
    return out


def bench(label, pairs, material, n_ref):
    p = params.pack_params(material)
    t, contacts = build(pairs, 5e-3)
    n = len(t.rad)
    args = (np.zeros(n, dtype=np.bool_), np.zeros((1, 6)), 0)
    warm, wc = build(pairs[:2], 5e-3)
    resolve_contacts(warm, wc, len(wc), p, np.zeros(len(warm.rad), dtype=np.bool_),
                     np.zeros((1, 6)), 0)
    t0 = time.perf_counter()
    code, nimp, _ = resolve_contacts(t, contacts, len(contacts), p, *args)
    dt = time.perf_counter() - t0
    t0 = time.perf_counter()
    for A, B, i, j in pairs[:n_ref]:
        ref.collide(A, B, i, j, material)
    dref = (time.perf_counter() - t0) / n_ref
    rate, rate_ref = nimp / dt, 1.0 / dref
    c = t.count
    print(f"{label:<22} {nimp:>8} impacts ({c[state.ADHESIONS]} adhesions, {c[state.BONDS_BROKEN]} bonds broken): "
          f"{rate:>10.3g} /s engine, {rate_ref:>9.3g} /s reference, ratio {rate / rate_ref:>6.1f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=20000)
    ap.add_argument("--reference-pairs", type=int, default=2000)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(2026)
    mat = Material()
    bench("sphere-sphere", pair_set(rng, args.pairs, 1), mat, args.reference_pairs)
    bench("aggregate-aggregate", pair_set(rng, args.pairs, 8), mat, args.reference_pairs)


if __name__ == "__main__":
    main()
