"""Communication graphs of the consensus rounds and their Metropolis weights (52). Pure: arrays and an explicit seed.

A graph is a symmetric boolean adjacency matrix with an empty diagonal. ``sample_graph`` is a pure function
of (n, round, seed), so any process, or a restarted topology service, gets the same G_k.
"""
from __future__ import annotations

import numpy as np

GRAPH_MODES = ("random", "all", "none")


def n_links(n_agents: int, density: float) -> int:
    """Links in a random graph: ``density`` of all n(n-1)/2 (0.4 of 45 = 18 for n = 10, as in the paper)."""
    return int(round(density * n_agents * (n_agents - 1) / 2))


def sample_graph(n_agents: int, round_k: int, seed: int, mode: str = "random", density: float = 0.4,
                 link_failure_rate: float = 0.0) -> np.ndarray:
    """G_k: ``n_links`` distinct links drawn uniformly (mode 'random'), every link ('all') or none ('none');
    then each link fails independently with probability ``link_failure_rate``."""
    if mode not in GRAPH_MODES:
        raise ValueError(f"graph mode {mode!r} not in {GRAPH_MODES}")
    rng = np.random.default_rng([seed, round_k])
    adj = np.zeros((n_agents, n_agents), dtype=bool)
    iu, ju = np.triu_indices(n_agents, k=1)
    if mode == "all":
        chosen = np.arange(len(iu))
    elif mode == "random":
        chosen = rng.choice(len(iu), size=n_links(n_agents, density), replace=False)
    else:
        chosen = np.arange(0)
    if link_failure_rate > 0 and len(chosen):
        chosen = chosen[rng.random(len(chosen)) >= link_failure_rate]
    adj[iu[chosen], ju[chosen]] = True
    return adj | adj.T


def metropolis_weights(adj: np.ndarray) -> np.ndarray:
    """Equation (52): w(i,j) = 1 / (1 + max(d_i, d_j)) on links, w(i,i) = 1 - sum_j w(i,j), 0 elsewhere.

    The result is symmetric and doubly stochastic, so consensus preserves the network average."""
    adj = np.asarray(adj, dtype=bool)
    deg = adj.sum(axis=1)
    w = np.where(adj, 1.0 / (1.0 + np.maximum(deg[:, None], deg[None, :])), 0.0)
    np.fill_diagonal(w, 1.0 - w.sum(axis=1))
    return w


def neighbours_of(adj: np.ndarray, weights: np.ndarray, agent: int) -> tuple[list[int], np.ndarray, float]:
    """Agent's neighbour list, the weights on those links, and its self weight."""
    nbrs = [int(j) for j in np.flatnonzero(adj[agent])]
    return nbrs, weights[agent, nbrs].astype(np.float64), float(weights[agent, agent])
