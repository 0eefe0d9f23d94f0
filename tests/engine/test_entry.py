"""The one entry into the engine (lammps_agglom.engine.entry), without LAMMPS: Work picks the
kernel from the packed parameters and the energy check, and entry.step is that kernel bit for
bit (each kind's steps on a busy scene equal the kernel called directly on a copy of the same
tables). The kinds' results differ where their algorithms do, so a dispatch to the wrong
kernel fails here."""
import ast
import copy
from pathlib import Path

import numpy as np
import pytest

from lammps_agglom.engine import entry, islands, params, prestep, state
from lammps_agglom.engine import step as kstep
from lammps_agglom.engine.contacts import touching
from lammps_agglom.engine.energy_check import resolve_checked
from lammps_agglom.engine.flight import advance, kinetic_totals
from lammps_agglom.engine.tables import empty_workspace

from helpers import busy_tables

NSTEPS = 40
# kind -> (the reading it is run under, or None; -var check_energy)
KINDS = {entry.LITERAL: (None, False), entry.READING: (("restructure", "step"), False),
         entry.PRESTEP: (("contacts", "prestep"), False), entry.CHECKED: (None, True)}


def with_reading(p, reading):
    """p with one docs/model.md section 9 reading set, as pack_params stores it."""
    p = p.copy()
    if reading is not None:
        name, value = reading
        p[params.READING_INDEX[name]] = float(params.READING_CHOICES[name].index(value))
    return p


def copied(t):
    return state.Tables(*[copy.deepcopy(a) for a in t])


def direct(kind, t, cand, buf, p, n):
    """A stepper that calls the kernel of `kind` itself, with scratch of its own: what the
    LAMMPS layer did before engine/entry.py. Returns a function of the tables' step ->
    (code, impacts, P, ke, mass, fallbacks), and the energy-check totals it keeps."""
    broken, log = np.zeros(n, dtype=np.bool_), np.zeros((1, 6))
    ws = empty_workspace(n)
    en = np.array([0.0, 0.0, -np.inf])
    members, mark = np.empty(n, dtype=np.int64), np.zeros(n, dtype=np.bool_)

    def one():
        if kind == entry.LITERAL:
            code, nimp, _, P, ke, mt = kstep.contact_step(t, cand, buf, p, broken, log, 0)
            return code, nimp, P, ke, mt, 0
        if kind == entry.READING:
            code, nimp, _, P, ke, mt = kstep.reading_contact_step(t, cand, buf, p, broken, log,
                                                                  0, ws)
            return code, nimp, P, ke, mt, 0
        if kind == entry.PRESTEP:
            code, nimp, _, P, ke, mt, nfall = prestep.contact_step(t, cand, buf, p, broken, ws)
            return code, nimp, P, ke, mt, nfall
        m = touching(t, cand, buf)
        code, nimp = resolve_checked(t, buf, m, p, broken, log, members, mark, en, 1e-12)
        if nimp:
            return (code, nimp) + tuple(kinetic_totals(t)) + (0,)
        return code, nimp, np.zeros(3), 0.0, 0.0, 0
    return one, en


def run_both(kind):
    """NSTEPS busy steps through entry.step and through the kernel called directly, from one
    state: (tables through entry, tables direct, the Work, impacts in all)."""
    t, p0, cand, dt = busy_tables()
    reading, check = KINDS[kind]
    p = with_reading(p0, reading)
    u = copied(t)
    n = len(t.rad)
    work = entry.Work(t, p, check)
    work.reserve(len(cand))
    assert work.kind == kind
    one, en = direct(kind, u, cand, np.zeros((len(cand), 2), dtype=np.int64), p, n)
    nimp = 0
    for _ in range(NSTEPS):
        advance(t, dt)
        advance(u, dt)
        got = entry.step(t, cand, work, p)
        want = one()
        assert got.code == want[0] == entry.OK
        assert (got.impacts, got.fallbacks) == (want[1], want[5])
        if got.impacts:
            assert np.array_equal(got.P, want[2]) and (got.ke, got.mass) == want[3:5]
        nimp += got.impacts
    want_t, got_u = state.by_slot(t), state.by_slot(u)
    for f in want_t:
        assert np.array_equal(want_t[f], got_u[f]), (kind, f)
    if kind == entry.CHECKED:
        assert np.array_equal(work.energy, en)
    return t, work, nimp


@pytest.fixture(scope="module")
def runs():
    return {kind: run_both(kind) for kind in KINDS}


