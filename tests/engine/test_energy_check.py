"""The energy checker behind -var check_energy (lammps_agglom.engine.energy_check) on a busy
scene, without LAMMPS: the checked resolution is the engine's bit for bit and sees every
impact."""
import copy
import math

import numpy as np

from lammps_agglom.engine import state as kstate
from lammps_agglom.engine.contacts import touching
from lammps_agglom.engine.energy_check import members_energy, resolve_checked
from lammps_agglom.engine.flight import advance, totals
from lammps_agglom.engine.step import resolve_contacts

from helpers import ROUNDOFF, busy_tables


def test_checked_resolution_equals_the_engine_and_sees_every_impact():
    t, p, cand, dt = busy_tables()
    n = len(t.rad)
    u = kstate.Tables(*[copy.deepcopy(a) for a in t])
    buf = np.zeros((len(cand), 2), dtype=np.int64)
    en = np.array([0.0, 0.0, -np.inf])
    nimp = 0
    for _ in range(40):
        advance(t, dt)
        advance(u, dt)
        m = touching(t, cand, buf)
        assert touching(u, cand, buf.copy()) == m
        if m:
            code, k, _ = resolve_contacts(t, buf, m, p, np.zeros(n, dtype=np.bool_),
                                          np.zeros((1, 6)), 0)
            code2, k2 = resolve_checked(u, buf, m, p, np.zeros(n, dtype=np.bool_),
                                        np.zeros((1, 6)), np.empty(n, dtype=np.int64),
                                        np.zeros(n, dtype=np.bool_), en, ROUNDOFF)
            assert (code, k) == (code2, k2)
            nimp += k
    assert nimp > 50 and en[0] == nimp and t.count[kstate.ADHESIONS] > 0
    bt, bu = kstate.by_slot(t), kstate.by_slot(u)
    for k in ("agg", "nxt", "bonds", "pos", "X", "V", "W", "L", "Q", "M"):
        assert np.array_equal(bt[k], bu[k]), k
    assert en[1] == 0 and en[2] <= ROUNDOFF


def test_members_energy_is_the_kinetic_energy():
    t, p, cand, dt = busy_tables()
    n = len(t.rad)
    members = np.arange(n, dtype=np.int64)
    ke = members_energy(t, members, n, np.zeros(n, dtype=np.bool_))
    assert math.isclose(ke, totals(t)[2], rel_tol=1e-13)
