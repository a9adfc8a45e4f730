"""One agent's DPDAC-ER learner: acting (``act``) apart from learning (``update``) and consensus vectors.

The three switches of Table 1 configure it: ``safe`` (cost critic and λ), ``entropy`` (learned α, else α=0);
the decentralized part (consensus) is done by the node with ``consensus_vectors``/``load_consensus_vectors``.
"""
from __future__ import annotations

import copy
import math

import numpy as np
import torch

from agent_node.config import LearnerConfig, discounted_threshold
from agent_node.losses import actor_loss, critic_loss, critic_targets, dual_loss, temperature_loss
from agent_node.networks import GaussianActor, MLPCritic, NumpyPolicy
from agent_node.optim import Adam

CONSENSUS_GROUPS = ("critic_r", "critic_c", "actor", "lambda", "critic_r_target", "critic_c_target")


def critic_class(name: str):
    if name == "gnn":
        from agent_node.gnn import GNNCritic
        return GNNCritic
    if name == "mlp":
        return MLPCritic
    raise ValueError(f"unknown critic {name!r}")


def soft_update(target: torch.nn.Module, source: torch.nn.Module, tau: float) -> None:
    """ω̄ <- τ ω + (1 - τ) ω̄ (Algorithm 1, line 17)."""
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.mul_(1.0 - tau).add_(s, alpha=tau)