@pytest.mark.parametrize("kind", list(KINDS))
def test_step_is_the_kernel_its_work_picked(runs, kind):
    t, work, nimp = runs[kind]
    assert nimp > 50 and t.count[state.ADHESIONS] > 0
    # only the energy check counts the impacts it checked
    assert work.energy[0] == (nimp if kind == entry.CHECKED else 0)
    assert (work.ws is not None) == (kind in (entry.READING, entry.PRESTEP))


def test_the_kinds_are_different_kernels(runs):
    """The busy scene tells the kernels apart: restructure step and contacts prestep end in
    other states than the literal rules, which the energy check replays bit for bit."""
    final = {kind: runs[kind][0] for kind in KINDS}

    def same(a, b):
        sa, sb = state.by_slot(a), state.by_slot(b)
        return all(np.array_equal(sa[f], sb[f]) for f in sa)
    assert same(final[entry.LITERAL], final[entry.CHECKED])
    assert not same(final[entry.LITERAL], final[entry.READING])
    assert not same(final[entry.LITERAL], final[entry.PRESTEP])
    assert not same(final[entry.READING], final[entry.PRESTEP])


def test_kernel_choice():
    _, p, _, _ = busy_tables()
    assert entry.kernel_of(p) == entry.LITERAL
    assert entry.kernel_of(p, check_energy=True) == entry.CHECKED
    for name in ("restructure", "stress_dt", "stress_area"):
        assert entry.kernel_of(with_reading(p, (name, params.READING_CHOICES[name][1]))) \
            == entry.READING
    pre = with_reading(p, ("contacts", "prestep"))
    assert entry.kernel_of(pre) == entry.PRESTEP
    with pytest.raises(ValueError):
        entry.kernel_of(pre, check_energy=True)


def test_energy_totals_continue_from_a_restart():
    t, p, _, _ = busy_tables()
    work = entry.Work(t, p, True, energy=[3.0, 0.0, 1e-16])
    assert work.energy.dtype == np.float64 and list(work.energy) == [3.0, 0.0, 1e-16]
    assert list(entry.Work(t, p).energy) == [0.0, 0.0, -np.inf]


@pytest.mark.parametrize("kind", list(KINDS))
def test_a_full_bond_list_is_the_code(kind):
    """A sphere with no bond slot left: the step says ERR_BONDS_FULL (the layer's message)."""
    t, p0, cand, dt = busy_tables(max_bonds=1)
    reading, check = KINDS[kind]
    p = with_reading(p0, reading)
    work = entry.Work(t, p, check)
    work.reserve(len(cand))
    for _ in range(NSTEPS):
        advance(t, dt)
        res = entry.step(t, cand, work, p)
        if res.code != entry.OK:
            break
    assert res.code == entry.ERR_BONDS_FULL


@pytest.mark.parametrize("kind", list(KINDS))
def test_warm_up_leaves_the_run_alone(kind):
    t, p0, cand, _ = busy_tables()
    reading, check = KINDS[kind]
    p = with_reading(p0, reading)
    work = entry.Work(t, p, check)
    u = copied(t)
    # the tables themselves (Work.tables, and Work.ref over the same arrays) are compared below
    before = {k: copy.deepcopy(getattr(work, k)) for k in entry.Work.__slots__
              if k not in ("tables", "ref")}
    n = len(t.rad)
    x, tag = np.zeros((n, 3)), np.arange(1, n + 1, dtype=np.int32)
    image = np.full(n, (512 << 20) | (512 << 10) | 512, dtype=np.int32)
    entry.warm_up(t, work, p, x, tag, image)
    entry.warm_up(t, work, p)
    for f in state.Tables._fields:  # warm_up touches nothing, the frame pool's rows included
        assert np.array_equal(getattr(t, f), getattr(u, f)), f
    assert work.tables is t
    for k, v in before.items():
        now = getattr(work, k)
        if k == "ws" and v is not None:
            assert all(np.array_equal(a, b) for a, b in zip(now, v)), k
        elif isinstance(v, np.ndarray):
            assert np.array_equal(now, v), k
        else:
            assert now == v, k
    assert not x.any()  # the dummy has no local atoms


# the compiled calls entry makes, by the name it imports them under
KERNELS = ("fly_ref", "apply_image_changes_ref", "contact_step_ref", "reading_contact_step_ref",
           "prestep_contact_step_ref", "resolve_step_ref", "reading_resolve_step_ref",
           "prestep_resolve_step_ref", "touching_ref", "touching_kernel", "resolve_checked",
           "kinetic_totals", "resolve_own_ref", "reading_resolve_own_ref", "apply_shares_ref",
           "resolve_logged_ref", "reading_resolve_logged_ref", "merge_pair_runs", "near_pairs",
           "candidate_pairs")
