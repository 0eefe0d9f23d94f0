"""The compiled hot path (lammps_agglom.engine) against the reference pure core
(lammps_agglom.impact.resolve_impact and lammps_agglom.aggregates.collide): same outcome
(rebound or adhesion, bonds broken, resulting aggregates) and the same post-impact rigid
motions to round-off, on random pairs of aggregates of 1-8 spheres."""
import ast
import zlib
from pathlib import Path

import numpy as np
import pytest

from lammps_agglom import aggregates as ref
from lammps_agglom.engine import params, state
from lammps_agglom.engine.flight import advance, kinetic_totals, totals
from lammps_agglom.engine.step import resolve_contacts
from lammps_agglom.engine.topology import sym_eig3
from lammps_agglom.impact import Material
from lammps_agglom.testing import ISOLATED_BOX as BOX
from lammps_agglom.testing import tables_of


def run_kernel(t, i, j, material, **opts):
    p = params.pack_params(material, **opts)
    n = len(t.rad)
    contacts = np.array([[min(i, j), max(i, j)]], dtype=np.int64)
    log = np.zeros((1, 6))
    code, nimp, nlog = resolve_contacts(t, contacts, 1, p, np.zeros(n, dtype=np.bool_), log,
                                        1)
    assert code == 0
    return nimp, log[0]


@pytest.mark.parametrize("mode", ["head-on", "glancing", "random"])
@pytest.mark.parametrize("mu", [0.0, 0.3, 1.0, 2.0])
def test_kernel_equals_reference_collide(mode, mu):
    # a fixed seed per case (hash() of a tuple changes between processes)
    rng = np.random.default_rng(zlib.crc32(f"{mode}/{mu}".encode()))
    material = Material(mu=mu)
    counts = dict(adhered=0, rebound=0, broke=0)
    for trial in range(150):
        speed = rng.choice([1.0, 3.0, 8.0, 20.0])
        A, B, i, j = ref.random_contact_pair(rng, speed, mode=mode)
        col = ref.collide(A, B, i, j, material)
        t = tables_of([A, B])
        P0, L0, ke0, _, pscale = totals(t)
        nimp, row = run_kernel(t, i, j, material)
        if col.impact is None:
            assert nimp == 0
            continue
        assert nimp == 1
        assert (row[2] == 2) == col.adhered
        assert row[3] == pytest.approx(col.impact.e, rel=1e-9, abs=1e-12)
        assert t.count[state.BONDS_BROKEN] == col.bonds_broken
        counts["adhered"] += col.adhered
        counts["rebound"] += col.rebound
        counts["broke"] += col.bonds_broken > 0
        for agg in col.aggregates:
            # the engine's slot of this aggregate: its id is the tag of one of its spheres
            # (docs/model.md section 1), not necessarily the smallest
            root = int(t.agg[int(np.min(agg.ids))])
            members = np.flatnonzero(t.agg == root)
            assert sorted(members) == sorted(int(x) for x in agg.ids)
            assert root in members
            vs = max(np.linalg.norm(agg.body.velocity), speed)
            np.testing.assert_allclose(t.V[root], agg.body.velocity, rtol=0, atol=1e-11 * vs)
            ws = vs / 1e-4 + np.linalg.norm(agg.body.omega)
            np.testing.assert_allclose(t.W[root], agg.body.omega, rtol=0, atol=1e-10 * ws)
        P1, L1, ke1, _, _ = totals(t)
        # round-off: a split's V + W x d sums terms up to ~100x |V| (seen: 1.1e-13 pscale)
        np.testing.assert_allclose(P1, P0, rtol=0, atol=1e-12 * pscale)
        lsc = pscale * BOX + np.abs(L0).sum()
        np.testing.assert_allclose(L1, L0, rtol=0, atol=1e-13 * lsc)
        assert ke1 <= ke0 * (1 + 1e-12)
    assert counts["adhered"] > 0 and counts["rebound"] > 0 and counts["broke"] > 0, counts


def test_free_flight_conserves_momenta_and_keeps_body_rigid():
    rng = np.random.default_rng(7)
    A = ref.random_cluster(rng, 7, velocity=rng.normal(size=3), omega=rng.normal(size=3) * 1e4)
    t = tables_of([A])
    d0 = np.linalg.norm(t.pos[:, None] - t.pos[None], axis=2)
    P0, L0, ke0, _, _ = totals(t)
    for _ in range(2000):
        advance(t, 1e-7)
    P1, L1, ke1, _, _ = totals(t)
    d1 = np.linalg.norm(t.pos[:, None] - t.pos[None], axis=2)
    np.testing.assert_allclose(d1, d0, rtol=0, atol=1e-12 * d0.max())
    np.testing.assert_allclose(P1, P0, rtol=1e-14, atol=1e-20)
    np.testing.assert_allclose(L1, L0, rtol=1e-12, atol=1e-25)
    assert abs(ke1 - ke0) <= 1e-6 * ke0  # bounded splitting error, no drift at this dt


