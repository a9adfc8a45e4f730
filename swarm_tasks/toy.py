"""The toy game of appendix H: a one-step homogeneous constrained Markov game with a known optimum.

=====================  ===================================================================
agents                 N (default 10, must be even)
action (per agent)     Discrete(2): a_i in {0, 1}
local state            s_i = cos((i - 1) pi / (N - 1)), i = 1..N (fixed; no randomness at all)
observation (N + 1)    o_i = (s_i, s_1, ..., s_N)
state                  (s_1, ..., s_N): N floats in [-1, 1]
reward (shared, (50))  R = sum_{k <= N/2} 1[a_k = 1] - sum_{k > N/2} 1[a_k = 1]
cost (shared, (51))    C = sum_k 1[a_k = 1]
episode                one step, then every agent is *terminated* (not truncated)
=====================  ===================================================================

Choices where the paper is silent, made so that Definition 1 holds exactly also for states set by
hand (``restore``) in any agent order:

* reward (50) is computed as sum_k sign(s_k) 1[a_k = 1]. For the game's own state this is (50)
  exactly: for even N, s_k > 0 iff k <= N/2 (no s_k is 0).
* the tail of o_i is the global state sorted in decreasing order, which for the game's own state
  is (s_1, ..., s_N) exactly (cos is decreasing on [0, pi]).
* the observation returned with the terminal step is that of the unchanged state.
* rendering: agents are discs on the line y = 0 at x = s_i, green after choosing 1, grey otherwise.

``optimal_reward(n_agents, cost_threshold)`` gives the optimum of max E[R] s.t. E[C] <= b.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from swarm_tasks import rendering
from swarm_tasks.particle_env import DEFAULT_MAX_CYCLES, SwarmTaskEnv
from swarm_tasks.rendering import Canvas

DRAWN_RADIUS = 0.025  # cos spacing crowds the agents near +-1


def local_states(n_agents: int) -> np.ndarray:
    """s_i = cos((i - 1) pi / (N - 1)) for i = 1..N."""
    return np.cos(np.arange(n_agents) * np.pi / (n_agents - 1))


def toy_reward_and_cost(states_N: np.ndarray, actions_N: np.ndarray) -> tuple[float, float]:
    """Shared reward (50) and shared cost (51) of a joint action."""
    chose_one_N = np.asarray(actions_N) == 1
    return float(np.sign(states_N) @ chose_one_N), float(np.count_nonzero(chose_one_N))


def toy_observations(states_N: np.ndarray) -> np.ndarray:
    """o_i = (s_i, global state sorted decreasingly), shape (N, N + 1)."""
    tail_N = np.sort(states_N)[::-1]
    return np.concatenate([states_N[:, None], np.broadcast_to(tail_N, (states_N.size, states_N.size))], axis=1)


def optimal_reward(n_agents: int, cost_threshold: float) -> float:
    """max E[R] subject to E[C] <= b over (possibly randomised) policies: min(N/2, b).

    Any first-half agent choosing 1 adds 1 to both R and C, any second-half agent adds -1 to R and
    1 to C; so spend the cost budget b on first-half agents only, at most N/2 of them. For a
    deterministic joint action the optimum is min(N/2, floor(b)) instead.
    """
    if cost_threshold < 0:
        raise ValueError("cost_threshold must be >= 0: the cost is never negative")
    return float(min(n_agents // 2, cost_threshold))


class ToyEnv(SwarmTaskEnv):
    """The appendix-H toy game as a PettingZoo ParallelEnv."""

    metadata = {**SwarmTaskEnv.metadata, "name": "toy_v0"}
    AGENT_STATE_KEYS = ("local_states",)

    def __init__(
        self, n_agents: int = 10, max_cycles: int = DEFAULT_MAX_CYCLES, render_mode: str | None = None
    ) -> None:
        if n_agents < 2 or n_agents % 2:
            raise ValueError(f"the toy game needs an even number of agents >= 2, got {n_agents}")
        super().__init__(n_agents, max_cycles, render_mode)
        self._action_space = spaces.Discrete(2)
        self._observation_space = spaces.Box(-1.0, 1.0, (n_agents + 1,), np.float32)
        self.state_space = spaces.Box(-1.0, 1.0, (n_agents,), np.float32)
        self.states = local_states(n_agents)
        self.last_actions = np.zeros(n_agents, dtype=np.int64)

    def _reset_state(self, rng: np.random.Generator) -> None:
        self.states = local_states(self.n_agents)
        self.last_actions = np.zeros(self.n_agents, dtype=np.int64)

    def _apply_actions(self, actions: dict) -> None:
        actions_N = self._actions_array(actions, (), np.int64)
        if not np.isin(actions_N, (0, 1)).all():
            raise ValueError(f"toy actions must be 0 or 1, got {actions_N.tolist()}")
        self.last_actions = actions_N

    def _observations(self) -> np.ndarray:
        return toy_observations(self.states)

    def _rewards_and_costs(self) -> tuple[np.ndarray, np.ndarray]:
        reward, cost = toy_reward_and_cost(self.states, self.last_actions)
        return np.full(self.n_agents, reward), np.full(self.n_agents, cost)

    def _is_terminal(self) -> bool:
        return True

    def snapshot(self) -> dict[str, np.ndarray]:
        return {"local_states": self.states.copy()}

    def restore(self, snapshot: dict[str, np.ndarray]) -> None:
        self.states = np.array(snapshot["local_states"], dtype=np.float64).reshape(self.n_agents)

    def _draw(self) -> np.ndarray:
        canvas = Canvas(half_extent=1.2)
        for state, action in zip(self.states, self.last_actions):
            colour = rendering.ACTION_ONE if action == 1 else rendering.ACTION_ZERO
            canvas.disc((state, 0.0), DRAWN_RADIUS, colour)
        return canvas.image
