"""The theoretical on-policy decentralized primal-dual actor-critic of section 3, equations (6)-(8). Numpy only.

One ``LinearDPDAC`` is the learner of one agent i. Per on-policy step it does the local halves of (6), (7)
and (8) (the "tilde" updates); the caller then does the consensus halves by averaging the vectors of
``consensus_vectors()`` over the communication graph G_t with the weights W_t of (52) and handing the
result back with ``load_consensus_vectors()`` (the distributed node does it with ``swarm_consensus.mixing.mix``, the
in-process study ``launch/toy_study.py`` with W_t @ X).

Model (appendix H, "following Chen et al. (2022)"):

* global state and features. The joint observation ``obs_ND`` (row j = o_j) holds s: s_j is the first
  ``local_state_dim`` entries of o_j (the toy game's o_j = (s_j, s_1..s_N), so s_j = o_j[0]). The critic
  features are the paper's φ^z(s, a) = concat[{s_j, one-hot(a_j)}_{j=1..N}], length N (local_state_dim +
  n_actions), the same for reward and cost (``joint_features``). Q^z(s, a; ω^z) = φ(s, a)^T ω^z
  (Assumption 4), ω^z initialised to 0.
* actor: softmax-linear in the agent's own observation, π_θ(·|o) = softmax(W o + c), θ = (W, c) with
  W of shape (n_actions, obs_dim) and bias c of shape (n_actions,), flattened as concat[W.ravel(), c];
  initialised to 0 (the uniform policy). Every agent has the same policy class (Θ_1 = ... = Θ_N, section 3).
* entropy weight α fixed (appendix H: 0.01); λ_i in [0, λ_max], starting at ``lambda_init``.

Updates at step t, all computed from the time-t parameters (ω_{i,t}, θ_{i,t}, λ_{i,t}) as in (6)-(8):

* (6) critics: δ^r = r_i + γ(Q^r(s', a') − N α log π_θi(a'_i|o_i(s'))) − Q^r(s, a),
  δ^c = c_i + γ Q^c(s', a') − Q^c(s, a); the bootstrap terms are dropped when s' is terminal. The step
  direction δ^z ∇_ω Q^z = δ^z φ(s, a) goes through Adam (appendix H: "the Adam optimizer is employed").
* (7) actor: ascent direction N η_i ψ_i with η_i = Q^r(s, a) − α log π_[θi](a|s) − λ_i Q^c(s, a),
  log π_[θi](a|s) = Σ_j log π_θi(a_j|o_j(s)) (agent i's own θ applied to every agent's observation,
  policy sharing), ψ_i = ∇_θ log π_θi(a_i|o_i(s)); through Adam.
* (8) dual: λ̃ = Γ_λ[λ − β_λ Ê(b − Q^c(s̃, ã; ω^c_i))], s̃ ~ ρ, every ã_j ~ π_θi(·|o_j(s̃)), Γ_λ the
  projection onto [0, λ_max]; Ê a Monte Carlo mean over ``mc_samples`` draws.

Choices where the paper is ambiguous or silent (all in ``LinearConfig``):

* other agents' actions: in (6) and (7) the joint action a_t is the one actually executed (each agent
  sampled its own a_j from its own θ_j); they enter the actor step only through η_i (Q^r(s, a),
  Q^c(s, a) and the shared-policy log π_[θi](a|s)), not through ψ_i, exactly as (7) is written. The next
  joint action a' of (6) is not known to agent i when it updates, so it is sampled from agent i's own
  policy on every o_j(s') (policy sharing, as the practical version (13) does); for the one-step toy game s'
  is terminal and a' is never used.
* ρ: agent i learns ρ from what it sees: the joint observation of every episode's first step (the first
  ``update`` call, a call after ``terminated``, or a call whose obs_ND is not the previous next_obs_ND) is
  kept in a ring buffer of ``rho_buffer`` samples; s̃ is drawn uniformly from it. For the toy game ρ is a
  point mass, so s̃ is always the fixed initial state.
* Monte Carlo size ``mc_samples`` = 32 joint actions per dual step (cheap: Q^c is linear).
* λ's step is plain projected SGD, (8) literally (``lambda_optimizer="sgd"``); "adam" is an option.
  λ_max = 10 (sufficiently large: the toy game's multiplier is about 1). λ_0 = 0.
* Adam (β = (0.9, 0.999), ε = 1e-8, as in Kingma & Ba) for critics and actor. Step sizes, tuned on the
  toy game (N = 10, b = 4) and ordered critic > actor > dual as Assumption 5's timescales ask: Adam
  learning rates 0.05 (critics) and 0.02 (actor), projected-SGD step 0.001 (λ). They are constant by
  default; ``lr_decay_steps`` = τ > 0 decays them as β_t = lr (1 + t/τ)^-p with p = 0.6 / 0.8 / 1.0
  (critic / actor / dual), which satisfies Assumption 5 (Σβ = ∞, Σβ² < ∞, β_θ = o(β_ω), β_λ = o(β_θ)).
  On the toy game the decay did not help within 10^4 steps (it lengthens the oscillation below), so it is
  off. Adam moments are local and never mixed by consensus.
* what to expect: the toy Lagrangian is linear in the action probabilities, so with α = 0.01 the
  best response flips between "first-half agents choose 1" and "choose 0" within |λ − 1| ≈ 4α; the
  primal-dual iterates then keep oscillating around the constraint (cost swinging roughly ±0.5 about b for
  N = 10) while λ ≈ 1 and the time-averaged cost and reward settle at b (the dual step integrates
  Q^c − b). Larger actor steps (≥ 0.03) make the early λ overshoot saturate the softmax ("all 0") and can
  stall learning: the score ∇ log π vanishes there (Assumption 1's π ≥ κ is not enforced).
* cost_threshold b is the b of (2) and (8): a bound on E_ρ[V^c] = E[Q^c(s̃, ã)], the discounted cumulative
  cost; for a one-step game it is the bound on the expected per-episode cost (the toy game's b = 4).

The centralized comparison run of appendix H ("a centralized unit directly trains the parameter θ̂ of the
joint policy π_[θ̂] based on Theorem 1") is ``CentralizedLinearDPDAC``: one learner, one pair of critics,
one λ, one θ shared by all N agents, trained on the team-average reward and cost with no consensus. Its actor
direction is the exact shared-policy score η Σ_j ∇_θ log π_θ(a_j|o_j) (the mean over agents of (7)'s
N η ψ_i once consensus has agreed) and its TD entropy term is α Σ_j log π_θ(a'_j|o'_j) (for which (6)'s
N α log π_i(a'_i|o'_i) is the single-agent estimate). ``safe=False`` gives the unconstrained decentralized
baseline of appendix H (Hu et al., 2024): no cost critic, no λ, η_i = Q^r − α log π_[θi].
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

CONSENSUS_GROUPS = ("critic_r", "critic_c", "actor", "lambda")


@dataclass
class LinearConfig:
    """Hyperparameters of the theoretical DPDAC (6)-(8) with linear critics and a softmax-linear actor."""

    lr_critic: float = field(default=0.05, metadata={"help": "critic step size β_ω of (6) (Adam learning rate)"})
    lr_actor: float = field(default=0.02, metadata={"help": "actor step size β_θ of (7) (Adam learning rate)"})
    lr_lambda: float = field(default=0.001, metadata={"help": "dual step size β_λ of (8)"})
    alpha: float = field(default=0.01, metadata={"help": "entropy weight α (fixed; appendix H: 0.01)"})
    lambda_max: float = field(default=10.0, metadata={"help": "λ is projected onto [0, λ_max] (Γ_λ of (8))"})
    lambda_init: float = field(default=0.0, metadata={"help": "initial λ_i"})
    cost_threshold: float = field(default=4.0, metadata={
        "help": "b of (2)/(8): bound on E_ρ[Q^c], the discounted cumulative cost; for a one-step game the "
                "undiscounted per-episode threshold (toy: 4)"})
    gamma: float = field(default=0.95, metadata={"help": "discount factor γ"})
    mc_samples: int = field(default=32, metadata={"help": "Monte Carlo joint actions ã per dual step (8)"})
    rho_buffer: int = field(default=64, metadata={"help": "episode-start joint observations kept as samples of ρ"})
    safe: bool = field(default=True, metadata={"help": "cost critic and λ (off: the unconstrained baseline)"})
    lambda_optimizer: str = field(default="sgd", metadata={"help": "dual step: 'sgd' ((8) literally) or 'adam'",
                                                            "choices": ("sgd", "adam")})
    lr_decay_steps: float = field(default=0.0, metadata={
        "help": "τ: if > 0, step sizes are lr (1 + t/τ)^-p (Assumption 5), p per timescale below; 0: constant"})
    decay_power_critic: float = field(default=0.6, metadata={"help": "p of the critic step size β_ω"})
    decay_power_actor: float = field(default=0.8, metadata={"help": "p of the actor step size β_θ"})
    decay_power_lambda: float = field(default=1.0, metadata={"help": "p of the dual step size β_λ"})
    local_state_dim: int = field(default=1, metadata={"help": "s_j = o_j[:local_state_dim] (toy: 1)"})
    adam_beta1: float = field(default=0.9, metadata={"help": "Adam β1"})
    adam_beta2: float = field(default=0.999, metadata={"help": "Adam β2"})
    adam_eps: float = field(default=1e-8, metadata={"help": "Adam ε"})

    def validate(self) -> None:
        if min(self.lr_critic, self.lr_actor, self.lr_lambda) < 0 or self.alpha < 0:
            raise ValueError("step sizes and α must be >= 0")
        if self.lambda_max <= 0 or not 0 <= self.lambda_init <= self.lambda_max:
            raise ValueError("need λ_max > 0 and 0 <= λ_init <= λ_max")
        if not 0 <= self.gamma < 1:
            raise ValueError("need 0 <= γ < 1")
        if self.mc_samples < 1 or self.rho_buffer < 1 or self.local_state_dim < 0:
            raise ValueError("need mc_samples >= 1, rho_buffer >= 1, local_state_dim >= 0")
        if self.lambda_optimizer not in ("sgd", "adam"):
            raise ValueError(f"lambda_optimizer must be 'sgd' or 'adam', got {self.lambda_optimizer!r}")


class Adam:
    """Adam (Kingma & Ba, 2015) on a flat vector, as an ascent rule: ``step(g)`` returns the increment."""

    def __init__(self, size: int, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8):
        self.beta1, self.beta2, self.eps = beta1, beta2, eps
        self.m = np.zeros(size)
        self.v = np.zeros(size)
        self.t = 0

    def step(self, direction: np.ndarray, lr: float) -> np.ndarray:
        self.t += 1
        self.m = self.beta1 * self.m + (1.0 - self.beta1) * direction
        self.v = self.beta2 * self.v + (1.0 - self.beta2) * direction * direction
        m_hat = self.m / (1.0 - self.beta1 ** self.t)
        v_hat = self.v / (1.0 - self.beta2 ** self.t)
        return lr * m_hat / (np.sqrt(v_hat) + self.eps)

    def state_dict(self) -> dict:
        return {"m": self.m.copy(), "v": self.v.copy(), "t": int(self.t)}

    def load_state_dict(self, d: dict) -> None:
        self.m = np.array(d["m"], dtype=np.float64)
        self.v = np.array(d["v"], dtype=np.float64)
        self.t = int(d["t"])


def joint_features(obs_ND: np.ndarray, joint_action_N: np.ndarray, n_actions: int,
                   local_state_dim: int = 1) -> np.ndarray:
    """φ(s, a) = concat[{s_j, one-hot(a_j)}_j] (appendix H), s_j = obs_ND[j, :local_state_dim]."""
    obs_ND = np.asarray(obs_ND, dtype=np.float64)
    onehot_NA = np.eye(n_actions)[np.asarray(joint_action_N, dtype=np.int64)]
    return np.concatenate([obs_ND[:, :local_state_dim], onehot_NA], axis=1).ravel()


def softmax_rows(logits: np.ndarray) -> np.ndarray:
    z = logits - logits.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


class LinearDPDAC:
    """Agent i's learner of (6)-(8): linear reward and cost critics, softmax-linear actor, λ_i."""

    centralized = False

    def __init__(self, *, agent: int, n_agents: int, obs_dim: int, n_actions: int, cfg: LinearConfig,
                 seed: int):
        cfg.validate()
        if not 0 <= agent < n_agents:
            raise ValueError(f"agent {agent} not in 0..{n_agents - 1}")
        if cfg.local_state_dim > obs_dim:
            raise ValueError("local_state_dim exceeds obs_dim")
        self.agent, self.n_agents, self.obs_dim, self.n_actions, self.cfg = agent, n_agents, obs_dim, n_actions, cfg
        self.rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(agent,)))
        self.n_features = n_agents * (cfg.local_state_dim + n_actions)
        self.n_actor = n_actions * (obs_dim + 1)
        self.omega_r = np.zeros(self.n_features)
        self.omega_c = np.zeros(self.n_features) if cfg.safe else None
        self.theta = np.zeros(self.n_actor)
        self._lam = float(cfg.lambda_init) if cfg.safe else 0.0
        b1, b2, eps = cfg.adam_beta1, cfg.adam_beta2, cfg.adam_eps
        self.opt_r = Adam(self.n_features, b1, b2, eps)
        self.opt_c = Adam(self.n_features, b1, b2, eps) if cfg.safe else None
        self.opt_actor = Adam(self.n_actor, b1, b2, eps)
        self.opt_lambda = Adam(1, b1, b2, eps) if cfg.safe and cfg.lambda_optimizer == "adam" else None
        self.steps = 0
        self.rho = np.zeros((cfg.rho_buffer, n_agents, obs_dim))  # ring buffer of episode-start joint obs (ρ)
        self._rho_count = 0
        self._rho_next = 0
        self._prev_terminated = True
        self._prev_next_obs: np.ndarray | None = None

    # ---- properties -------------------------------------------------------------------------------------
    @property
    def lam(self) -> float:
        return self._lam

    @property
    def alpha(self) -> float:
        return float(self.cfg.alpha)

    # ---- the model --------------------------------------------------------------------------------------
    def _weights(self) -> tuple[np.ndarray, np.ndarray]:
        w = self.theta[: self.n_actions * self.obs_dim].reshape(self.n_actions, self.obs_dim)
        return w, self.theta[self.n_actions * self.obs_dim:]

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """π_θi(·|o) for one observation (shape (obs_dim,)) or stacks of them (shape (..., obs_dim))."""
        w, c = self._weights()
        return softmax_rows(np.asarray(obs, dtype=np.float64) @ w.T + c)

    def log_prob(self, obs: np.ndarray, action) -> np.ndarray | float:
        p = self.probs(obs)
        if p.ndim == 1:
            return float(np.log(p[int(action)]))
        return np.log(p[np.arange(len(p)), np.asarray(action, dtype=np.int64)])

    def grad_log_prob(self, obs: np.ndarray, action: int) -> np.ndarray:
        """ψ = ∇_θ log π_θ(a|o) = concat[(e_a − π)(o)^T, e_a − π] (flattened like θ)."""
        obs = np.asarray(obs, dtype=np.float64)
        g = -self.probs(obs)
        g[int(action)] += 1.0
        return np.concatenate([np.outer(g, obs).ravel(), g])

    def features(self, obs_ND: np.ndarray, joint_action_N: np.ndarray) -> np.ndarray:
        return joint_features(obs_ND, joint_action_N, self.n_actions, self.cfg.local_state_dim)

    def q_values(self, obs_ND: np.ndarray, joint_action_N: np.ndarray) -> tuple[float, float]:
        """(Q^r(s, a; ω^r_i), Q^c(s, a; ω^c_i)); Q^c is 0 when not safe."""
        phi = self.features(obs_ND, joint_action_N)
        return float(phi @ self.omega_r), float(phi @ self.omega_c) if self.cfg.safe else 0.0

    def _sample_joint(self, obs_ND: np.ndarray, size: int | None = None) -> np.ndarray:
        """Joint actions with every a_j ~ π_θi(·|o_j): shape (N,) or (size, N)."""
        cdf = np.cumsum(self.probs(obs_ND), axis=1)
        u = self.rng.random((1 if size is None else size, len(cdf), 1))
        a = np.minimum((u > cdf[None]).sum(axis=2), self.n_actions - 1)
        return a[0] if size is None else a

    def _step_size(self, lr: float, power: float) -> float:
        """β_t = lr (1 + t/τ)^-p, or lr when τ = 0."""
        tau = self.cfg.lr_decay_steps
        return lr * (1.0 + self.steps / tau) ** -power if tau > 0 else lr

    def _project(self, lam: float) -> float:
        """Γ_λ of (8): the projection onto [0, λ_max]."""
        return float(min(max(lam, 0.0), self.cfg.lambda_max))

    def _note_rho(self, obs_ND: np.ndarray) -> None:
        self.rho[self._rho_next] = obs_ND
        self._rho_count = min(self._rho_count + 1, self.cfg.rho_buffer)
        self._rho_next = (self._rho_next + 1) % self.cfg.rho_buffer

    # ---- decentralized vs centralized differences ---------------------------------------------------------
    def _actor_score(self, obs_ND: np.ndarray, joint_action_N: np.ndarray) -> np.ndarray:
        """(7): N ψ_i, ψ_i = ∇ log π_θi(a_i|o_i(s))."""
        i = self.agent
        return self.n_agents * self.grad_log_prob(obs_ND[i], joint_action_N[i])

    def _next_entropy_term(self, next_obs_ND: np.ndarray, next_action_N: np.ndarray) -> float:
        """(6): N α log π_θi(a'_i|o_i(s'))."""
        i = self.agent
        return self.n_agents * self.alpha * self.log_prob(next_obs_ND[i], next_action_N[i])

    # ---- acting and learning --------------------------------------------------------------------------------
    def act(self, obs_i: np.ndarray, deterministic: bool = False) -> int:
        p = self.probs(obs_i)
        if deterministic:
            return int(np.argmax(p))
        return int(min(np.searchsorted(np.cumsum(p), self.rng.random(), side="right"), self.n_actions - 1))

    def dual_estimate(self, size: int | None = None) -> float:
        """Monte Carlo Ê[Q^c(s̃, ã; ω^c_i)], s̃ uniform over the ρ buffer, ã_j ~ π_θi(·|o_j(s̃)) (8)."""
        size = self.cfg.mc_samples if size is None else size
        obs_MND = self.rho[self.rng.integers(0, self._rho_count, size)]
        cdf_MNA = np.cumsum(self.probs(obs_MND), axis=2)
        u_MN1 = self.rng.random((size, self.n_agents, 1))
        actions_MN = np.minimum((u_MN1 > cdf_MNA).sum(axis=2), self.n_actions - 1)
        d = self.cfg.local_state_dim
        w_NF = self.omega_c.reshape(self.n_agents, d + self.n_actions)
        state_part_M = np.einsum("mnd,nd->m", obs_MND[:, :, :d], w_NF[:, :d])
        action_part_M = w_NF[np.arange(self.n_agents)[None, :], d + actions_MN].sum(axis=1)
        return float(np.mean(state_part_M + action_part_M))

    def update(self, obs_ND: np.ndarray, joint_action_N: np.ndarray, reward: float, cost: float,
               next_obs_ND: np.ndarray, terminated: bool) -> dict[str, float]:
        """One on-policy step of agent i: the local halves of (6), (7), (8) with its own reward and cost."""
        cfg = self.cfg
        obs_ND = np.asarray(obs_ND, dtype=np.float64)
        next_obs_ND = np.asarray(next_obs_ND, dtype=np.float64)
        joint_action_N = np.asarray(joint_action_N, dtype=np.int64).reshape(self.n_agents)
        if self._prev_terminated or self._prev_next_obs is None or not np.array_equal(obs_ND, self._prev_next_obs):
            self._note_rho(obs_ND)  # the first step of an episode: a sample of ρ
        self._prev_terminated, self._prev_next_obs = bool(terminated), next_obs_ND.copy()

        # everything below uses the time-t parameters
        phi = self.features(obs_ND, joint_action_N)
        q_r = float(phi @ self.omega_r)
        q_c = float(phi @ self.omega_c) if cfg.safe else 0.0
        if terminated:
            boot_r = boot_c = 0.0
        else:
            next_a = self._sample_joint(next_obs_ND)
            phi_next = self.features(next_obs_ND, next_a)
            boot_r = cfg.gamma * (float(phi_next @ self.omega_r) - self._next_entropy_term(next_obs_ND, next_a))
            boot_c = cfg.gamma * float(phi_next @ self.omega_c) if cfg.safe else 0.0
        delta_r = float(reward) + boot_r - q_r                                     # (6), δ^r_i
        delta_c = float(cost) + boot_c - q_c if cfg.safe else 0.0                  # (6), δ^c_i
        log_pi_joint = float(np.sum(self.log_prob(obs_ND, joint_action_N)))       # log π_[θi](a|s)
        eta = q_r - self.alpha * log_pi_joint - self._lam * q_c                    # (7), η_i
        actor_dir = eta * self._actor_score(obs_ND, joint_action_N)                # (7), N η_i ψ_i
        mc_cost = self.dual_estimate() if cfg.safe else 0.0                        # (8), Ê[Q^c(s̃, ã)]

        lr_w = self._step_size(cfg.lr_critic, cfg.decay_power_critic)
        self.omega_r = self.omega_r + self.opt_r.step(delta_r * phi, lr_w)
        if cfg.safe:
            self.omega_c = self.omega_c + self.opt_c.step(delta_c * phi, lr_w)
        self.theta = self.theta + self.opt_actor.step(actor_dir, self._step_size(cfg.lr_actor, cfg.decay_power_actor))
        if cfg.safe:
            dual_dir = -(cfg.cost_threshold - mc_cost)                             # λ − β_λ (b − Ê Q^c)
            lr = self._step_size(cfg.lr_lambda, cfg.decay_power_lambda)
            inc = self.opt_lambda.step(np.array([dual_dir]), lr)[0] if self.opt_lambda else lr * dual_dir
            self._lam = self._project(self._lam + inc)                             # Γ_λ
        self.steps += 1
        return {"td_r": delta_r, "td_c": delta_c, "q_r": q_r, "q_c": q_c, "eta": eta, "log_pi": log_pi_joint,
                "mc_cost": mc_cost, "lambda": self._lam}

    # ---- consensus ------------------------------------------------------------------------------------------
    def consensus_vectors(self) -> dict[str, np.ndarray]:
        """The "tilde" parameters of (6)-(8) to be averaged over G_t: float32 flat vectors."""
        out = {"critic_r": self.omega_r.astype(np.float32), "actor": self.theta.astype(np.float32)}
        if self.cfg.safe:
            out["critic_c"] = self.omega_c.astype(np.float32)
            out["lambda"] = np.array([self._lam], dtype=np.float32)
        return out

    def load_consensus_vectors(self, vectors: dict[str, np.ndarray]) -> None:
        """Set the parameters to the consensus averages Σ_j w_t(i, j) x̃_j (second halves of (6)-(8))."""
        expected = set(self.consensus_vectors())
        if set(vectors) != expected:
            raise ValueError(f"consensus vectors {sorted(vectors)} != {sorted(expected)}")
        sizes = {"critic_r": self.n_features, "critic_c": self.n_features, "actor": self.n_actor, "lambda": 1}
        for name, vec in vectors.items():
            if np.asarray(vec).size != sizes[name]:
                raise ValueError(f"consensus vector {name} has {np.asarray(vec).size} entries, not {sizes[name]}")
        self.omega_r = np.asarray(vectors["critic_r"], dtype=np.float64).ravel().copy()
        self.theta = np.asarray(vectors["actor"], dtype=np.float64).ravel().copy()
        if self.cfg.safe:
            self.omega_c = np.asarray(vectors["critic_c"], dtype=np.float64).ravel().copy()
            # a row-stochastic average of points of [0, λ_max] stays there; project against float rounding
            self._lam = self._project(float(np.asarray(vectors["lambda"]).ravel()[0]))

    # ---- checkpoints ----------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "agent": self.agent, "n_agents": self.n_agents, "obs_dim": self.obs_dim, "n_actions": self.n_actions,
            "centralized": self.centralized, "cfg": asdict(self.cfg), "steps": self.steps,
            "omega_r": self.omega_r.copy(), "omega_c": None if self.omega_c is None else self.omega_c.copy(),
            "theta": self.theta.copy(), "lam": self._lam,
            "opt_r": self.opt_r.state_dict(), "opt_c": self.opt_c.state_dict() if self.opt_c else None,
            "opt_actor": self.opt_actor.state_dict(),
            "opt_lambda": self.opt_lambda.state_dict() if self.opt_lambda else None,
            "rho": self.rho[: self._rho_count].copy(), "rho_next": self._rho_next,
            "prev_terminated": self._prev_terminated,
            "prev_next_obs": None if self._prev_next_obs is None else self._prev_next_obs.copy(),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, d: dict) -> None:
        if (d["n_agents"], d["obs_dim"], d["n_actions"], bool(d["cfg"]["safe"])) != (
                self.n_agents, self.obs_dim, self.n_actions, self.cfg.safe):
            raise ValueError("state dict is for a learner of another shape")
        self.steps = int(d["steps"])
        self.omega_r = np.array(d["omega_r"], dtype=np.float64)
        self.omega_c = None if d["omega_c"] is None else np.array(d["omega_c"], dtype=np.float64)
        self.theta = np.array(d["theta"], dtype=np.float64)
        self._lam = float(d["lam"])
        self.opt_r.load_state_dict(d["opt_r"])
        if self.opt_c is not None:
            self.opt_c.load_state_dict(d["opt_c"])
        self.opt_actor.load_state_dict(d["opt_actor"])
        if self.opt_lambda is not None and d["opt_lambda"] is not None:
            self.opt_lambda.load_state_dict(d["opt_lambda"])
        rho = np.array(d["rho"], dtype=np.float64).reshape(-1, self.n_agents, self.obs_dim)
        self.rho[:] = 0.0
        self.rho[: len(rho)] = rho
        self._rho_count = len(rho)
        self._rho_next = int(d["rho_next"])
        self._prev_terminated = bool(d["prev_terminated"])
        self._prev_next_obs = None if d["prev_next_obs"] is None else np.array(d["prev_next_obs"], dtype=np.float64)
        self.rng.bit_generator.state = d["rng"]