# a literal run's kernels on each path (entry.PATHS), as the driver calls them in its steps
LITERAL_PATHS = {
    entry.SERIAL: {"fly_ref", "apply_image_changes_ref", "contact_step_ref", "near_pairs",
                   "candidate_pairs"},
    entry.RANKS: {"fly_ref", "apply_image_changes_ref", "resolve_step_ref", "touching_ref",
                  "resolve_own_ref", "apply_shares_ref", "merge_pair_runs", "near_pairs",
                  "candidate_pairs"},
    entry.DECOMPOSED: {"touching_kernel", "resolve_logged_ref", "merge_pair_runs", "near_pairs",
                       "candidate_pairs"},
}


@pytest.mark.parametrize("path", [None] + list(entry.PATHS))
def test_warm_up_loads_the_kernels_of_the_path_alone(path, monkeypatch):
    """warm_up calls a path's kernels and no other path's (each resolver loaded holds about
    20 MB); without a path, every path's."""
    called = set()

    def recorder(name, f):
        def call(*a, **k):
            called.add(name)
            return f(*a, **k)
        return call

    for name in KERNELS:
        monkeypatch.setattr(entry, name, recorder(name, getattr(entry, name)))
    t, p, _, _ = busy_tables()
    work = entry.Work(t, p)
    n = len(t.rad)
    x, tag = np.zeros((n, 3)), np.arange(1, n + 1, dtype=np.int32)
    image = np.full(n, (512 << 20) | (512 << 10) | 512, dtype=np.int32)
    entry.warm_up(t, work, p, x, tag, image, path)
    want = set().union(*LITERAL_PATHS.values()) if path is None else LITERAL_PATHS[path]
    assert called == want


def test_warm_up_refuses_an_unknown_path():
    t, p, _, _ = busy_tables()
    with pytest.raises(ValueError, match="path 'serial2'"):
        entry.warm_up(t, entry.Work(t, p), p, path="serial2")


LAYER = Path(entry.__file__).resolve().parents[1] / "lammps"


def test_the_lammps_layer_steps_through_the_entry_only():
    """No module of lammps_agglom/lammps imports a contact kernel's module: the choice of
    kernel is the engine's (entry.Work)."""
    kernels = {"step", "prestep", "energy_check"}
    for path in LAYER.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                mod = node.module.split(".")
                if "engine" in mod:
                    below = mod[mod.index("engine") + 1:]
                    names = below or [a.name for a in node.names]
                    assert not kernels & set(names), (path.name, node.module)


def test_fly_is_advance_and_x_and_flags_a_nonfinite_position():
    """entry.fly through the run's reference: the same positions as advance on a copy, x =
    pos - image * box, and its flag false once one sphere's velocity is NaN (the driver's
    check of LAMMPS's x, fix.nonfinite_positions, rests on it)."""
    t, p, _, _ = busy_tables()
    u = copied(t)
    work = entry.Work(t, p)
    n = len(t.rad)
    x, tag = np.zeros((n, 3)), np.arange(1, n + 1, dtype=np.int32)[::-1].copy()
    image = np.full(n, (513 << 20) | (511 << 10) | 512, dtype=np.int32)  # (0, -1, +1) boxes
    dt = 1e-8
    moved, finite = entry.fly(t, work, dt, x, tag, image, n)
    assert finite and moved == advance(u, dt)
    assert np.array_equal(t.pos, u.pos)
    assert np.array_equal(x, u.pos[tag - 1] - np.array([0, -1, 1]) * u.box)
    t.V[t.agg[5]] = np.nan
    moved, finite = entry.fly(t, work, dt, x, tag, image, n)
    assert not finite
    with pytest.raises(ValueError, match="not the ones"):
        entry.fly(u, work, dt, x, tag, image, n)


