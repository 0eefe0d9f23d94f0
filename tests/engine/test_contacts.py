"""The near-pair list (contacts.NearPairs) on a busy scene, without LAMMPS: it sees every
contact that the full candidate list sees, in the same order; the merge of the ranks' touching
pairs; LAMMPS's pairs made the sorted unique candidates."""
import numpy as np
import pytest

from lammps_agglom.engine import state as kstate
from lammps_agglom.engine.contacts import NearPairs, merge_pair_runs, minimum_image, touching
from lammps_agglom.engine.flight import advance
from lammps_agglom.engine.step import resolve_contacts

from helpers import busy_tables


def test_near_pairs_see_every_contact_while_the_bound_holds():
    """contacts.NearPairs as the LAMMPS layer drives it: advance's bound on the distance a sphere
    moved is never below the true largest move, and touching on the pairs NearPairs gives
    finds exactly the pairs, in the same order, that touching on all candidates finds; through
    impacts, merges and splits, with the list made again whenever the summed bound demands."""
    t, p, cand, dt = busy_tables()
    n = len(t.rad)
    near = NearPairs(0.2 * t.rad.max())
    near.new_candidates(len(cand))
    buf = np.zeros_like(cand)
    ref = np.zeros_like(cand)
    builds, reused, sizes, d, sh = 0, 0, [], np.empty(3), np.empty(3, dtype=np.int64)
    for step in range(300):
        before = t.pos.copy()
        moved = advance(t, dt)
        true_move = 0.0
        for s in range(n):
            d[:] = t.pos[s] - before[s]
            minimum_image(d, t.box, sh)
            true_move = max(true_move, float(np.linalg.norm(d)))
        assert moved >= true_move * (1 - 1e-12)
        near.moved(moved)
        had = near.n
        pairs = near.pairs(t, cand)
        if near.n >= 0:
            builds += near.drift == 0.0
            reused += near.drift > 0.0 and had >= 0
            sizes.append(near.n)
        m = touching(t, pairs, buf)
        m_ref = touching(t, cand, ref)
        assert m == m_ref and np.array_equal(buf[:m], ref[:m]), step
        if m:
            code, _, _ = resolve_contacts(t, buf, m, p, np.zeros(n, dtype=np.bool_),
                                          np.zeros((1, 6)), 0)
            assert code == 0
    assert t.count[kstate.ADHESIONS] > 0 and t.count[kstate.BONDS_BROKEN] > 0
    # the list was made many times, used in between, and much smaller than the candidates
    assert reused > builds > 1 and max(sizes) < len(cand) // 4


@pytest.mark.parametrize("runs", [2, 3, 8])
def test_the_ranks_pairs_merge_into_one_sorted_list_each_pair_once(runs):
    """contacts.merge_pair_runs (entry.merged_pairs at np > 1): sorted runs, some empty, some
    sharing pairs (a periodic image can put a pair on two ranks), give their sorted union."""
    rng = np.random.default_rng(runs)
    n = 5000
    parts = []
    for r in range(runs):
        i = rng.integers(0, n - 1, int(rng.integers(0, 400)) if r != 1 else 0)
        j = np.minimum(i + rng.integers(1, 50, len(i)), n - 1)
        parts.append(np.unique(np.stack([i, j], axis=1), axis=0).reshape(-1, 2))
    parts[-1] = np.unique(np.concatenate([parts[-1], parts[0][::3]]), axis=0)  # shared pairs
    want = np.unique(np.concatenate(parts), axis=0)
    got = merge_pair_runs(np.concatenate(parts).astype(np.int64),
                          np.cumsum([0] + [len(p) for p in parts]))
    assert np.array_equal(got, want)
    assert len(want) < sum(len(p) for p in parts)  # some pair was on two ranks


def test_candidate_pairs_are_the_sorted_unique_pairs_by_either_path():
    """candidate_pairs counts by tag where the spheres are few for the pairs and sorts the
    pairs' keys where they are many (a rank of a large box: no array of every sphere); both
    give numpy's sorted unique (i < j) pairs, repeats, both orders and i == j dropped."""
    from lammps_agglom.engine import contacts
    rng = np.random.default_rng(29)
    for trial in range(200):
        n = int(rng.integers(1, 5000)) * (1 if trial % 2 else 1000)
        m = int(rng.integers(1, 400))
        tags = rng.integers(1, n + 1, (m, 2))
        same = rng.random(m) < 0.1
        tags[same, 1] = tags[same, 0]
        tags = np.concatenate([tags, tags[: m // 3, ::-1]])  # each pair again, reversed
        lo, hi = tags.min(axis=1) - 1, tags.max(axis=1) - 1
        want = np.unique(np.stack([lo, hi], axis=1)[lo != hi], axis=0).reshape(-1, 2)
        pairs = tags.astype(np.float64)
        assert np.array_equal(contacts._unique_pairs(pairs, n), want), trial
        assert np.array_equal(contacts._unique_pair_keys(pairs), want), trial
        assert np.array_equal(contacts.candidate_pairs(pairs, n), want), trial
    assert contacts.candidate_pairs(np.zeros((0, 2)), 10).shape == (0, 2)
