"""What a decomposed resolution would send, measured on a serial run: the step's contact islands
against a partition of the box into subdomains, and each island's working set.

    python bench/projection.py [--size 100000] [--steps 600] [--every 10]
                               [--grids 2 4] [--var NAME VALUE ...] [--json FILE]

inputs/agglom.in runs in-process (the lammps Python module) and every --every steps, before
the step is resolved, its touching pairs (entry.touching) are taken apart:
  - the working set of all of them (working.members_of, bodies above WorkingSet.whole_up_to
    held in part), each sphere held labelled by its contact island (the connected components
    of aggregates joined by touching pairs, scipy.sparse.csgraph) and by the subdomain its
    centre lies in, for a grid of g x g x g equal subdomains of the periodic box (--grids);
  - an island is local when all its spheres held lie in one subdomain, else it crosses;
  - a crossing island is resolved by the subdomain that holds its smallest pair's first
    sphere: each other subdomain sends it the rows of the spheres it holds (and their slots),
    and gets the same rows back (row_bytes: the per-sphere and per-slot fields of
    engine/tables.py at the run's max_bonds, 317 B at 12; a body's frame, 264 B more, is not
    counted).
Printed per grid: spheres a subdomain holds, the share of islands and of touching pairs that
cross, bytes a subdomain sends and receives a step (mean and max over subdomains and steps),
and the largest island (spheres held, pairs). Nothing is changed in the run.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SPHERE_FIELDS = ("pos", "rad", "mass", "agg", "off", "nxt", "prv", "bonds", "nbond",
                 "imgdelta")
SLOT_FIELDS = ("size", "head", "tail", "Mq", "M", "X", "V", "W", "L", "Ib", "frame", "plain",
               "reach", "bond_ratio")


def row_bytes(t):
    """Bytes of one sphere's row and its slot's, as the tables store them."""
    return sum(getattr(t, f)[0].nbytes for f in SPHERE_FIELDS + SLOT_FIELDS)


def islands_of(agg, contacts):
    """(island label of each touching pair, of each aggregate slot met; the slots met)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    ends = agg[contacts]
    slots, inv = np.unique(ends.ravel(), return_inverse=True)
    inv = inv.reshape(-1, 2)
    g = coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])),
                   shape=(len(slots), len(slots)))
    _, label = connected_components(g, directed=False)
    return label[inv[:, 0]], label, slots


def sample(t, contacts, grids, rb, whole_up_to):
    """One step's figures per grid (dict of grid -> dict)."""
    from lammps_agglom.engine import working
    held, _ = working.members_of(t, contacts, len(contacts), whole_up_to,
                                 np.zeros(0, dtype=np.int64))
    pair_island, slot_island, slots = islands_of(t.agg, contacts)
    nisl = slot_island.max() + 1
    sphere_island = slot_island[np.searchsorted(slots, t.agg[held])]
    frac = np.mod(t.pos[held] / t.box, 1.0)
    # the subdomain of each island's resolver: its smallest pair's first sphere (pairs are in
    # (min tag, max tag) order, so the first pair of an island is its smallest)
    _, at = np.unique(pair_island, return_index=True)  # each island's first pair
    first = contacts[at, 0]
    out = {}
    for g in grids:
        cell = np.minimum((frac * g).astype(np.int64), g - 1)
        sub = (cell[:, 0] * g + cell[:, 1]) * g + cell[:, 2]
        lo = np.full(nisl, g ** 3)
        hi = np.full(nisl, -1)
        np.minimum.at(lo, sphere_island, sub)
        np.maximum.at(hi, sphere_island, sub)
        crosses = lo != hi
        fr = np.mod(t.pos[first] / t.box, 1.0)
        fc = np.minimum((fr * g).astype(np.int64), g - 1)
        resolver = (fc[:, 0] * g + fc[:, 1]) * g + fc[:, 2]
        away = crosses[sphere_island] & (sub != resolver[sphere_island])
        nsub = g ** 3
        sent = np.bincount(sub[away], minlength=nsub) * rb  # rows to the resolver
        got = np.bincount(resolver[sphere_island[away]], minlength=nsub) * rb
        traffic = 2 * (sent + got)  # the rows go there and come back
        size = np.bincount(sphere_island, minlength=nisl)
        pairs = np.bincount(pair_island, minlength=nisl)
        big = int(np.argmax(size))
        out[g] = dict(islands=int(nisl), crossing=int(crosses.sum()), pairs=len(contacts),
                      crossing_pairs=int(crosses[pair_island].sum()),
                      bytes_mean=float(traffic.mean()), bytes_max=float(traffic.max()),
                      largest_held=int(size[big]), largest_pairs=int(pairs[big]),
                      largest_crosses=bool(crosses[big]))
    return out