@pytest.mark.parametrize("kind", list(KINDS))
def test_touching_per_rank_merged_then_resolved_is_step(kind):
    """What np > 1 does (fix.post_force): the candidates dealt to three "ranks" (disjoint,
    each in order, one empty, one pair held twice as periodic images can make it), each
    rank's touching pairs, merged_pairs of them, resolve: the same StepResult and the same
    tables as entry.step on all candidates, bit for bit, over busy steps."""
    t, p0, cand, dt = busy_tables()
    reading, check = KINDS[kind]
    p = with_reading(p0, reading)
    u = copied(t)
    n = len(t.rad)
    w_all, w_part = entry.Work(t, p, check), entry.Work(u, p, check)
    w_all.reserve(len(cand))
    w_part.reserve(len(cand))
    deal = np.random.default_rng(7).integers(0, 2, len(cand))  # rank 2 holds nothing
    parts = [cand[deal == r] for r in range(3)]
    parts[1] = np.concatenate([parts[1], parts[0][:1]])
    parts[1] = parts[1][np.lexsort((parts[1][:, 1], parts[1][:, 0]))]
    nimp = 0
    for _ in range(NSTEPS):
        advance(t, dt)
        advance(u, dt)
        want = entry.step(t, cand, w_all, p)
        mine = [entry.touching(u, w_part, part).copy() for part in parts]
        merged = entry.merged_pairs(mine, n)
        assert merged.shape[0] == sum(len(m) for m in mine) - (
            1 if len(mine[0]) and any((mine[1] == mine[0][0]).all(axis=1)) else 0)
        got = entry.resolve(u, merged, w_part, p)
        assert (got.code, got.impacts, got.fallbacks) == (want.code, want.impacts,
                                                          want.fallbacks)
        assert np.array_equal(got.P, want.P) and (got.ke, got.mass) == (want.ke, want.mass)
        nimp += got.impacts
    assert nimp > 50
    want_t, got_u = state.by_slot(t), state.by_slot(u)
    for f in want_t:
        assert np.array_equal(want_t[f], got_u[f]), (kind, f)


@pytest.mark.parametrize("kind,nranks,Qh", [(entry.LITERAL, 2, 2.0), (entry.LITERAL, 3, 6.0),
                                           (entry.READING, 3, 6.0)])
def test_islands_resolved_per_rank_are_resolve(kind, nranks, Qh):
    """What np > 1 does with a kernel that divides (fix.post_force): each of nranks "ranks",
    with tables of its own, resolves its islands (resolve_own), and every rank writes all
    Shares (apply_shares): every rank's StepResult and tables are resolve's on one copy, bit
    for bit, over busy steps with merges, splits and images (Tables.dL_img). Qh 6: bodies
    merge with bodies (the larger keeps its frame), and split by subtraction."""
    t, p0, cand, dt = busy_tables(Qh=Qh)
    reading, check = KINDS[kind]
    p = with_reading(p0, reading)
    w_all = entry.Work(t, p, check)
    w_all.reserve(len(cand))
    ranks = [copied(t) for _ in range(nranks)]
    works = [entry.Work(u, p, check) for u in ranks]
    assert entry.divides(t, w_all) and all(entry.divides(u, w) for u, w in zip(ranks, works))
    nimp, split_steps, crossing = 0, 0, 0
    for _ in range(NSTEPS):
        advance(t, dt)
        for u in ranks:
            advance(u, dt)
        contacts = entry.touching(t, w_all, cand).copy()
        splits = t.count[state.SPLITS]
        want = entry.resolve(t, contacts, w_all, p)
        split_steps += t.count[state.SPLITS] > splits
        shares = [entry.resolve_own(u, contacts, w, p, r, nranks)
                  for r, (u, w) in enumerate(zip(ranks, works))]
        assert len({(s.islands, s.largest) for s in shares}) == 1
        crossing += sum(s.ints[islands.H_TERMS] for s in shares)
        if shares[0].islands > 1:  # more than one rank had work
            assert sum(s.ints[islands.H_IMPACTS] > 0 for s in shares) > 1 or want.impacts < 2
        for r, (u, w) in enumerate(zip(ranks, works)):
            got = entry.apply_shares(u, w, shares, r)
            assert (got.code, got.impacts) == (want.code, want.impacts)
            assert np.array_equal(got.P, want.P) and (got.ke, got.mass) == (want.ke, want.mass)
        nimp += want.impacts
    assert nimp > 50 and split_steps > 0 and t.count[state.ADHESIONS] > 0
    if Qh > 2:
        assert t.size.max() > 4
    assert crossing > 0 and np.any(t.dL_img != 0.0)  # impacts across the periodic boundary
    want_t = state.by_slot(t)
    for u in ranks:
        got_u = state.by_slot(u)  # each rank's frames in its own pool rows: compared by slot
        for f in want_t:
            if f not in ("search", "sphere_log", "slot_log"):  # work arrays (any content)
                assert np.array_equal(want_t[f], got_u[f]), (kind, f)
        assert u.changes[2] == 0 and not u.logged.any()  # the log off and clean


def test_a_kernel_that_does_not_divide():
    t, p0, _, _ = busy_tables()
    assert not entry.divides(t, entry.Work(t, with_reading(p0, ("contacts", "prestep"))))
    assert not entry.divides(t, entry.Work(t, p0, True))
    t.audit[entry.AUDIT_ON] = 1.0
    assert not entry.divides(t, entry.Work(t, p0))
