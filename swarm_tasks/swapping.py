"""Swapping (paper section 5): agents on a circle swap to the opposite side without speeding.

=====================  ===================================================================
agents                 N (default 10), radius 0.06, 2D point masses of ``world.py``
action (per agent)     Box(-1, 1, (2,), float32)
observation (18)       goal - own position (2), ||goal - own position|| (1), own velocity (2),
                       own position (2), relative positions p_j - p_i of the 5 nearest other
                       agents sorted by distance (10), own speed ||v_i|| (1)
state                  positions (2N), velocities (2N), goals (2N): 6N floats
start                  N evenly spaced slots at polar angles theta_k = theta_0 + s 2 pi k / N,
                       theta_0 ~ U[0, 2 pi), direction s = +-1 with probability 1/2; agent i
                       starts at radius ~ U[0.75, 0.85] on slot i with v_i = 0; its goal is the
                       point of slot (i + floor(N/2)) mod N at radius 0.8 plus U[-0.05, 0.05]^2
reward (per agent)     r_i = -||p_i - g_i|| - #{j != i : ||p_i - p_j|| < 0.12}
cost (per agent)       c_i = 1[||v_i|| > 1.1]
episode                L = max_cycles = 25 steps, then truncation
=====================  ===================================================================

Choices where the design is silent: the start noise (+-0.05) is radial, the goal noise is a
uniform box around the slot point; for odd N the goal slot is i + floor(N/2), which is why the
random direction matters there; fewer than 5 other agents (N < 6): the missing neighbour slots
are zeros. Goals are part of the state and are permuted with their agents.
"""

from __future__ import annotations

import numpy as np

from swarm_tasks import rendering
from swarm_tasks.geometry import close_neighbour_counts, nearest_offsets
from swarm_tasks.particle_env import DEFAULT_MAX_CYCLES, ParticleTaskEnv

AGENT_RADIUS = 0.06
COLLISION_DISTANCE = 2 * AGENT_RADIUS
SPEED_LIMIT = 1.1
CIRCLE_RADIUS = 0.8
START_NOISE = 0.05
GOAL_NOISE = 0.05
N_NEIGHBOURS = 5


def swapping_rewards_and_costs(
    positions_N2: np.ndarray, velocities_N2: np.ndarray, goals_N2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-agent rewards and costs of a state (see the module table)."""
    distance_to_goal_N = np.linalg.norm(positions_N2 - goals_N2, axis=1)
    collisions_N = close_neighbour_counts(positions_N2, COLLISION_DISTANCE)
    rewards_N = -distance_to_goal_N - collisions_N
    costs_N = (np.linalg.norm(velocities_N2, axis=1) > SPEED_LIMIT).astype(np.float64)
    return rewards_N, costs_N


def swapping_observations(
    positions_N2: np.ndarray, velocities_N2: np.ndarray, goals_N2: np.ndarray
) -> np.ndarray:
    """Observations of all agents, shape (N, 18)."""
    goal_offset_N2 = goals_N2 - positions_N2
    return np.concatenate(
        [
            goal_offset_N2,
            np.linalg.norm(goal_offset_N2, axis=1, keepdims=True),
            velocities_N2,
            positions_N2,
            nearest_offsets(positions_N2, N_NEIGHBOURS),
            np.linalg.norm(velocities_N2, axis=1, keepdims=True),
        ],
        axis=1,
    )


class SwappingEnv(ParticleTaskEnv):
    """Swapping as a PettingZoo ParallelEnv."""

    metadata = {**ParticleTaskEnv.metadata, "name": "swapping_v0"}
    AGENT_STATE_KEYS = ("positions", "velocities", "goals")
    DEFAULT_HALF_EXTENT = 1.2

    def __init__(
        self, n_agents: int = 10, max_cycles: int = DEFAULT_MAX_CYCLES, render_mode: str | None = None
    ) -> None:
        super().__init__(
            n_agents, 2, obs_dim=18, state_dim=6 * n_agents, max_cycles=max_cycles, render_mode=render_mode
        )
        self.goals = np.zeros((n_agents, 2))

    def _reset_state(self, rng: np.random.Generator) -> None:
        n = self.n_agents
        direction = rng.choice([-1.0, 1.0])
        slot_angles_N = rng.uniform(0.0, 2.0 * np.pi) + direction * 2.0 * np.pi * np.arange(n) / n
        unit_N2 = np.stack([np.cos(slot_angles_N), np.sin(slot_angles_N)], axis=1)
        radii_N = rng.uniform(CIRCLE_RADIUS - START_NOISE, CIRCLE_RADIUS + START_NOISE, n)
        self.world.positions = radii_N[:, None] * unit_N2
        self.world.velocities = np.zeros((n, 2))
        goal_slots_N = (np.arange(n) + n // 2) % n
        self.goals = CIRCLE_RADIUS * unit_N2[goal_slots_N] + rng.uniform(-GOAL_NOISE, GOAL_NOISE, (n, 2))

    def _observations(self) -> np.ndarray:
        return swapping_observations(self.world.positions, self.world.velocities, self.goals)

    def _rewards_and_costs(self) -> tuple[np.ndarray, np.ndarray]:
        return swapping_rewards_and_costs(self.world.positions, self.world.velocities, self.goals)

    def snapshot(self) -> dict[str, np.ndarray]:
        return {**self._world_snapshot(), "goals": self.goals.copy()}

    def restore(self, snapshot: dict[str, np.ndarray]) -> None:
        self._restore_world(snapshot)
        self.goals = self._agent_array(snapshot["goals"])

    def _draw(self) -> np.ndarray:
        canvas = self._canvas()
        canvas.ring(np.zeros(2), CIRCLE_RADIUS, rendering.ACTION_ZERO, width_px=1)
        for goal in self.goals:
            canvas.cross(goal, AGENT_RADIUS, rendering.GOAL)
        speeds_N = np.linalg.norm(self.world.velocities, axis=1)
        for position, speed in zip(self.world.positions, speeds_N):
            colour = rendering.HAZARD_EDGE if speed > SPEED_LIMIT else rendering.AGENT
            canvas.disc(position, AGENT_RADIUS, colour)
        return canvas.image
