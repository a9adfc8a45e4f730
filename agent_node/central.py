"""The central learner of the two centrally trained baselines, MASAC-Lag and MASAC (Table 1).

One process acts for all N agents against the same env server and learns from the team-mean reward and cost.
MASAC-Lag holds one reward critic (double Q), one cost critic and one actor shared by every agent; MASAC holds
one reward critic and N actors, one per agent. It is the only trainer in the system that sees every agent's
data, and it exists only for these two baselines.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from agent_node.learner import Learner
from agent_node.networks import GaussianActor
from agent_node.optim import Adam


class ActorPerAgent(nn.Module):
    """N independent actors; ``sample`` acts for agent j with actor j."""

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, hidden: int):
        super().__init__()
        self.actors = nn.ModuleList(GaussianActor(obs_dim, act_dim, hidden) for _ in range(n_agents))

    def sample(self, obs_BND: torch.Tensor,
               generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        pairs = [actor.sample(obs_BND[..., j, :], generator) for j, actor in enumerate(self.actors)]
        return torch.stack([a for a, _ in pairs], dim=-2), torch.stack([lp for _, lp in pairs], dim=-1)

    def deterministic(self, obs_BND: torch.Tensor) -> torch.Tensor:
        return torch.stack([actor.deterministic(obs_BND[..., j, :]) for j, actor in enumerate(self.actors)], dim=-2)


class CentralLearner(Learner):
    """A Learner over the joint action whose entropy terms cover all agents (α Σ_j log π_j)."""

    def __init__(self, *, n_agents: int, obs_dim: int, act_dim: int, cfg, episode_length: int, seed: int,
                 shared_actor: bool):
        super().__init__(agent=0, n_agents=n_agents, obs_dim=obs_dim, act_dim=act_dim, cfg=cfg,
                         episode_length=episode_length, seed=seed)
        self.shared_actor = shared_actor
        if not shared_actor:
            self.actor = ActorPerAgent(n_agents, obs_dim, act_dim, cfg.hidden)
            self.actor_opt = Adam(self.actor.parameters(), lr=cfg.lr_pi)

    def _own(self, logp_BN: torch.Tensor) -> torch.Tensor:
        return logp_BN.mean(1)

    @torch.no_grad()
    def act_all(self, obs_ND: np.ndarray, deterministic: bool = False) -> np.ndarray:
        obs = torch.tensor(obs_ND, dtype=torch.float32).unsqueeze(0)
        a = self.actor.deterministic(obs) if deterministic else self.actor.sample(obs)[0]
        return a.squeeze(0).numpy().astype(np.float32)

    def model_counts(self) -> dict[str, int]:
        return {"reward_critics": 1, "cost_critics": int(self.cfg.safe),
                "actors": 1 if self.shared_actor else self.n_agents}
