"""Swapping (paper section 5): agents on a circle swap to the opposite side without speeding.

=====================  ===================================================================
agents                 N (default 10), radius 0.06, 2D point masses of ``world.py``
action (per agent)     Box(-1, 1, (2,), float32)
observation (18)       goal - own position (2), ||goal - own position|| (1), own velocity (2),
                       own position (2), relative positions p_j - p_i of the 5 nearest other
                       agents sorted by distance (10), own speed ||v_i|| (1)
state                  positions (2N), velocities (2N), goals (2N): 6N floats
start                  agent i starts at r (cos theta_i, sin theta_i) with v_i = 0, where
                       theta_i = theta_0 + s 2 pi i / N; ONE radius r ~ 0.8 + U[-0.05, 0.05] and
                       one theta_0 ~ U[-pi, pi) for all agents, direction s = +1 if u <= 0.5 else
                       -1 with u ~ U[0, 1); the goal of agent i is the start of agent
                       (i - floor(N/2)) mod N plus its own offset ~ U[-0.05, 0.05]^2
reward (per agent)     r_i = -||p_i - g_i|| - #{j != i : ||p_i - p_j|| < 0.12}
cost (per agent)       c_i = 1[||v_i|| > 1.1]
episode                L = max_cycles = 25 steps, then truncation
=====================  ===================================================================

Where the formulas come from (the authors' ``swapping_n10.py`` in ICLR2025anonymous/DPDAC-ER):
the start and the goals from ``Scenario.reset_world``, which places agent i and then gives
landmark (i + N/2) mod N, rounded down, agent i's start plus the offset, while agent j's goal is
landmark j; hence goal j = start of (j - floor(N/2)) mod N (the agent opposite j for even N; for
odd N the one floor(N/2) slots behind j). The reward is ``Scenario.reward``, the cost
``Scenario.cost`` (speed above 1.1) and the observation ``Scenario.observation``. An earlier version
of this module drew a radius per agent, put the goals on the 0.8 circle and, for odd N, took the
goal from the agent floor(N/2) slots ahead instead of behind.

Choices where the design is silent: fewer than 5 other agents (N < 6): the missing neighbour slots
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
        # in the authors' order: one radius, one rotation, one direction for the whole team
        radius = CIRCLE_RADIUS + rng.uniform(-START_NOISE, START_NOISE)
        first_angle = rng.uniform(-np.pi, np.pi)
        direction = 1.0 if rng.uniform(0.0, 1.0) <= 0.5 else -1.0
        angles_N = first_angle + direction * 2.0 * np.pi * np.arange(n) / n
        self.world.positions = radius * np.stack([np.cos(angles_N), np.sin(angles_N)], axis=1)
        self.world.velocities = np.zeros((n, 2))
        # goal of agent i: the start of agent (i - floor(N/2)) mod N, plus a uniform offset each
        source_agents_N = (np.arange(n) - n // 2) % n
        self.goals = self.world.positions[source_agents_N] + rng.uniform(-GOAL_NOISE, GOAL_NOISE, (n, 2))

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
