"""The losses of the practical DPDAC-ER update (section 5), as pure functions of tensors.

Shapes: ``_B`` batch. Other agents' actions are sampled from agent i's own policy by the caller (policy
sharing); ``logp_joint_B`` is Σ_j log π_θi(a_j|o_j), ``logp_own_B`` is log π_θi(a_i|o_i).
"""
from __future__ import annotations

import torch


def critic_targets(reward_B: torch.Tensor, cost_B: torch.Tensor, terminated_B: torch.Tensor,
                   q1_next_B: torch.Tensor, q2_next_B: torch.Tensor, qc_next_B: torch.Tensor | None,
                   logp_own_next_B: torch.Tensor, alpha: float, gamma: float, n_agents: int
                   ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Targets of (13): y^r = r + γ(min_k Q̄^r_k(o', a') - N α log π_θi(a'_i|o'_i)), y^c = c + γ Q̄^c(o', a').

    A true terminal state (not a time limit) does not bootstrap."""
    keep = 1.0 - terminated_B.float()
    soft_q = torch.min(q1_next_B, q2_next_B) - n_agents * alpha * logp_own_next_B
    y_r = reward_B + gamma * keep * soft_q
    y_c = None if qc_next_B is None else cost_B + gamma * keep * qc_next_B
    return y_r, y_c


def critic_loss(q_B: torch.Tensor, target_B: torch.Tensor) -> torch.Tensor:
    """(13): E[(Q(s, a; ω) - y)^2]."""
    return ((q_B - target_B.detach()) ** 2).mean()


def actor_loss(logp_joint_B: torch.Tensor, q_r_B: torch.Tensor, q_c_B: torch.Tensor | None,
               alpha: float, lam: float) -> torch.Tensor:
    """(14): E[α log π_θ(a|s) - Q^r(s, a) + λ_i Q^c(s, a)] with a reparameterised from π_θi."""
    loss = alpha * logp_joint_B - q_r_B
    if q_c_B is not None:
        loss = loss + lam * q_c_B
    return loss.mean()


def dual_loss(lam: torch.Tensor, q_c_buffer_B: torch.Tensor, threshold: float) -> torch.Tensor:
    """(15): J_D(λ_i) = E[λ_i (b - Q^c(s_t, a_t))] with a_t from the buffer. Descending it raises λ while the
    estimated cost exceeds b."""
    return (lam * (threshold - q_c_buffer_B.detach())).mean()


def temperature_loss(log_alpha: torch.Tensor, logp_own_B: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """(16): J(α_i) = E[-α_i (log π_θi(a_i|o_i) + H_0)]."""
    return -(log_alpha.exp() * (logp_own_B.detach() + target_entropy)).mean()
