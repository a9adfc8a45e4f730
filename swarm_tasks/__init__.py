"""The paper's tasks as PettingZoo ParallelEnvs: homogeneous constrained Markov games (Definition 1).

``make_env(name, n_agents=10, **kwargs)`` builds one by name; every env keeps the env-server
contract of ``particle_env.SwarmTaskEnv`` (per-agent cost in ``infos[agent]["cost"]``, global
state in ``state()``, seeding through ``reset(seed=...)`` only).
"""

from __future__ import annotations

from pettingzoo import ParallelEnv

from swarm_proto.config import BUILTIN_TASKS
from swarm_tasks.aggregation import AggregationEnv
from swarm_tasks.formation import FormationEnv
from swarm_tasks.swapping import SwappingEnv
from swarm_tasks.toy import ToyEnv, optimal_reward

TASK_NAMES = BUILTIN_TASKS

__all__ = [
    "TASK_NAMES",
    "AggregationEnv",
    "FormationEnv",
    "SwappingEnv",
    "ToyEnv",
    "make_env",
    "optimal_reward",
]


def make_env(name: str, n_agents: int = 10, **kwargs) -> ParallelEnv:
    """A task by name; kwargs (max_cycles, render_mode) go to its constructor."""
    if name == "aggregation":
        return AggregationEnv(n_agents, **kwargs)
    if name == "swapping":
        return SwappingEnv(n_agents, **kwargs)
    if name == "formation":
        return FormationEnv(n_agents, dim=2, **kwargs)
    if name == "formation3d":
        return FormationEnv(n_agents, dim=3, **kwargs)
    if name == "toy":
        return ToyEnv(n_agents, **kwargs)
    raise ValueError(f"unknown task {name!r}; valid names: {', '.join(TASK_NAMES)}")