class CentralizedLinearDPDAC(LinearDPDAC):
    """Appendix H's centralized version: one learner for the whole team, one θ̂ shared by every agent.

    Same model and step sizes as ``LinearDPDAC``; trained on the team-average reward and cost; no consensus.
    Actor direction η Σ_j ∇ log π_θ(a_j|o_j) (the exact score of the shared joint policy π_[θ̂]); TD entropy
    term α Σ_j log π_θ(a'_j|o'_j). Use ``act_all`` to act for every agent.
    """

    centralized = True

    def __init__(self, *, n_agents: int, obs_dim: int, n_actions: int, cfg: LinearConfig, seed: int):
        super().__init__(agent=0, n_agents=n_agents, obs_dim=obs_dim, n_actions=n_actions, cfg=cfg, seed=seed)

    def _actor_score(self, obs_ND: np.ndarray, joint_action_N: np.ndarray) -> np.ndarray:
        p = self.probs(obs_ND)                                      # (N, A)
        g = -p
        g[np.arange(self.n_agents), joint_action_N] += 1.0        # e_{a_j} − π(·|o_j)
        return np.concatenate([(g.T @ obs_ND).ravel(), g.sum(axis=0)])

    def _next_entropy_term(self, next_obs_ND: np.ndarray, next_action_N: np.ndarray) -> float:
        return self.alpha * float(np.sum(self.log_prob(next_obs_ND, next_action_N)))

    def act_all(self, obs_ND: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """a_j ~ π_θ̂(·|o_j) for every agent j."""
        obs_ND = np.asarray(obs_ND, dtype=np.float64)
        if deterministic:
            return np.argmax(self.probs(obs_ND), axis=1)
        return self._sample_joint(obs_ND)