def run(n, steps, every, grids, variables):
    sys.path.insert(0, str(ROOT))
    from callbacks import run_input  # bench/ is on the path: this script's folder
    from lammps_agglom.engine import entry, working
    rows = []
    real_step = entry.step
    count = [0]

    def step(tables, pairs, work, p):
        count[0] += 1
        if count[0] % every == 0:
            contacts = entry.touching(tables, work, pairs).copy()
            if len(contacts):
                rows.append((count[0], sample(tables, contacts, grids, row_bytes(tables),
                                              working.WHOLE_UP_TO)))
        return real_step(tables, pairs, work, p)
    entry.step = step  # fix.py calls entry.step by this name
    run_input(ROOT, n, steps, variables).close()
    return rows


def summarise(rows, g, n, first, last):
    """The figures of grid g over the sampled steps in [first, last)."""
    r = [s[g] for k, s in rows if first <= k < last]
    if not r:
        return None
    return dict(
        steps=f"{first}-{last}", per_subdomain=n // g ** 3,
        crossing_islands=sum(x["crossing"] for x in r) / sum(x["islands"] for x in r),
        crossing_pairs=sum(x["crossing_pairs"] for x in r) / sum(x["pairs"] for x in r),
        bytes_mean=float(np.mean([x["bytes_mean"] for x in r])),
        bytes_max=float(np.max([x["bytes_max"] for x in r])),
        largest_held=max(x["largest_held"] for x in r),
        largest_pairs=max(x["largest_pairs"] for x in r),
        largest_crosses=float(np.mean([x["largest_crosses"] for x in r])))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=100000)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--window", type=int, default=300, help="steps a printed row covers")
    ap.add_argument("--grids", type=int, nargs="+", default=[2, 4])
    ap.add_argument("--var", nargs=2, action="append", default=[], metavar=("NAME", "VALUE"))
    ap.add_argument("--json", help="write the rows here")
    a = ap.parse_args(argv)
    rows = run(a.size, a.steps, a.every, a.grids, a.var)
    out = []
    print(f"N_s {a.size}, {a.var or 'literal'}; every {a.every} steps; bytes a subdomain "
          "sends and receives a step")
    print("grid  spheres/sub  steps       crossing islands  crossing pairs  bytes mean"
          "    bytes max  largest island held, pairs (crosses)")
    for g in a.grids:
        for first in range(0, a.steps, a.window):
            s = summarise(rows, g, a.size, first, first + a.window)
            if s is None:
                continue
            out.append(dict(grid=g, **s))
            print(f"{g}^3  {s['per_subdomain']:10d}  {s['steps']:>10}  "
                  f"{s['crossing_islands']:16.4f}  {s['crossing_pairs']:14.4f}  "
                  f"{s['bytes_mean']:10.0f}  {s['bytes_max']:11.0f}  "
                  f"{s['largest_held']:8d}, {s['largest_pairs']:5d} "
                  f"({s['largest_crosses']:.2f})")
    if a.json:
        Path(a.json).write_text(json.dumps(dict(size=a.size, vars=a.var, steps=a.steps,
                                                every=a.every, rows=out), indent=1))


if __name__ == "__main__":
    main()
