"""The learner's hyperparameters, in the order of the paper's Table 2; the values come from ``agent_node.table2``."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from agent_node.algorithms import ALGORITHMS, algo
from agent_node.table2 import SHARED as T2
from agent_node.table2 import per_task

LAMBDA_UPDATES = ("adam-log", "projected")   # the dual step's rule (lambda_update)
DUAL_STATES = ("buffer", "start")            # what the dual step compares with b (dual_states)


@dataclass
class LearnerConfig:
    """Hyperparameters of one DPDAC-ER agent (Table 2). ``None`` means: the task's Table 2 value."""

    algo: str = field(default="dpdac-er", metadata={"help": "algorithm (Table 1 row)", "choices": tuple(ALGORITHMS)})
    cost_threshold: float | None = field(default=None, metadata={
        "help": "undiscounted cost threshold b̄ (dpdac-linear: its b, the same as --linear-cost-threshold)"})
    lr_q: float = field(default=T2["l_Q"], metadata={"help": "critic learning rate l_Q"})
    lr_pi: float | None = field(default=None, metadata={"help": "actor learning rate l_π"})
    lr_lambda: float | None = field(default=None, metadata={"help": "dual learning rate l_λ"})
    lr_alpha: float | None = field(default=None, metadata={"help": "temperature learning rate l_α (= l_π)"})
    gamma: float = field(default=T2["gamma"], metadata={"help": "discount factor γ"})
    tau: float = field(default=T2["tau"], metadata={"help": "target smoothing coefficient τ"})
    log_lambda_init: float = field(default=T2["log_lambda_0"], metadata={"help": "initial log λ_i"})
    lambda_max: float = field(default=100.0, metadata={
        "help": "λ_max of the projection Γ_λ onto [0, λ_max] (eq. 8): the dual step stops there, and a neighbour's "
                "λ outside it is rejected (reason 'range')"})
    lambda_update: str = field(default="adam-log", metadata={
        "help": "the dual step: adam-log (Adam on log λ at l_λ, the Table 2 setting of these runs) or projected "
                "(Algorithm 1 line 14 as printed: λ ← Π[0, λ_max](λ + l_λ (Q̂_c - b)), a plain step on λ)",
        "choices": LAMBDA_UPDATES})
    dual_states: str = field(default="buffer", metadata={
        "help": "what the dual step compares with b: buffer ((15), the Table 2 setting of these runs: Q̂_c over the "
                "batch's transitions) or start (the batch's episodes' first transitions (s_0, a_0) only, the "
                "buffer's stand-in for (8)'s s̃ ~ ρ; an ablation)",
        "choices": DUAL_STATES})
    log_alpha_init: float = field(default=T2["log_alpha_0"], metadata={"help": "initial log α_i"})
    target_entropy: float = field(default=T2["H_0"], metadata={"help": "target entropy H_0"})
    buffer_size: int = field(default=T2["B"], metadata={"help": "replay buffer size |B_i| (transitions)"})
    batch_size: int = field(default=T2["D"], metadata={"help": "batch size |D_i|; training starts once B_i holds it"})
    gradient_steps: int = field(default=T2["gradient_steps"], metadata={"help": "gradient steps per episode (paper: 1)"})
    hidden: int = field(default=T2["hidden"], metadata={"help": "hidden units of the actor's and critics' two layers"})
    critic: str = field(default="mlp", metadata={"help": "critic network: mlp over all (o_j, a_j), or the "
                                                         "permutation-invariant gnn", "choices": ("mlp", "gnn")})
    shaping_weight: float = field(default=0.0, metadata={"help": "w of the shaped reward r_i - w c_i (dac-er-shaped)"})
    safe: bool = field(default=True, metadata={"help": "set by --algo: cost critic and λ"})
    entropy: bool = field(default=True, metadata={"help": "set by --algo: learned α (else α = 0)"})
    local_critic: bool = field(default=False, metadata={"help": "set by --algo: critics on (o_i, a_i) only"})
    checkpoint_every: int = field(default=50, metadata={"help": "write a checkpoint every K episodes (0: only at the end)"})
    checkpoint_buffer_episodes: int = field(default=200, metadata={
        "help": "how many of the latest episodes of the replay buffer a finished run's checkpoint keeps (an "
                "unfinished run's checkpoints keep all of it, beside them in checkpoints/<agent>.replay/)"})
    max_param_norm: float = field(default=1e4, metadata={
        "help": "a neighbour's parameter group with a larger norm is rejected (reason 'norm'): a failed link"})
    max_param_distance: float = field(default=0.0, metadata={
        "help": "> 0: a neighbour's parameter group farther from our own than this many times our own norm, "
                "||x_j - x_i|| > d max(||x_i||, 1), is rejected (reason 'far'): a failed link"})
    robust_clip: float = field(default=0.0, metadata={
        "help": "> 0: self-centred clipping x_i + Σ w clip(x_j - x_i, τ) for untrusted neighbours"})
    digest_size: int = field(default=256, metadata={"help": "length of the parameter sketch sent to the monitor"})
    mix_targets: bool = field(default=True, metadata={
        "help": "average the target critics with the same weights as the critics in every round (false: "
                "Algorithm 1 as printed, where each agent's targets follow only its own critics; that made the "
                "critic loss grow without bound at Table 2's l_Q here, see docs/experiments.md)"})

    def resolved(self, task: str) -> "LearnerConfig":
        b, lr_pi, lr_lambda, lr_alpha = per_task(task)
        out = LearnerConfig(**vars(self))
        out.cost_threshold = b if self.cost_threshold is None else self.cost_threshold
        out.lr_pi = lr_pi if self.lr_pi is None else self.lr_pi
        out.lr_lambda = lr_lambda if self.lr_lambda is None else self.lr_lambda
        out.lr_alpha = (out.lr_pi if self.lr_pi is not None else lr_alpha) if self.lr_alpha is None else self.lr_alpha
        spec = algo(self.algo)
        out.safe, out.entropy, out.local_critic = spec.safe, spec.entropy, spec.local_critic
        return out

    def validate(self) -> None:
        algo(self.algo)
        if self.shaping_weight and not algo(self.algo).shaped:
            raise ValueError(f"--shaping-weight only applies to dac-er-shaped, not {self.algo}")
        if self.batch_size < 1 or self.buffer_size < self.batch_size:
            raise ValueError("need 1 <= batch_size <= buffer_size")
        if not 0 < self.lambda_max < float("inf") or math.log(self.lambda_max) < self.log_lambda_init:
            raise ValueError("need 0 < lambda_max < inf and log_lambda_init <= log(lambda_max)")
        if self.lambda_update not in LAMBDA_UPDATES:
            raise ValueError(f"lambda_update must be {' or '.join(LAMBDA_UPDATES)}, not {self.lambda_update!r}")
        if self.dual_states not in DUAL_STATES:
            raise ValueError(f"dual_states must be {' or '.join(DUAL_STATES)}, not {self.dual_states!r}")
        if not 0 < self.gamma < 1 or not 0 <= self.tau <= 1:
            raise ValueError("need 0 < gamma < 1 and 0 <= tau <= 1")
        if not (0 <= self.max_param_distance < float("inf") and 0 <= self.robust_clip < float("inf")):
            raise ValueError("need 0 <= max_param_distance < inf and 0 <= robust_clip < inf")


def discounted_threshold(b_bar: float, gamma: float, episode_length: int) -> float:
    """b = (1 - γ^L) b̄ / ((1 - γ) L): the per-step discounted threshold from the undiscounted one."""
    return (1.0 - gamma ** episode_length) * b_bar / ((1.0 - gamma) * episode_length)
