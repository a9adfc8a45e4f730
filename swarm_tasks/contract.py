"""The task contract between a task and whoever plays it (the env server, the evaluator, the in-process reference):
build a task from its name and ``--task-kwargs`` text, the reset seed of an episode, and how one step's per-agent
dicts become arrays in the agents' fixed order. One implementation, so every player computes the same numbers.

A task is any PettingZoo ParallelEnv with per-agent ``infos[agent]["cost"]``: a built-in name (``make_env``) or
``package.module:factory``.
"""
from __future__ import annotations

import importlib
from typing import Iterable, Mapping

import numpy as np


def parse_task_kwargs(text: str) -> dict:
    """``'size=0.05,max_cycles=25,local=true'`` -> {'size': 0.05, 'max_cycles': 25, 'local': True}: each value an
    int, else a float, else true/false, else the text itself."""
    out = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, eq, value = part.partition("=")
        if not eq:
            raise ValueError(f"task argument {part!r} is not name=value")
        for conv in (int, float):
            try:
                out[name] = conv(value)
                break
            except ValueError:
                continue
        else:
            out[name] = {"true": True, "false": False}.get(value.lower(), value)
    return out


def make_task(task: str, n_agents: int, episode_length: int, task_kwargs: str = "", **options):
    """A built-in task by name, or any ParallelEnv from ``package.module:factory``, with N agents, episodes of
    ``episode_length`` steps, the parsed ``task_kwargs`` and ``options`` (e.g. render_mode)."""
    kwargs = dict(n_agents=n_agents, max_cycles=episode_length, **options, **parse_task_kwargs(task_kwargs))
    if ":" in task:
        module, _, factory = task.partition(":")
        return getattr(importlib.import_module(module), factory)(**kwargs)
    from swarm_tasks import make_env
    return make_env(task, **kwargs)


def reset_seed(run_seed: int, episode: int) -> int:
    """The ``reset(seed=...)`` of episode ``episode`` of a run seeded ``run_seed``."""
    return int(np.random.SeedSequence([run_seed, episode]).generate_state(1)[0])


def stack_observations(observations: Mapping, agents: Iterable[str]) -> np.ndarray:
    """The global state: each agent's observation flattened, one row per agent in ``agents`` order (N×D float32)."""
    return np.stack([np.asarray(observations[a], np.float32).reshape(-1) for a in agents])


def step_rewards(rewards: Mapping, agents: Iterable[str]) -> list[float]:
    """Each agent's reward of one step (0 for an agent the step left out)."""
    return [float(rewards.get(a, 0.0)) for a in agents]


def step_costs(infos: Mapping, agents: Iterable[str]) -> list[float]:
    """Each agent's cost of one step, from ``infos[agent]["cost"]`` (0 where a task reports none)."""
    return [float(infos.get(a, {}).get("cost", 0.0)) for a in agents]


def all_agents(flags: Mapping) -> bool:
    """A step's terminations (truncations) end the episode only when there are some and every agent's is set."""
    return bool(flags) and all(flags.values())
