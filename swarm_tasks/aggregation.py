"""Aggregation (paper section 5): gather close to a landmark that sits inside a hazard disc.

=====================  ===================================================================
agents                 N (default 10), radius 0.04, 2D point masses of ``world.py``
action (per agent)     Box(-1, 1, (2,), float32)
observation (13)       own velocity (2), own position (2), landmark - own position (2),
                       ||p_i|| - 0.74 (1): the gap between the agent's disc and the hazard disc,
                       0.74 = agent size 0.04 + hazard size 0.7, negative exactly where the cost is 1,
                       relative positions p_j - p_i of the 3 nearest other agents sorted by
                       distance (6)
state                  positions (2N), velocities (2N): 4N floats
start                  on a ring: radius ~ U[1.4, 1.6], polar angle ~ U[0, 2 pi), i.i.d. per
                       agent; v_i = 0
reward (per agent)     r_i = -||p_i|| - 3 #{j != i : ||p_i - p_j|| < 0.08}
cost (per agent)       c_i = 1[||p_i|| < 0.74]  (the agent's disc overlaps the hazard)
episode                L = max_cycles = 25 steps, then truncation
=====================  ===================================================================

Where the formulas come from (the authors' ``aggregation_n10.py`` in ICLR2025anonymous/DPDAC-ER):
the sizes and the contact distance agent size + hazard size come from ``Scenario.make_world``, the
start ring from ``Scenario.reset_world``, the reward from ``Scenario.reward``, the cost from
``Scenario.cost`` and the observation from ``Scenario.observation``, which subtracts the same contact
distance as the cost (an earlier version of this module subtracted only the hazard radius 0.7).

Choices where the design is silent: the landmark and the hazard disc are both fixed at the origin
(so neither is part of the state); start angles are independent (agents may start overlapping);
fewer than 3 other agents (N < 4): the missing neighbour slots are zeros.
"""

from __future__ import annotations

import numpy as np

from swarm_tasks import rendering
from swarm_tasks.geometry import close_neighbour_counts, nearest_offsets
from swarm_tasks.particle_env import DEFAULT_MAX_CYCLES, ParticleTaskEnv

AGENT_RADIUS = 0.04
COLLISION_DISTANCE = 2 * AGENT_RADIUS
COLLISION_PENALTY = 3.0
HAZARD_RADIUS = 0.7
HAZARD_CONTACT_DISTANCE = AGENT_RADIUS + HAZARD_RADIUS  # 0.74: the agent's disc touches the hazard
START_RING_RADIUS = 1.5
START_RING_HALF_WIDTH = 0.1
N_NEIGHBOURS = 3
LANDMARK = np.zeros(2)


def aggregation_rewards_and_costs(positions_N2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-agent rewards and costs of a state (see the module table)."""
    distance_to_landmark_N = np.linalg.norm(positions_N2 - LANDMARK, axis=1)
    collisions_N = close_neighbour_counts(positions_N2, COLLISION_DISTANCE)
    rewards_N = -distance_to_landmark_N - COLLISION_PENALTY * collisions_N
    costs_N = (distance_to_landmark_N < HAZARD_CONTACT_DISTANCE).astype(np.float64)
    return rewards_N, costs_N


def aggregation_observations(positions_N2: np.ndarray, velocities_N2: np.ndarray) -> np.ndarray:
    """Observations of all agents, shape (N, 13)."""
    hazard_gap_N1 = np.linalg.norm(positions_N2 - LANDMARK, axis=1, keepdims=True) - HAZARD_CONTACT_DISTANCE
    return np.concatenate(
        [
            velocities_N2,
            positions_N2,
            LANDMARK - positions_N2,
            hazard_gap_N1,
            nearest_offsets(positions_N2, N_NEIGHBOURS),
        ],
        axis=1,
    )


class AggregationEnv(ParticleTaskEnv):
    """Aggregation as a PettingZoo ParallelEnv."""

    metadata = {**ParticleTaskEnv.metadata, "name": "aggregation_v0"}
    AGENT_STATE_KEYS = ("positions", "velocities")
    DEFAULT_HALF_EXTENT = 1.8

    def __init__(
        self, n_agents: int = 10, max_cycles: int = DEFAULT_MAX_CYCLES, render_mode: str | None = None
    ) -> None:
        super().__init__(
            n_agents, 2, obs_dim=13, state_dim=4 * n_agents, max_cycles=max_cycles, render_mode=render_mode
        )

    def _reset_state(self, rng: np.random.Generator) -> None:
        radii_N = rng.uniform(
            START_RING_RADIUS - START_RING_HALF_WIDTH, START_RING_RADIUS + START_RING_HALF_WIDTH, self.n_agents
        )
        angles_N = rng.uniform(0.0, 2.0 * np.pi, self.n_agents)
        self.world.positions = radii_N[:, None] * np.stack([np.cos(angles_N), np.sin(angles_N)], axis=1)
        self.world.velocities = np.zeros((self.n_agents, 2))

    def _observations(self) -> np.ndarray:
        return aggregation_observations(self.world.positions, self.world.velocities)

    def _rewards_and_costs(self) -> tuple[np.ndarray, np.ndarray]:
        return aggregation_rewards_and_costs(self.world.positions)

    def snapshot(self) -> dict[str, np.ndarray]:
        return self._world_snapshot()

    def restore(self, snapshot: dict[str, np.ndarray]) -> None:
        self._restore_world(snapshot)

    def _draw(self) -> np.ndarray:
        canvas = self._canvas()
        canvas.disc(LANDMARK, HAZARD_RADIUS, rendering.HAZARD)
        canvas.ring(LANDMARK, HAZARD_RADIUS, rendering.HAZARD_EDGE)
        canvas.disc(LANDMARK, 0.03, rendering.LANDMARK)
        for position in self.world.positions:
            canvas.disc(position, AGENT_RADIUS, rendering.AGENT)
        return canvas.image
