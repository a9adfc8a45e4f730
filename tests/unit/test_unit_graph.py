"""Communication graphs G_k and the Metropolis weights (52) on hand-built graphs."""

import numpy as np
import pytest

from swarm_consensus.graph import metropolis_weights, n_links, neighbours_of, sample_graph


def _adj(n, edges):
    adj = np.zeros((n, n), bool)
    for i, j in edges:
        adj[i, j] = adj[j, i] = True
    return adj


PATH4 = _adj(4, [(0, 1), (1, 2), (2, 3)])
STAR4 = _adj(4, [(0, 1), (0, 2), (0, 3)])


def _check_doubly_stochastic_symmetric(w, adj):
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=1e-12)
    np.testing.assert_array_equal(w, w.T)
    off = ~adj & ~np.eye(len(adj), dtype=bool)
    assert (w[off] == 0).all()
    assert (w >= 0).all()


def test_metropolis_weights_path_graph():
    w = metropolis_weights(PATH4)
    # degrees [1, 2, 2, 1]: every link touches a degree-2 node -> 1/(1+2) = 1/3
    # w00 = 1 - 1/3 = 2/3, w11 = 1 - 2/3 = 1/3, w22 = 1/3, w33 = 2/3
    third = 1 / 3
    expected = np.array([[2 * third, third, 0, 0],
                         [third, third, third, 0],
                         [0, third, third, third],
                         [0, 0, third, 2 * third]])
    np.testing.assert_allclose(w, expected, atol=1e-12)
    _check_doubly_stochastic_symmetric(w, PATH4)


def test_metropolis_weights_star_graph():
    w = metropolis_weights(STAR4)
    # degrees [3, 1, 1, 1]: each link 1/(1+3) = 1/4; centre 1 - 3/4 = 1/4; leaves 1 - 1/4 = 3/4
    expected = np.array([[0.25, 0.25, 0.25, 0.25],
                         [0.25, 0.75, 0.0, 0.0],
                         [0.25, 0.0, 0.75, 0.0],
                         [0.25, 0.0, 0.0, 0.75]])
    np.testing.assert_allclose(w, expected, atol=1e-12)
    _check_doubly_stochastic_symmetric(w, STAR4)


def test_metropolis_weights_empty_graph_is_identity():
    np.testing.assert_array_equal(metropolis_weights(np.zeros((3, 3), bool)), np.eye(3))


def test_metropolis_weights_of_random_graphs_are_doubly_stochastic():
    for k in range(20):
        adj = sample_graph(10, k, seed=3)
        _check_doubly_stochastic_symmetric(metropolis_weights(adj), adj)


def test_n_links_paper_value():
    # 0.4 * 10 * 9 / 2 = 18 ; 1.0 * 45 = 45 ; 0 of anything = 0
    assert n_links(10, 0.4) == 18
    assert n_links(10, 1.0) == 45
    assert n_links(5, 0.0) == 0


def test_sample_graph_random_has_18_links_symmetric_no_self_loops():
    for k in range(10):
        adj = sample_graph(10, k, seed=0)
        assert adj.shape == (10, 10) and adj.dtype == bool
        assert int(np.triu(adj, 1).sum()) == 18
        assert int(adj.sum()) == 36
        np.testing.assert_array_equal(adj, adj.T)
        assert not adj.diagonal().any()


def test_sample_graph_is_a_pure_function_of_seed_and_round():
    np.testing.assert_array_equal(sample_graph(10, 7, seed=5), sample_graph(10, 7, seed=5))
    graphs = [sample_graph(10, k, seed=5) for k in range(6)]
    distinct = {g.tobytes() for g in graphs}
    assert len(distinct) == 6
    assert not np.array_equal(sample_graph(10, 7, seed=5), sample_graph(10, 7, seed=6))


def test_sample_graph_all_and_none_modes():
    full = sample_graph(6, 0, seed=0, mode="all")
    np.testing.assert_array_equal(full, ~np.eye(6, dtype=bool))
    assert int(np.triu(full, 1).sum()) == 15  # 6*5/2
    assert not sample_graph(6, 0, seed=0, mode="none").any()


def test_sample_graph_unknown_mode_raises():
    with pytest.raises(ValueError, match="ring"):
        sample_graph(4, 0, seed=0, mode="ring")


def test_link_failure_rate_one_removes_every_link():
    for mode in ("random", "all"):
        for k in range(5):
            assert not sample_graph(10, k, seed=1, mode=mode, link_failure_rate=1.0).any()


def test_link_failures_only_remove_links_at_about_the_given_rate():
    kept = 0
    for k in range(200):
        intact = sample_graph(10, k, seed=2)
        failed = sample_graph(10, k, seed=2, link_failure_rate=0.5)
        assert not (failed & ~intact).any()  # the same draw, then some links dropped
        np.testing.assert_array_equal(failed, failed.T)
        kept += int(np.triu(failed, 1).sum())
    # 200 rounds * 18 links = 3600 trials at p = 0.5: mean 1800, sd 30
    assert 1650 < kept < 1950


def test_neighbours_of_path_graph():
    w = metropolis_weights(PATH4)
    nbrs, weights, self_w = neighbours_of(PATH4, w, 1)
    assert nbrs == [0, 2]
    np.testing.assert_allclose(weights, [1 / 3, 1 / 3])
    assert self_w == pytest.approx(1 / 3)
    assert weights.dtype == np.float64
    nbrs, weights, self_w = neighbours_of(PATH4, w, 3)
    assert nbrs == [2] and self_w == pytest.approx(2 / 3)
    np.testing.assert_allclose(weights, [1 / 3])


def test_neighbours_of_isolated_agent():
    adj = _adj(3, [(0, 1)])
    nbrs, weights, self_w = neighbours_of(adj, metropolis_weights(adj), 2)
    assert nbrs == [] and weights.shape == (0,) and self_w == 1.0