def test_kinetic_totals_are_totals_bit_for_bit():
    """The per-step energy test uses kinetic_totals: the same momentum, energy and mass as
    totals, to the last bit, so the stop step cannot depend on which one is called."""
    rng = np.random.default_rng(11)
    aggs, first = [], 0
    for n in rng.integers(1, 6, 40):
        aggs.append(ref.random_cluster(rng, int(n), first_id=first, velocity=rng.normal(size=3),
                                       omega=rng.normal(size=3) * 1e4))
        first += int(n)
    t = tables_of(aggs)
    t.size[3] = 0  # an unused slot, as after a merge
    P, L, ke, mt, _ = totals(t)
    Pk, kek, mtk = kinetic_totals(t)
    assert P.tobytes() == Pk.tobytes() and ke == kek and mt == mtk


def test_sym_eig3_is_exact_and_right_handed():
    rng = np.random.default_rng(3)
    for k in range(300):
        B = rng.normal(size=(3, 3))
        A = B @ B.T if k % 3 else np.diag([2.0, 2.0, 5.0])
        w, v = sym_eig3(A)
        np.testing.assert_allclose(v @ np.diag(w) @ v.T, A, atol=1e-13 * np.abs(A).max())
        np.testing.assert_allclose(v.T @ v, np.eye(3), atol=1e-14)
        assert np.linalg.det(v) > 0 and np.all(np.diff(w) >= 0)


# ----------------------------------------------------------------- kernel conventions
PACKAGE = Path(__file__).resolve().parents[2] / "lammps_agglom"


def _package_imports():
    """{module: set of package modules it imports}, module-level and function-level alike
    (relative imports resolved; `from .a import x` counts as importing a and, where x is a
    module, a.x)."""
    graph = {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
            base = parts
        else:
            base = parts[:-1]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                mod = ".".join(base[:len(base) - (node.level - 1)]
                               + (node.module.split(".") if node.module else []))
                deps.add(mod)
                deps.update(f"{mod}.{a.name}" for a in node.names)  # names may be modules
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("lammps_agglom"):
                deps.add(node.module)
                deps.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.startswith("lammps_agglom"))
        graph[".".join(parts)] = deps
    # a module's own ancestor packages are always initialised before it (`from . import x`
    # names the package only to reach its submodule x): no edge, so no false cycle
    return {m: {d for d in deps if d in graph and d != m and not m.startswith(d + ".")}
            for m, deps in graph.items()}


def test_package_has_no_import_cycle_and_the_leaves_import_nothing():
    graph = _package_imports()
    assert "lammps_agglom.engine.tables" in graph and "lammps_agglom.engine.jit" in graph
    assert graph["lammps_agglom.engine.jit"] == set()
    assert graph["lammps_agglom.engine.tables"] == {"lammps_agglom.engine.jit"}
    assert graph["lammps_agglom.engine.params"] == set()
    state = {}  # depth-first search: 1 on the current path, 2 done

    def visit(m, path):
        state[m] = 1
        for d in sorted(graph[m]):
            assert state.get(d) != 1, f"import cycle: {' -> '.join(path + [m, d])}"
            if d not in state:
                visit(d, path + [m])
        state[m] = 2
    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def test_every_kernel_takes_its_flags_from_engine_jit():
    """numba.njit appears only in engine/jit.py; every other module compiles through it."""
    users = sorted(str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py")
                   if "njit" in p.read_text() and p.name != "jit.py")
    assert users == []
    compiled = [p for p in PACKAGE.rglob("*.py") if "@kernel" in p.read_text()]
    assert len(compiled) >= 10  # the engine's modules and scene.py


def test_no_kernel_passes_a_python_constant_to_another_kernel():
    """A Python integer (or bool) passed from compiled code to a kernel is typed as that
    literal, and the kernel is compiled once more for it (engine/jit.py): the contact loop
    was compiled seven times in the suite, five since. Kernels pass jit.ZERO, ONE, TWO or
    NONE instead. Checked on the source: every call, in a kernel's or an inlined helper's
    body, of a function compiled as a kernel."""
    trees = {p: ast.parse(p.read_text()) for p in PACKAGE.rglob("*.py")}

    def compiled(node, how):
        return isinstance(node, ast.FunctionDef) and any(
            (d.id if isinstance(d, ast.Name) else getattr(d, "attr", None)) in how
            for d in node.decorator_list)
    kernels = {n.name for tree in trees.values() for n in tree.body if compiled(n, ("kernel",))}
    assert {"_resolve_contacts", "fresh_record", "restructure"} <= kernels

    def constant(a):
        if isinstance(a, ast.UnaryOp):
            a = a.operand
        return isinstance(a, ast.Constant) and isinstance(a.value, int)
    found = []
    for p, tree in trees.items():
        for fn in (n for n in tree.body if compiled(n, ("kernel", "inline"))):
            for call in ast.walk(fn):
                if (isinstance(call, ast.Call) and isinstance(call.func, ast.Name)
                        and call.func.id in kernels
                        and any(constant(a) for a in call.args + [k.value for k in call.keywords])):
                    found.append(f"{p.name}:{call.lineno} {fn.name} -> {call.func.id}")
    # the working set's copies take their direction as a bool on purpose: two small kernels
    assert [f for f in found if "-> _move" not in f] == []
