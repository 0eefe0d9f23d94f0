"""stats.aggregate_fractions (the live Q_a, Q_b of the engine) against aggregate_stats."""
import numpy as np
import pytest

from lammps_agglom.stats import aggregate_fractions, aggregate_stats


def test_closed_form_case():
    # 10 spheres: one 4-aggregate, one dimer, four free
    agg = np.array([0, 0, 0, 0, 5, 5, 6, 7, 8, 9])
    assert aggregate_fractions(agg) == (0.6, 0.4, 6)
    assert aggregate_fractions(sizes=[0, 4, 0, 2, 1, 1, 1, 1]) == (0.6, 0.4, 6)
    assert aggregate_fractions(np.arange(5)) == (0.0, 0.0, 5)  # all free: Q_b = 0
    assert aggregate_fractions(bodies=[2, 4], n_s=10) == (0.6, 0.4, 6)
    assert aggregate_fractions(bodies=[], n_s=5) == (0.0, 0.0, 5)


def test_fractions_equal_sorted_stats_from_ids_and_from_sizes():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 500))
        agg = rng.integers(0, max(1, n // int(rng.integers(1, 5))), size=n)
        st = aggregate_stats(agg)
        sizes = np.bincount(agg, minlength=n + 3)
        rng.shuffle(sizes)  # the engine's slot order, with unused slots
        assert aggregate_fractions(agg) == (st.Q_a, st.Q_b, st.n_aggregates)
        assert aggregate_fractions(sizes=sizes) == (st.Q_a, st.Q_b, st.n_aggregates)
        # the decomposed run's: the bodies' sizes (>= 2 spheres) and N_s
        assert aggregate_fractions(bodies=sizes[sizes >= 2], n_s=n) == \
            (st.Q_a, st.Q_b, st.n_aggregates)


def test_no_spheres_is_an_error():
    with pytest.raises(ValueError):
        aggregate_fractions(sizes=[0, 0])
