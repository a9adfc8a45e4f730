"""The learner of an algorithm (Table 1), sized from the served task: one place for the node and the evaluator."""
from __future__ import annotations

from agent_node.algorithms import AlgoSpec
from agent_node.config import LearnerConfig


class TaskMismatch(ValueError):
    """The algorithm cannot learn the served task (discrete against continuous actions)."""


def make_learner(spec: AlgoSpec, *, agent: int, n_agents: int, obs_dim: int, act_dim: int, n_actions: int,
                 cfg: LearnerConfig, episode_length: int, seed: int, linear_cfg=None):
    """``agent`` -1: the central learner of masac / masac-lag. ``n_actions`` > 0: the task's actions are discrete."""
    if spec.linear:
        if n_actions < 1:
            raise TaskMismatch(f"{spec.name} needs discrete actions; the task's are continuous")
        from agent_node.linear import LinearDPDAC
        return LinearDPDAC(agent=agent, n_agents=n_agents, obs_dim=obs_dim, n_actions=n_actions, cfg=linear_cfg,
                           seed=seed)
    if n_actions:
        raise TaskMismatch(f"{spec.name} needs continuous actions; the task's are discrete")
    if spec.decentralized:
        from agent_node.learner import Learner
        return Learner(agent=agent, n_agents=n_agents, obs_dim=obs_dim, act_dim=act_dim, cfg=cfg,
                       episode_length=episode_length, seed=seed)
    from agent_node.central import CentralLearner
    return CentralLearner(n_agents=n_agents, obs_dim=obs_dim, act_dim=act_dim, cfg=cfg, episode_length=episode_length,
                          seed=seed, shared_actor=spec.shared_actor)
