"""A permutation-invariant graph neural network (GNN) critic (appendix J.1 of the paper).

The paper replaces the MLP critics by a GNN-based critic whose input is o_t = (o_1, ..., o_N): in a homogeneous
constrained MG the average reward r̄ and cost c̄ are permutation invariant, and so are Q^r_θ(s, a) and
Q^c_θ(s, a) (Definition 1 and the proof of Proposition 1). ``GNNCritic`` is a drop-in replacement for
``agent_node.networks.MLPCritic``: same constructor, same ``forward(obs_BND, act_BNA) -> q_B``.

Architecture (agents are the nodes of the complete graph with self-loops; every aggregation is a mean, so a
layer costs O(N), not O(N^2), and nothing depends on N)::

    x_j   = [o_j, a_j]                                           node input, F = D + A
    h_j^0 = ReLU(W_e x_j + b_e)                                  shared per-agent encoder, width m = node_dim
    h_j^l = ReLU(W_s^l h_j^(l-1) + W_n^l mean_k h_k^(l-1) + b^l)  message rounds l = 1..rounds (default 1)
    Q     = head(mean_j h_j^rounds)                              mean pooling; head: (Linear, ReLU) x
                                                                 head_layers (width hidden), Linear(hidden, 1)

Every weight is shared by all agents, so the output is invariant to permuting the agent axis (up to the float
rounding of the means) and the parameter count does not depend on N: one parameter vector (consensus,
checkpoints) serves every swarm size. W_n mean_k h_k is computed once per sample, not once per agent.

Why this shape. Costs are one full DPDAC-ER step relative to the same step with MLP critics
(``bench/bench_critic.py``: one CPU thread, N = 10, hidden 128, batch 256; the machine was shared, so about
±0.05). Errors are normalised test MSEs after 3000 Adam steps on synthetic permutation-invariant targets with
N = 10; "pairwise" is the mean over agent pairs of exp(-|p_j - p_k|^2 / 0.5), a soft collision count. The
default (node_dim 32, one round, two head layers) costs about 1.3-1.4x, pairwise error 0.11 (MLP critic: 0.36).

* On a CPU this step is dominated by per-op overhead and passes over (B, N, width) tensors, not by FLOPs, and
  the MLP critic touches only (B, hidden) tensors after its first layer. So the per-agent part is narrow,
  ``node_dim`` = hidden // 4 = 32, while the pooled head keeps the MLP's width ``hidden``. node_dim 64: 1.86x
  (pairwise 0.075).
* One message round. Without it (pure DeepSets: encoder, pooling, head) the step costs 1.07x but the pairwise
  error is 0.18: an agent's features cannot depend on the others'. A second round: 1.64x (pairwise 0.07).
* Two hidden head layers, as in the MLP: with one, 1.21x and pairwise 0.17.
* No extra round on the raw inputs (concatenating mean_k x_k to every x_j): it cost 0.13x more for a small
  gain (pairwise 0.10, centroid spread 0.0016 instead of 0.0029).
* Mean pooling, not mean+max: max pooling's backward (a scatter) cost almost as much as a whole round, and
  mean pooling keeps the output's scale independent of N. No attention over the N^2 agent pairs (not tried): it
  would add (B, N, N) score tensors and their softmax to every pass, and the design above already uses most
  of the 1.5x budget.

The critic does not know which agent owns it: Q^r and Q^c estimate the value of the *average* reward and
cost, which the homogeneous MG makes symmetric in the agents.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class GNNCritic(nn.Module):
    """Q(o, a) over every agent's observation and action, invariant to the agents' order:
    (B, N, D), (B, N, A) -> (B,). ``n_agents`` is accepted for compatibility with ``MLPCritic``; the network
    works for any N (the parameters do not depend on it)."""

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, hidden: int = 128, *,
                 node_dim: int | None = None, rounds: int = 1, head_layers: int = 2):
        super().__init__()
        if n_agents < 1 or obs_dim < 1 or act_dim < 1 or hidden < 1:
            raise ValueError("need n_agents, obs_dim, act_dim, hidden >= 1")
        if rounds < 0 or head_layers < 1:
            raise ValueError("need rounds >= 0 and head_layers >= 1")
        self.n_agents, self.obs_dim, self.act_dim = n_agents, obs_dim, act_dim
        self.node_dim = m = node_dim if node_dim is not None else max(8, hidden // 4)
        self.encode = nn.Linear(obs_dim + act_dim, m)
        self.self_lin = nn.ModuleList([nn.Linear(m, m) for _ in range(rounds)])
        self.nbr_lin = nn.ModuleList([nn.Linear(m, m, bias=False) for _ in range(rounds)])
        layers: list[nn.Module] = []
        width = m
        for _ in range(head_layers):
            layers += [nn.Linear(width, hidden), nn.ReLU(inplace=True)]
            width = hidden
        self.head = nn.Sequential(*layers, nn.Linear(width, 1))

    def forward(self, obs_BND: torch.Tensor, act_BNA: torch.Tensor) -> torch.Tensor:
        if obs_BND.dim() != 3 or act_BNA.dim() != 3 or obs_BND.shape[:2] != act_BNA.shape[:2]:
            raise ValueError(f"expected obs (B, N, D) and act (B, N, A), got {tuple(obs_BND.shape)} and "
                             f"{tuple(act_BNA.shape)}")
        B, N, _ = obs_BND.shape
        m = self.node_dim
        x = torch.cat([obs_BND, act_BNA], dim=-1)
        # Agents flattened into the batch: the shared per-agent layers are single 2-D matrix products.
        h = F.relu(torch.addmm(self.encode.bias, x.reshape(B * N, -1), self.encode.weight.t()), inplace=True)
        for self_lin, nbr_lin in zip(self.self_lin, self.nbr_lin):
            msg = F.linear(h.view(B, N, m).mean(1), nbr_lin.weight)  # W_n mean_k h_k: once per sample, (B, m)
            z = torch.addmm(self_lin.bias, h, self_lin.weight.t()).view(B, N, m) + msg.unsqueeze(1)
            h = F.relu(z, inplace=True).view(B * N, m)
        return self.head(h.view(B, N, m).mean(1)).squeeze(-1)
