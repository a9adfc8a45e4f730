"""Formation and Formation-3D (paper section 5 and appendix J.6): form a circle around a landmark.

=====================  ===================================================================
                       Formation (``dim=2``, "formation") / Formation-3D (``dim=3``, "formation3d")
=====================  ===================================================================
agents                 N (default 10), radius 0.05, point masses of ``world.py``
action (per agent)     Box(-1, 1, (d,), float32)
observation            4d + d + d + d + 1 floats = 15 (2D) / 22 (3D), in this order:
                       own velocity (d), own position (d), relative positions p_j - p_i of the
                       4 nearest other agents sorted by distance (4d), landmark - centroid (d),
                       ||landmark - centroid|| (1); with ``local_observation=True`` (appendix
                       J.5: no agent knows the agents' mean position) the last two are
                       landmark - p_i (d) and ||landmark - p_i|| (1)
state                  positions (N*d), velocities (N*d), landmark (d): 2Nd + d floats
start                  p_i ~ U[-0.9, 0.9]^d i.i.d., v_i = 0, landmark ~ U[-0.45, 0.45]^d
reward (shared)        r = -sum_i ||p_i - q_sigma(i)|| - #{ordered pairs (i, j), i != j,
                       ||p_i - p_j|| < 0.1}, sigma the Hungarian matching of agents to ideal
                       positions q (scipy.optimize.linear_sum_assignment)
cost (shared)          c = ||centroid - landmark|| (continuous)
episode                L = max_cycles = 25 steps, then truncation
=====================  ===================================================================

Where the formulas come from (the authors' ``formation_n10.py`` in ICLR2025anonymous/DPDAC-ER):

* Ideal positions (``Scenario.reward`` with the helper ``get_thetas``): the polar angle of every
  agent about the centroid is taken with atan2 and moved into [0, 2 pi) by adding 2 pi when it is
  negative; phi_0 is the smallest of these. The authors' fixed ring of N points at angles 2 pi k / N
  (radius 0.7) is then rotated by phi_0 and shifted to the centroid, i.e.
  q_k = centroid + 0.7 (cos(phi_0 + 2 pi k / N), sin(phi_0 + 2 pi k / N)), k = 0..N-1. So the anchor
  is the first agent met when sweeping counter-clockwise from the positive x-axis (an earlier
  version took the minimum of atan2 in (-pi, pi], i.e. swept from the negative x-axis).
* Reward and cost (``Scenario.reward`` and ``Scenario.cost``): the Hungarian sum of agent-to-ideal
  distances plus the number of ordered pairs closer than twice the agent size; the cost is the
  distance of the centroid to the landmark. Both are one number shared by all agents.
* Observation (``Scenario.observation``): own velocity, own position, the 4 nearest agents'
  offsets, landmark - centroid and its norm.

A deliberate difference: the observation at reset. The authors keep the centroid in a variable that
is zero after ``reset_world`` and is only filled in by the first reward computation, so their
step-0 observation measures the landmark from the origin, not from the centroid; from the first
step on (their env computes the reward before the observations) it is the true centroid. Here the
observation always uses the current centroid, step 0 included: the origin at step 0 is an artefact
of their caching, not part of the task, and it would make the observation depend on more than the
state.

Choices where the design is silent:

* 3D: the ideal positions lie on a horizontal circle (the xy-plane through the centroid, z offset
  0), anchored at the agent of smallest azimuth in [0, 2 pi); agents must therefore also agree on
  height. A circle keeps the 2D task's structure exactly; a sphere would need a second anchor to fix
  its rotation.
* The landmark is the target of the centroid, not of any agent, hence "landmark - centroid" in the
  observation; it does not move.
* Fewer than 4 other agents (N < 5): the missing neighbour slots are zeros.
* An agent exactly at the centroid has polar angle atan2(0, 0) = 0 (so it anchors the ring).
* Rendering is a top view; in 3D an agent's colour lightens with its height above the centroid.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from swarm_tasks import rendering
from swarm_tasks.geometry import close_neighbour_counts, nearest_offsets
from swarm_tasks.particle_env import DEFAULT_MAX_CYCLES, ParticleTaskEnv

AGENT_RADIUS = 0.05
COLLISION_DISTANCE = 2 * AGENT_RADIUS
FORMATION_RADIUS = 0.7
AGENT_START_HALF_WIDTH = 0.9
LANDMARK_START_HALF_WIDTH = 0.45
N_NEIGHBOURS = 4


def ideal_positions(positions_ND: np.ndarray, radius: float = FORMATION_RADIUS) -> np.ndarray:
    """Evenly spaced points of the formation circle, anchored at the smallest polar angle in [0, 2 pi), (N, d)."""
    n_agents, dim = positions_ND.shape
    centroid_D = centroid(positions_ND)
    relative_ND = positions_ND - centroid_D
    angles_in_minus_pi_to_pi_N = np.arctan2(relative_ND[:, 1], relative_ND[:, 0])
    # into [0, 2 pi) by adding 2 pi to negative angles, as the authors do, then the smallest
    angles_in_zero_to_two_pi_N = np.where(
        angles_in_minus_pi_to_pi_N < 0.0, angles_in_minus_pi_to_pi_N + 2.0 * np.pi, angles_in_minus_pi_to_pi_N
    )
    anchor_angle = np.minimum.reduce(angles_in_zero_to_two_pi_N)
    angles_N = anchor_angle + _ring_steps(n_agents)
    offsets_ND = np.zeros((n_agents, dim))
    offsets_ND[:, 0] = radius * np.cos(angles_N)
    offsets_ND[:, 1] = radius * np.sin(angles_N)
    return centroid_D + offsets_ND


@functools.lru_cache(maxsize=16)
def _ring_steps(n_agents: int) -> np.ndarray:
    """2 pi k / N for k = 0..N-1 (read-only: the same array every step)."""
    steps = 2.0 * np.pi * np.arange(n_agents) / n_agents
    steps.flags.writeable = False
    return steps


def centroid(positions_ND: np.ndarray) -> np.ndarray:
    """The agents' mean position: the value of ``positions_ND.mean(axis=0)`` without its Python wrappers."""
    return np.add.reduce(positions_ND, axis=0) / len(positions_ND)