class Learner:
    _groups_of: tuple | None = None   # (the networks, their consensus groups), see _groups
    _arrays_of: tuple | None = None   # (the groups, their parameters' data pointers, numpy views), see _group_arrays

    def __init__(self, *, agent: int, n_agents: int, obs_dim: int, act_dim: int, cfg: LearnerConfig,
                 episode_length: int, seed: int):
        self.agent, self.n_agents, self.cfg = agent, n_agents, cfg
        torch.manual_seed(seed)
        # the learner's own noise source, so that N learners in one process draw what N agent processes draw
        self.gen = torch.Generator().manual_seed(seed)
        self.actor = GaussianActor(obs_dim, act_dim, cfg.hidden)
        self._policy = NumpyPolicy(self.actor, np.random.default_rng([seed, agent, 7]))
        critic_cls = critic_class(cfg.critic)
        critic_agents = 1 if cfg.local_critic else n_agents
        self.q1 = critic_cls(critic_agents, obs_dim, act_dim, cfg.hidden)
        self.q2 = critic_cls(critic_agents, obs_dim, act_dim, cfg.hidden)
        self.q1_target, self.q2_target = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.critic_r_opt = Adam([*self.q1.parameters(), *self.q2.parameters()], lr=cfg.lr_q)
        self.actor_opt = Adam(self.actor.parameters(), lr=cfg.lr_pi)
        self.log_alpha = torch.tensor([cfg.log_alpha_init if cfg.entropy else -math.inf], requires_grad=cfg.entropy)
        self.alpha_opt = Adam([self.log_alpha], lr=cfg.lr_alpha) if cfg.entropy else None
        if cfg.safe:
            self.qc = critic_cls(critic_agents, obs_dim, act_dim, cfg.hidden)
            self.qc_target = copy.deepcopy(self.qc)
            self.critic_c_opt = Adam(self.qc.parameters(), lr=cfg.lr_q)
            self.log_lambda = torch.tensor([cfg.log_lambda_init], requires_grad=True)
            # "projected" steps λ itself (dual_step): no optimizer state
            self.lambda_opt = Adam([self.log_lambda], lr=cfg.lr_lambda) if cfg.lambda_update == "adam-log" else None
        else:
            self.qc = self.qc_target = self.critic_c_opt = self.log_lambda = self.lambda_opt = None
        self.threshold = discounted_threshold(cfg.cost_threshold, cfg.gamma, episode_length)
        self.updates = 0

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp()) if self.cfg.entropy else 0.0

    @property
    def lam(self) -> float:
        return float(self.log_lambda.detach().exp()) if self.cfg.safe else 0.0

    # --- acting -------------------------------------------------------------------------------------------
    def act(self, obs_i: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """π_θ(·|o_i) for one observation: a sample, or tanh(mean) when ``deterministic`` (numpy, see NumpyPolicy)."""
        if self._policy.actor is not self.actor:      # a subclass replaced the actor
            self._policy = NumpyPolicy(self.actor, self._policy.rng)
        return self._policy(obs_i, deterministic)

    # --- learning -----------------------------------------------------------------------------------------
    def _policy_all(self, obs_BND: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every agent's action from agent i's own policy (policy sharing): a (B,N,A), log π (B,N)."""
        return self.actor.sample(obs_BND, self.gen)

    def _own(self, logp_BN: torch.Tensor) -> torch.Tensor:
        """log π of "this agent's" action: agent i's in a decentralized learner; a central learner stands for
        every agent, so it takes the mean over agents (N α mean_j log π_j = α Σ_j log π_j in the target)."""
        return logp_BN[:, self.agent]

    def _view(self, obs_BND: torch.Tensor, act_BNA: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """What the critics see: every agent's (o_j, a_j), or only (o_i, a_i) for the local critic (J.5)."""
        if self.cfg.local_critic:
            i = self.agent
            return obs_BND[:, i:i + 1], act_BNA[:, i:i + 1]
        return obs_BND, act_BNA

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        """One gradient step of (13)-(16) and the soft target update on a batch from B_i."""
        obs = torch.as_tensor(batch["obs"])
        act = torch.as_tensor(batch["act"])
        next_obs = torch.as_tensor(batch["next_obs"])
        reward = torch.as_tensor(batch["reward"])
        cost = torch.as_tensor(batch["cost"])
        term = torch.as_tensor(batch["terminated"])
        alpha, lam = self.alpha, self.lam
        stats: dict[str, float] = {}

        if self.cfg.shaping_weight:
            reward = reward - self.cfg.shaping_weight * cost   # appendix J.6: r_i - w c_i
        view = self._view
        with torch.no_grad():
            a_next, logp_next = self._policy_all(next_obs)
            nxt = view(next_obs, a_next)
            qc_next = self.qc_target(*nxt) if self.cfg.safe else None
            y_r, y_c = critic_targets(reward, cost, term, self.q1_target(*nxt), self.q2_target(*nxt), qc_next,
                                      self._own(logp_next), alpha, self.cfg.gamma, self.n_agents)
        now = view(obs, act)
        loss_r = critic_loss(self.q1(*now), y_r) + critic_loss(self.q2(*now), y_r)
        self.critic_r_opt.zero_grad()
        loss_r.backward()
        self.critic_r_opt.step()
        stats["loss_critic_r"] = loss_r.item()
        if self.cfg.safe:
            loss_c = critic_loss(self.qc(*now), y_c)
            self.critic_c_opt.zero_grad()
            loss_c.backward()
            self.critic_c_opt.step()
            stats["loss_critic_c"] = loss_c.item()

        a_new, logp_new = self._policy_all(obs)
        new = view(obs, a_new)
        q_r = torch.min(self.q1(*new), self.q2(*new))
        q_c = self.qc(*new) if self.cfg.safe else None
        # (14): α Σ_j log π_θi(a_j|o_j); with the local critic (57) only the agent's own term enters
        logp_actor = self._own(logp_new) if self.cfg.local_critic else logp_new.sum(1)
        loss_pi = actor_loss(logp_actor, q_r, q_c, alpha, lam)
        self.actor_opt.zero_grad()
        loss_pi.backward()
        self.actor_opt.step()
        stats["loss_actor"] = loss_pi.item()

        if self.cfg.safe:
            with torch.no_grad():   # (15) on the batch, or on its episodes' first transitions (dual_states)
                qc_buffer = self.qc(*now) if self.cfg.dual_states == "buffer" else self.qc(
                    *view(torch.as_tensor(batch["start_obs"]), torch.as_tensor(batch["start_act"])))
            stats["loss_dual"] = self.dual_step(qc_buffer)
            stats["qc_mean"] = qc_buffer.mean().item()
        if self.cfg.entropy:
            loss_a = temperature_loss(self.log_alpha, self._own(logp_new), self.cfg.target_entropy)
            self.alpha_opt.zero_grad()
            loss_a.backward()
            self.alpha_opt.step()
            stats["loss_alpha"] = loss_a.item()
        stats["entropy"] = -self._own(logp_new).detach().mean().item()

        soft_update(self.q1_target, self.q1, self.cfg.tau)
        soft_update(self.q2_target, self.q2, self.cfg.tau)
        if self.cfg.safe:
            soft_update(self.qc_target, self.qc, self.cfg.tau)
        self.updates += 1
        return stats

    # --- consensus ----------------------------------------------------------------------------------------
    def _groups(self) -> dict[str, list[torch.nn.Parameter]]:
        """The parameter groups of a consensus round, built once per set of networks (listing a module's parameters
        costs ~0.2 ms, and a round asks for them two or three times)."""
        nets = (self.q1, self.q2, self.actor, self.qc, self.q1_target, self.q2_target, self.qc_target)
        if self._groups_of is None or any(a is not b for a, b in zip(self._groups_of[0], nets)):
            self._groups_of = (nets, self._list_groups())
        return self._groups_of[1]

    def _list_groups(self) -> dict[str, list[torch.nn.Parameter]]:
        groups = {"critic_r": [*self.q1.parameters(), *self.q2.parameters()], "actor": list(self.actor.parameters())}
        if self.cfg.safe:
            groups["critic_c"] = list(self.qc.parameters())
        if self.cfg.mix_targets:
            # The target critics are averaged with the same weights as the critics. With W doubly stochastic this
            # leaves the network average of the targets what Algorithm 1 makes it (the EMA of the average
            # critic); it only removes the agents' disagreement about the targets. Without it each agent's
            # target follows its own critic alone, the agents' targets drift apart while their critics are
            # held together, and here the critic loss grew without bound (docs/experiments.md).
            groups["critic_r_target"] = [*self.q1_target.parameters(), *self.q2_target.parameters()]
            if self.cfg.safe:
                groups["critic_c_target"] = list(self.qc_target.parameters())
        return groups

    def _group_arrays(self) -> dict[str, list[np.ndarray]]:
        """numpy views of every group's parameters, on the parameters' own storage. Made once (``detach().numpy()``
        costs ~8 µs a tensor, ~0.35 ms a round) and made again when a parameter's storage moved (``.data``
        assigned, a state loaded with ``assign=True``), which its data pointer shows."""
        groups = self._groups()
        pointers = [p.data_ptr() for ps in groups.values() for p in ps]
        cached = self._arrays_of
        if cached is None or cached[0] is not groups or cached[1] != pointers:
            cached = self._arrays_of = (groups, pointers,
                                        {name: [p.detach().numpy() for p in ps] for name, ps in groups.items()})
        return cached[2]

    def consensus_vectors(self) -> dict[str, np.ndarray]:
        """(ω^r, ω^c, θ, λ) as flat float32 vectors (and the target critics ω̄^r, ω̄^c with ``mix_targets``).
        λ itself is averaged, as in Algorithm 1 (not log λ)."""
        # one numpy concatenate of the parameters' own float32 arrays (a copy): the values of parameters_to_vector
        out = {name: np.concatenate([a.reshape(-1) for a in arrays]) for name, arrays in self._group_arrays().items()}
        if self.cfg.safe:
            out["lambda"] = np.array([self.lam], np.float32)
        return out

    def load_consensus_vectors(self, vectors: dict[str, np.ndarray]) -> None:
        """Write the mixed vectors into the parameters, in place: they keep their storage, which the optimizers
        hold. Written through numpy views (one copy per tensor, ~0.3 ms a round where torch's ``copy_`` took
        ~1.2 ms), so torch's version counters do not move: the numpy actor is told its weights changed."""
        groups = self._group_arrays()
        for name, arrays in groups.items():       # every size checked before anything is written
            size = sum(a.size for a in arrays)
            if np.size(vectors[name]) != size:
                raise ValueError(f"{name}: vector of {np.size(vectors[name])} values for {size} parameters")
        for name, arrays in groups.items():
            vec = np.asarray(vectors[name], np.float32).reshape(-1)
            offset = 0
            for a in arrays:
                np.copyto(a, vec[offset:offset + a.size].reshape(a.shape))
                offset += a.size
        self._policy.weights_changed()
        if self.cfg.safe:
            with torch.no_grad():
                self.log_lambda.fill_(math.log(max(float(vectors["lambda"][0]), 1e-8)))

    def model_counts(self) -> dict[str, int]:
        """What this process holds, in Table 1's terms (a double-Q reward critic counts as one critic)."""
        return {"reward_critics": 1, "cost_critics": int(self.cfg.safe), "actors": 1}

    def dual_step(self, qc_buffer: torch.Tensor) -> float:
        """One step on λ_i from the cost critic's estimates on the batch; returns J_D (15) before the step.
        "adam-log": Adam descends J_D in log λ, so λ moves by a factor of about exp(±l_λ) per step whatever the
        size of the violation. "projected": λ ← Π[0, λ_max](λ - l_λ ∂J_D/∂λ) = Π(λ + l_λ (mean Q̂_c - b))."""
        lam = self.log_lambda.exp()
        loss_d = dual_loss(lam, qc_buffer, self.threshold)
        if self.lambda_opt is not None:
            self.lambda_opt.zero_grad()
            loss_d.backward()
            self.lambda_opt.step()
            with torch.no_grad():   # Γ_λ's upper end (its lower end, 0, holds by the log parameterisation)
                self.log_lambda.clamp_(max=math.log(self.cfg.lambda_max))
        else:
            step = float(qc_buffer.detach().mean()) - self.threshold
            new = min(max(float(lam.detach()) + self.cfg.lr_lambda * step, 0.0), self.cfg.lambda_max)
            with torch.no_grad():
                self.log_lambda.fill_(math.log(new) if new > 0 else -math.inf)
        return loss_d.item()

    # --- checkpoints --------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        nets = {"actor": self.actor, "q1": self.q1, "q2": self.q2, "q1_target": self.q1_target,
                "q2_target": self.q2_target, "qc": self.qc, "qc_target": self.qc_target}
        opts = {"critic_r_opt": self.critic_r_opt, "critic_c_opt": self.critic_c_opt, "actor_opt": self.actor_opt,
                "alpha_opt": self.alpha_opt, "lambda_opt": self.lambda_opt}
        state = {k: m.state_dict() for k, m in {**nets, **opts}.items() if m is not None}
        state["log_alpha"] = self.log_alpha.detach().clone()
        if self.cfg.safe:
            state["log_lambda"] = self.log_lambda.detach().clone()
        state["updates"] = self.updates
        state["torch_rng"] = self.gen.get_state()
        state["policy_rng"] = self._policy.rng.bit_generator.state   # the actor's action noise
        return state

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "q1", "q2", "q1_target", "q2_target", "qc", "qc_target", "critic_r_opt",
                     "critic_c_opt", "actor_opt", "alpha_opt", "lambda_opt"):
            if getattr(self, name) is not None:
                getattr(self, name).load_state_dict(state[name])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
            if self.cfg.safe:
                self.log_lambda.copy_(state["log_lambda"])
        self.updates = int(state["updates"])
        if "torch_rng" in state:   # (checkpoints written before the learner had its own generator lack it)
            self.gen.set_state(state["torch_rng"])
        if "policy_rng" in state:  # (and before the checkpoint kept the actor's noise stream)
            self._policy.rng.bit_generator.state = state["policy_rng"]
