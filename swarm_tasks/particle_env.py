"""Shared PettingZoo plumbing for every task (``SwarmTaskEnv``) and the particle tasks (``ParticleTaskEnv``).

A task supplies its start state, observations, rewards and costs (computed by pure array
functions in its module), a state snapshot and its drawing; this base turns them into the
env-server contract:

* ``possible_agents == ["agent_0", ..., "agent_{N-1}"]``; one Box(-1, 1, (d,), float32) action each;
* ``reset(seed=None, options=None) -> (obs, infos)``; seeding only through ``reset(seed=...)``,
  which (re)creates the env's own ``np.random.Generator`` (``seed=None`` continues it);
* ``step(actions) -> (obs, rewards, terminations, truncations, infos)``; rewards and costs are
  computed on the state *after* the step; per-agent cost in ``infos[agent]["cost"]``; truncation
  (never termination) once ``max_cycles`` (L = 25) steps are done, after which ``agents == []``;
* an agent missing from ``actions`` acts with the zero action (the env server's rule for a missing
  action); an unknown agent id is an error;
* ``state()`` is the concatenated, flattened ``snapshot()`` as float32;
* ``snapshot()`` / ``restore()`` expose the Markov state as named arrays; those named in
  ``AGENT_STATE_KEYS`` have a leading agent axis (used by the permutation tests);
  ``current_observations()`` gives the observations of the current (e.g. restored) state.
"""

from __future__ import annotations

import logging

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from swarm_tasks.rendering import Canvas, fitting_half_extent
from swarm_tasks.world import ParticleWorld

logger = logging.getLogger(__name__)

DEFAULT_MAX_CYCLES = 25


def agent_ids(n_agents: int) -> list[str]:
    return [f"agent_{i}" for i in range(n_agents)]


class SwarmTaskEnv(ParallelEnv):
    """Agent bookkeeping, seeding, step clock and spaces common to every task (particle or toy)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "is_parallelizable": True}
    AGENT_STATE_KEYS: tuple[str, ...] = ()

    def __init__(self, n_agents: int, max_cycles: int, render_mode: str | None) -> None:
        if n_agents < 1:
            raise ValueError(f"n_agents must be >= 1, got {n_agents}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.n_agents = n_agents
        self.max_cycles = max_cycles
        self.render_mode = render_mode
        self.possible_agents = agent_ids(n_agents)
        self.agents: list[str] = []
        self.num_steps = 0
        self._rng: np.random.Generator | None = None
        self._agent_index = {agent: i for i, agent in enumerate(self.possible_agents)}

    # --- to be provided by a task ---------------------------------------------------------------
    def _reset_state(self, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def _apply_actions(self, actions: dict) -> None:
        raise NotImplementedError

    def _observations(self) -> np.ndarray:
        """Observations of all agents, shape (N, obs_dim)."""
        raise NotImplementedError

    def _rewards_and_costs(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-agent rewards and costs on the current state, each shape (N,)."""
        raise NotImplementedError

    def _is_terminal(self) -> bool:
        return False

    def snapshot(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def restore(self, snapshot: dict[str, np.ndarray]) -> None:
        raise NotImplementedError

    def _draw(self) -> np.ndarray:
        raise NotImplementedError

    # --- PettingZoo API -------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Space:
        """The same space object for every agent (homogeneous agents; keeps space seeding working)."""
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.num_steps = 0
        self._reset_state(self._rng)
        return self.current_observations(), {agent: {} for agent in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("episode is over: call reset() before step()")
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions for unknown or finished agents: {sorted(unknown)}")
        self._apply_actions(actions)
        self.num_steps += 1
        rewards_N, costs_N = self._rewards_and_costs()
        observations = self.current_observations()
        terminal = self._is_terminal()
        truncated = not terminal and self.num_steps >= self.max_cycles
        rewards = {agent: float(rewards_N[i]) for i, agent in enumerate(self.agents)}
        infos = {agent: {"cost": float(costs_N[i])} for i, agent in enumerate(self.agents)}
        terminations = dict.fromkeys(self.agents, terminal)
        truncations = dict.fromkeys(self.agents, truncated)
        if terminal or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        return np.concatenate([a.ravel() for a in self.snapshot().values()]).astype(np.float32)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            logger.warning("render() called without render_mode='rgb_array'; nothing drawn")
            return None
        return self._draw()

    def close(self) -> None:
        pass

    def current_observations(self) -> dict[str, np.ndarray]:
        """Every agent's observation of the current state (float32)."""
        observations = self._observations().astype(np.float32)
        return {agent: observations[i] for i, agent in enumerate(self.possible_agents)}

    def _actions_array(self, actions: dict, action_shape: tuple[int, ...], dtype) -> np.ndarray:
        """Stack actions in agent order; a missing agent gets the zero action."""
        stacked = np.zeros((self.n_agents, *action_shape), dtype=dtype)
        for agent, action in actions.items():
            if np.shape(action) != action_shape:
                raise ValueError(f"action of {agent} must have shape {action_shape}, got {np.shape(action)}")
            stacked[self._agent_index[agent]] = action
        return stacked


class ParticleTaskEnv(SwarmTaskEnv):
    """A SwarmTaskEnv on a ParticleWorld with Box(-1, 1, (d,)) actions."""

    DEFAULT_HALF_EXTENT = 1.5

    def __init__(
        self,
        n_agents: int,
        dim: int,
        obs_dim: int,
        state_dim: int,
        max_cycles: int = DEFAULT_MAX_CYCLES,
        render_mode: str | None = None,
    ) -> None:
        super().__init__(n_agents, max_cycles, render_mode)
        self.dim = dim
        self.world = ParticleWorld(n_agents, dim)
        self._action_space = spaces.Box(-1.0, 1.0, (dim,), np.float32)
        self._observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.state_space = spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)

    def _agent_array(self, values) -> np.ndarray:
        """A copy of `values` as a float64 (N, d) array (for restore())."""
        return np.array(values, dtype=np.float64).reshape(self.n_agents, self.dim)

    def _restore_world(self, snapshot: dict[str, np.ndarray]) -> None:
        self.world.positions = self._agent_array(snapshot["positions"])
        self.world.velocities = self._agent_array(snapshot["velocities"])

    def _world_snapshot(self) -> dict[str, np.ndarray]:
        return {"positions": self.world.positions.copy(), "velocities": self.world.velocities.copy()}

    def _apply_actions(self, actions: dict) -> None:
        self.world.step(self._actions_array(actions, (self.dim,), np.float64))

    def _canvas(self) -> Canvas:
        return Canvas(half_extent=fitting_half_extent(self.world.positions, self.DEFAULT_HALF_EXTENT))
