"""Vectorised particle world with the paper's second-order point-mass dynamics.

Per step, for every agent at once (arrays with a leading agent axis, shape ``(N, d)``, d = 2 or 3)::

    u <- clip(u, -1, 1)                               # actions in [-1, 1]^d
    v <- (1 - DAMPING) v + (SENSITIVITY u / MASS) DT  # = 0.75 v + 0.5 u
    p <- p + DT v                                     # velocity first, then position

Agents never collide physically: collisions only enter a task's reward. Non-finite actions are
treated as zero (NaN) or as the bound (+-inf), so one bad action cannot poison the state.
"""

from __future__ import annotations

import numpy as np

DT = 0.1
DAMPING = 0.25
MASS = 1.0
SENSITIVITY = 5.0


def integrate(
    positions_ND: np.ndarray, velocities_ND: np.ndarray, actions_ND: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One step of the dynamics; returns new (positions, velocities), inputs untouched."""
    # NaN -> 0, then into [-1, 1] (+-inf to the bound): the values of nan_to_num + clip in four ufunc calls, without
    # their Python wrappers (~40 µs a step for the env server, which steps on every agent's critical path)
    actions_ND = np.minimum(np.maximum(np.where(np.isnan(actions_ND), 0.0, actions_ND), -1.0), 1.0)
    velocities_ND = (1.0 - DAMPING) * velocities_ND + (SENSITIVITY * actions_ND / MASS) * DT
    return positions_ND + DT * velocities_ND, velocities_ND


class ParticleWorld:
    """Positions and velocities of N point masses in d dimensions (float64)."""

    def __init__(self, n_agents: int, dim: int) -> None:
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        self.n_agents = n_agents
        self.dim = dim
        self.positions = np.zeros((n_agents, dim))
        self.velocities = np.zeros((n_agents, dim))

    def step(self, actions_ND: np.ndarray) -> None:
        """Advance one step with actions of shape (N, d)."""
        actions_ND = np.asarray(actions_ND, dtype=np.float64)
        if actions_ND.shape != self.positions.shape:
            raise ValueError(f"actions must have shape {self.positions.shape}, got {actions_ND.shape}")
        self.positions, self.velocities = integrate(self.positions, self.velocities, actions_ND)