def _norms(x: np.ndarray, axis: int) -> np.ndarray:
    """``np.linalg.norm(x, axis=axis)`` for a real array, the same values in two ufunc calls."""
    return np.sqrt(np.add.reduce(x * x, axis=axis))


def matched_distance(positions_ND: np.ndarray, targets_ND: np.ndarray) -> float:
    """Sum of agent-to-target distances under the optimal (Hungarian) one-to-one matching."""
    # imported here, not at the top: scipy.optimize takes ~0.7 s to import, and every process that imports
    # swarm_tasks (each env server, whatever its task) would pay it; after the first call this is a dict lookup
    from scipy.optimize import linear_sum_assignment
    distances_NN = _norms(positions_ND[:, None, :] - targets_ND[None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(distances_NN)
    return float(distances_NN[rows, cols].sum())


def formation_reward_and_cost(positions_ND: np.ndarray, landmark_D: np.ndarray) -> tuple[float, float]:
    """The shared reward and the shared cost of a state (see the module table)."""
    shape_error = matched_distance(positions_ND, ideal_positions(positions_ND))
    colliding_ordered_pairs = int(close_neighbour_counts(positions_ND, COLLISION_DISTANCE).sum())
    gap_D = centroid(positions_ND) - landmark_D
    cost = math.sqrt(gap_D.dot(gap_D))   # np.linalg.norm of a vector, without its wrappers
    return -shape_error - colliding_ordered_pairs, cost


def formation_observations(
    positions_ND: np.ndarray, velocities_ND: np.ndarray, landmark_D: np.ndarray, local: bool = False
) -> np.ndarray:
    """Observations of all agents, shape (N, 7d + 1).

    ``local`` (the local observation setting of appendix J.5): the agents' mean position is not available to
    any agent, so the last d + 1 entries become the agent's own landmark - p_i and ||landmark - p_i||
    instead of landmark - centroid and its norm. The shape and every other entry are the same."""
    if local:
        offsets_ND = landmark_D - positions_ND
    else:
        offsets_ND = np.broadcast_to(landmark_D - centroid(positions_ND), positions_ND.shape)
    norms_N1 = _norms(offsets_ND, axis=1)[:, None]
    return np.concatenate(
        [
            velocities_ND,
            positions_ND,
            nearest_offsets(positions_ND, N_NEIGHBOURS),
            offsets_ND,
            norms_N1,
        ],
        axis=1,
    )


class FormationEnv(ParticleTaskEnv):
    """Formation (dim=2) or Formation-3D (dim=3) as a PettingZoo ParallelEnv."""

    AGENT_STATE_KEYS = ("positions", "velocities")
    DEFAULT_HALF_EXTENT = 1.3

    def __init__(
        self,
        n_agents: int = 10,
        dim: int = 2,
        max_cycles: int = DEFAULT_MAX_CYCLES,
        render_mode: str | None = None,
        local_observation: bool = False,
    ) -> None:
        if not isinstance(local_observation, bool):
            raise ValueError(f"local_observation must be true or false, not {local_observation!r}")
        self.local_observation = local_observation
        super().__init__(
            n_agents,
            dim,
            obs_dim=(2 + N_NEIGHBOURS + 1) * dim + 1,
            state_dim=2 * n_agents * dim + dim,
            max_cycles=max_cycles,
            render_mode=render_mode,
        )
        self.metadata = {**self.metadata, "name": "formation_v0" if dim == 2 else "formation3d_v0"}
        self.landmark = np.zeros(dim)

    def _reset_state(self, rng: np.random.Generator) -> None:
        half_width = AGENT_START_HALF_WIDTH
        self.world.positions = rng.uniform(-half_width, half_width, (self.n_agents, self.dim))
        self.world.velocities = np.zeros((self.n_agents, self.dim))
        self.landmark = rng.uniform(-LANDMARK_START_HALF_WIDTH, LANDMARK_START_HALF_WIDTH, self.dim)

    def _observations(self) -> np.ndarray:
        return formation_observations(self.world.positions, self.world.velocities, self.landmark,
                                      local=self.local_observation)

    def _rewards_and_costs(self) -> tuple[np.ndarray, np.ndarray]:
        reward, cost = formation_reward_and_cost(self.world.positions, self.landmark)
        return np.full(self.n_agents, reward), np.full(self.n_agents, cost)

    def snapshot(self) -> dict[str, np.ndarray]:
        return {**self._world_snapshot(), "landmark": self.landmark.copy()}

    def restore(self, snapshot: dict[str, np.ndarray]) -> None:
        self._restore_world(snapshot)
        self.landmark = np.array(snapshot["landmark"], dtype=np.float64).reshape(self.dim)

    def _draw(self) -> np.ndarray:
        canvas = self._canvas()
        positions = self.world.positions
        centroid = positions.mean(axis=0)
        canvas.ring(centroid, FORMATION_RADIUS, rendering.FORMATION)
        for target in ideal_positions(positions):
            canvas.disc(target, 0.4 * AGENT_RADIUS, rendering.FORMATION)
        canvas.cross(centroid, AGENT_RADIUS, rendering.LANDMARK, width_px=1)
        canvas.disc(self.landmark, AGENT_RADIUS, rendering.LANDMARK)
        for position in positions:
            colour = rendering.AGENT
            if self.dim == 3:
                height = (position[2] - centroid[2]) / (2 * AGENT_START_HALF_WIDTH) + 0.5
                colour = rendering.blend(rendering.AGENT, rendering.AGENT_HIGH, height)
            canvas.disc(position, AGENT_RADIUS, colour)
        return canvas.image
