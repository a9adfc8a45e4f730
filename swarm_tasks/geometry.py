"""Pairwise geometry shared by the particle tasks: sorted neighbour offsets and close-pair counts.

Both are permutation preserving (Definition 1 (iii)): neighbours are sorted by distance and ties are
broken by the offset vector itself, never by agent index, so the result depends only on where the
other agents are, not on how they are numbered.
"""

from __future__ import annotations

import numpy as np


_last_state: tuple = ()   # (key of the positions, offsets, distances) of the last call


def _pairwise(positions_ND: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """offsets[i, j] = p_j - p_i, shape (N, N, d), and distances ||p_j - p_i|| with inf for j == i (read-only).

    A task's reward and its observations both need them for the same state, one after the other: the last result
    is kept and given again for positions equal in shape, dtype and every byte."""
    global _last_state
    key = (positions_ND.shape, positions_ND.dtype.str, positions_ND.tobytes())
    last = _last_state   # one read: another thread may replace it meanwhile
    if last and last[0] == key:
        return last[1], last[2]
    offsets_NND = positions_ND[None, :, :] - positions_ND[:, None, :]
    distances_NN = np.sqrt(np.add.reduce(offsets_NND * offsets_NND, axis=-1))
    distances_NN.flat[:: len(distances_NN) + 1] = np.inf  # an agent is never its own neighbour
    offsets_NND.flags.writeable = distances_NN.flags.writeable = False
    _last_state = (key, offsets_NND, distances_NN)
    return offsets_NND, distances_NN


def nearest_offsets(positions_ND: np.ndarray, k: int) -> np.ndarray:
    """Relative positions p_j - p_i of each agent's k nearest other agents, flattened to (N, k*d).

    Sorted by distance, ties broken lexicographically by the offset; zero-padded when N - 1 < k.
    """
    n_agents, dim = positions_ND.shape
    offsets, distances = _pairwise(positions_ND)
    # np.lexsort sorts by its last key first: distance, then x, then y (, then z).
    sort_keys = [offsets[..., axis] for axis in reversed(range(dim))] + [distances]
    order = np.lexsort(sort_keys, axis=-1)[:, : min(k, n_agents - 1)]
    nearest = offsets[np.arange(n_agents)[:, None], order]   # (N, k, d), as take_along_axis gives it
    if nearest.shape[1] == k:
        return nearest.reshape(n_agents, k * dim)
    padded = np.zeros((n_agents, k, dim))
    padded[:, : nearest.shape[1]] = nearest
    return padded.reshape(n_agents, k * dim)


def close_neighbour_counts(positions_ND: np.ndarray, threshold: float) -> np.ndarray:
    """#{j != i : ||p_i - p_j|| < threshold} for every agent i, shape (N,)."""
    return np.count_nonzero(_pairwise(positions_ND)[1] < threshold, axis=1)
