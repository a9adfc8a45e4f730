"""Replay buffer B_i of one agent, stored by episode so each observation is kept once, not twice.

A slot holds one episode: L+1 joint observations (N×D each), L joint actions, and per step the agent's own
reward and cost and whether the next state is terminal. Sampling is uniform over stored transitions.
"""
from __future__ import annotations

import numpy as np


def episode_slots(capacity: int, episode_length: int) -> int:
    """How many whole episodes a buffer of ``capacity`` transitions holds (at least one)."""
    return max(1, capacity // episode_length)


class EpisodeReplay:
    def __init__(self, capacity: int, episode_length: int, n_agents: int, obs_dim: int, act_dim: int):
        self.L = episode_length
        self.slots = episode_slots(capacity, episode_length)
        self.obs = np.zeros((self.slots, self.L + 1, n_agents, obs_dim), np.float32)
        self.act = np.zeros((self.slots, self.L, n_agents, act_dim), np.float32)
        self.reward = np.zeros((self.slots, self.L), np.float32)
        self.cost = np.zeros((self.slots, self.L), np.float32)
        self.terminated = np.zeros((self.slots, self.L), bool)
        self.length = np.zeros(self.slots, np.int64)
        self.next_slot = 0
        self.episodes_added = 0

    def __len__(self) -> int:
        return int(self.length.sum())

    def add_episode(self, obs_TND: np.ndarray, act_TNA: np.ndarray, reward_T: np.ndarray, cost_T: np.ndarray,
                    terminated_T: np.ndarray) -> None:
        """An episode of T <= L transitions: T+1 observations and T of everything else."""
        T = len(act_TNA)
        if T == 0:
            return
        if T > self.L or len(obs_TND) != T + 1:
            raise ValueError(f"episode of {T} steps with {len(obs_TND)} observations (L={self.L})")
        s = self.next_slot
        self.obs[s, :T + 1] = obs_TND
        self.act[s, :T] = act_TNA
        self.reward[s, :T] = reward_T
        self.cost[s, :T] = cost_T
        self.terminated[s, :T] = terminated_T
        self.length[s] = T
        self.next_slot = (s + 1) % self.slots
        self.episodes_added += 1

    def sample(self, batch: int, rng: np.random.Generator, starts: bool = False) -> dict[str, np.ndarray]:
        """``batch`` transitions, uniform over the stored ones. With ``starts``, also the first transition of each
        one's episode (``start_obs``, ``start_act``), from the same draw: the random numbers used are the same."""
        total = len(self)
        if total == 0:
            raise ValueError("cannot sample an empty buffer")
        flat = rng.integers(0, total, batch)
        ends = np.cumsum(self.length)
        slot = np.searchsorted(ends, flat, side="right")
        t = flat - (ends[slot] - self.length[slot])
        out = {"obs": self.obs[slot, t], "act": self.act[slot, t], "reward": self.reward[slot, t],
               "cost": self.cost[slot, t], "next_obs": self.obs[slot, t + 1],
               "terminated": self.terminated[slot, t]}
        if starts:
            out["start_obs"], out["start_act"] = self.obs[slot, 0], self.act[slot, 0]
        return out

    def recent(self, n_episodes: int) -> dict[str, np.ndarray]:
        """The last ``n_episodes`` stored episodes, oldest first (what a checkpoint keeps of the buffer)."""
        filled = min(self.episodes_added, self.slots)
        n = min(n_episodes, filled)
        order = [(self.next_slot - n + k) % self.slots for k in range(n)]
        return {"obs": self.obs[order], "act": self.act[order], "reward": self.reward[order], "cost": self.cost[order],
                "terminated": self.terminated[order], "length": self.length[order]}

    def add_recent(self, part: dict[str, np.ndarray]) -> None:
        for k, T in enumerate(part["length"]):
            T = int(T)
            self.add_episode(part["obs"][k, :T + 1], part["act"][k, :T], part["reward"][k, :T], part["cost"][k, :T],
                             part["terminated"][k, :T])

    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.obs, self.act, self.reward, self.cost, self.terminated, self.length))
