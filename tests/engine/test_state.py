"""lammps_agglom.engine.state.tables_from_atoms: the tables rebuilt from the per-atom arrays
the LAMMPS layer writes and a restart's records (body_record of every aggregate), bit for bit;
corrupt member lists and records of other aggregates refused. No LAMMPS."""
import numpy as np
import pytest

from lammps_agglom.engine import state as kstate
from lammps_agglom.engine.exchange import write_atoms

from helpers import unused_rows


def _scrambled_tables():
    """Six spheres: a chain {0, 1, 4} with member list 0, 4, 1 (not in tag order, as merges
    leave it), a dimer {2, 5}, a free sphere 3; spinning bodies."""
    rng = np.random.default_rng(3)
    n, r = 6, 1e-4
    pos = np.array([[0, 0, 0], [4.1, 0, 0], [0, 3, 0], [9, 9, 9], [2, 0, 0], [0, 5, 0]]) * r
    t = kstate.free_spheres(pos + 1e-3, np.full(n, r), rng.normal(size=(n, 3)),
                            rng.normal(size=(n, 3)) * 1e3, 6000.0, [0.01] * 3, 4)
    kstate.bond_chain(t, [0, 1, 4])
    kstate.bond_chain(t, [2, 5])
    # the member order a merge of {0, 4} with {1} leaves: 0, 4, 1 (nothing computed depends on
    # it, but a rebuild restores it)
    t.nxt[0], t.nxt[4], t.nxt[1] = 4, 1, -1
    t.prv[0], t.prv[4], t.prv[1] = -1, 0, 4
    t.tail[0] = 1
    return t


def _per_atom(t, perm):
    """What the LAMMPS layer writes to the per-atom arrays (write_atoms + i_nxt), in atom order
    perm, and the records a restart's bodies file holds (lammps/restart.py write_bodies)."""
    n, K = len(t.rad), t.bonds.shape[1]
    tag = (perm + 1).astype(np.int64)
    v, om, off = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    agg, bonds = np.zeros(n, dtype=np.int32), np.zeros((n, K), dtype=np.int32)
    write_atoms(t, tag, n, v, om, agg, off, bonds)
    records = kstate.body_record(t, kstate.aggregate_slots(t))
    nxt = t.nxt[perm] + 1
    return tag, agg, off, bonds, records, nxt, v, om


def test_tables_from_atoms_rebuilds_the_tables_bit_for_bit():
    t = _scrambled_tables()
    assert list(_members(t, 0)) == [0, 4, 1]  # the case that needs i_nxt
    perm = np.array([3, 5, 0, 2, 4, 1])
    tag, agg, off, bonds, body, nxt, _, _ = _per_atom(t, perm)
    u = kstate.tables_from_atoms(tag, None, t.rad[perm], t.mass[perm], agg, off, bonds, body,
                                 t.box, 4, nxt=nxt)
    live = t.size > 0
    for k in ("agg", "nxt", "prv", "bonds", "nbond", "size", "pos", "rad", "mass", "off"):
        assert np.array_equal(getattr(t, k), getattr(u, k)), k
    bt, bu = kstate.by_slot(t), kstate.by_slot(u)  # frames by slot: the rows are the pool's
    for k in ("head", "tail", "Mq", "M", "X", "V", "W", "L", "Q", "Ib", "P", "c", "G", "h",
              "reach", "bond_ratio", "plain"):
        assert np.array_equal(bt[k][live], bu[k][live]), k


def _members(t, a):
    s = t.head[a]
    while s >= 0:
        yield s
        s = t.nxt[s]


def test_tables_from_atoms_rejects_corrupt_member_lists():
    t = _scrambled_tables()
    perm = np.arange(6)
    tag, agg, off, bonds, body, nxt, _, _ = _per_atom(t, perm)
    nxt[4] = 0  # list 0 -> 4 ends early: sphere 1 is lost
    with pytest.raises(ValueError, match="member list of aggregate 1 is corrupt"):
        kstate.tables_from_atoms(tag, None, t.rad, t.mass, agg, off, bonds, body, t.box, 4,
                                 nxt=nxt)


def test_tables_from_atoms_refuses_records_of_other_aggregates():
    """A bodies file of another restart (one record more or fewer than the atoms' aggregates,
    or of other columns) is refused with what it holds, not read out of step."""
    t = _scrambled_tables()
    perm = np.arange(6)
    tag, agg, off, bonds, records, nxt, _, _ = _per_atom(t, perm)
    for bad in (records[:-1], np.vstack([records, records[:1]]), records[:, :-1]):
        with pytest.raises(ValueError, match="the bodies file holds"):
            kstate.tables_from_atoms(tag, None, t.rad, t.mass, agg, off, bonds, bad, t.box, 4,
                                     nxt=nxt)


def test_a_ranks_free_spheres_are_the_rows_of_the_scenes_tables():
    """free_spheres(rows=): the tables of some spheres only (a rank's own atoms, a decomposed
    run's set-up) hold, row for row, what the tables of every sphere hold for them, the mass
    unit (of the smallest of all masses) included; each sphere its own aggregate at its row."""
    from lammps_agglom.engine import ranks as rk
    rng = np.random.default_rng(5)
    n = 50
    pos, vel = rng.random((n, 3)) * 1e-3, rng.normal(size=(n, 3))
    rad = 1e-4 * (1 + rng.random(n))
    rows = np.sort(rng.choice(n, 17, replace=False))
    rows = rows[rows != np.argmin(rad)]  # the smallest mass elsewhere: the unit must be all's
    every = kstate.free_spheres(pos, rad, vel, None, 6000.0, [1e-3] * 3, 4)
    mine = kstate.free_spheres(pos, rad, vel, None, 6000.0, [1e-3] * 3, 4, rows=rows)
    assert np.array_equal(mine.mass_unit, every.mass_unit)
    for f in rk.SPHERE_VALUES + rk.SLOT_VALUES:
        assert np.array_equal(getattr(mine, f), getattr(every, f)[rows]), f
    for f in rk.SPHERE_INDICES + rk.SLOT_INDICES:
        assert np.array_equal(getattr(mine, f), rk.as_rows(getattr(every, f)[rows], rows)), f


def test_free_spheres_with_room_hold_the_same_rows_and_blank_rows_past_them():
    """free_spheres(capacity=): the same rows as without, and rows past them that hold no
    sphere (size 0), as a decomposed rank's tables leave their unused rows."""
    from lammps_agglom.engine import ranks as rk
    rng = np.random.default_rng(6)
    n = 40
    pos, vel = rng.random((n, 3)) * 1e-3, rng.normal(size=(n, 3))
    rad = 1e-4 * (1 + rng.random(n))
    exact = kstate.free_spheres(pos, rad, vel, None, 6000.0, [1e-3] * 3, 4)
    roomy = kstate.free_spheres(pos, rad, vel, None, 6000.0, [1e-3] * 3, 4, capacity=n + 13)
    assert len(roomy.rad) == n + 13
    for f in rk.ROW_FIELDS:
        assert np.array_equal(getattr(roomy, f)[:n], getattr(exact, f)), f
    blank = unused_rows(roomy, n, 13)
    for f in rk.ROW_FIELDS:
        assert np.array_equal(getattr(roomy, f)[n:], getattr(blank, f)), f
    assert np.array_equal(roomy.mass_unit, exact.mass_unit)
