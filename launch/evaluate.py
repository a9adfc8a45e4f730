"""Evaluate a trained run: every agent's checkpoint (or the central one) in ONE process, no Zenoh, no swarm.

    python -m launch.evaluate RUN_DIR [RUN_DIR ...] [--episodes 10]

The learners are rebuilt as the agent nodes build them (``agent_node/node.py``, ``AgentNode.build``): their
settings from RUN_DIR/config.json, which learners exist from RUN_DIR/models/*.json, their parameters from
RUN_DIR/checkpoints/<name>.pt (``torch.load(weights_only=True)``), network sizes from the task built with
``swarm_tasks.contract.make_task``. Each agent acts with its own actor, deterministically (the tanh of the Gaussian's
mean). K episodes are played, episode k on the reset seed ``SeedSequence([run seed, EVAL_SEED_BASE + k])``,
so they never repeat a training episode's start (training episode e uses ``[run seed, e]``).

Team return and team cost are what metrics.csv reports: per episode, the mean over agents of each agent's
undiscounted sum of rewards (costs). The report gives mean ± std (population std, ddof = 0) over the K
episodes, next to the same statistics of the last 10 training episodes, and is written to
RUN_DIR/evaluation.json. A missing checkpoint is a one-line error and exit status 2.

The report also describes the Gaussian policies on the states those episodes visited (``policy``; not for the
linear toy learners): the entropy estimate −E[log π(a|o)] of the squashed action (16 samples per state, mean
over states and agents) against the target H_0, the mean pre-tanh standard deviation, the mean norm of the
deterministic action tanh(mean), and the mean temperature α. A policy whose entropy is still far above H_0
explores widely, and its deterministic action can behave quite differently from its sampled one. With
``--sampled`` the same K episode seeds are played once more with sampled actions (each learner's own
generator, seeded 0 at load, so the result repeats), reported under ``sampled``.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from agent_node.algorithms import algo
from agent_node.config import LearnerConfig
from launch.common import write_json
from swarm_proto.config import RunConfig, cost_threshold, read_section
from swarm_tasks.contract import make_task, reset_seed, stack_observations, step_costs, step_rewards

EVAL_SEED_BASE = 1_000_000_000
TRAIN_TAIL = 10   # training episodes the report compares with
ENTROPY_SAMPLES = 16   # action samples per visited state for the entropy estimate


class EvalError(Exception):
    """A run folder that cannot be evaluated (the message is the one line shown)."""


def episode_seed(run_seed: int, k: int) -> int:
    """The reset seed of evaluation episode k: the task contract's seed of episode EVAL_SEED_BASE + k."""
    return reset_seed(run_seed, EVAL_SEED_BASE + k)


class TeamPolicy:
    """Every learner of a run, rebuilt from its checkpoint; ``__call__`` maps an obs dict to an action dict."""

    def __init__(self, run_dir: Path, render_mode: str | None = None):
        torch.set_num_threads(1)
        self.run_dir = run_dir = Path(run_dir)
        cfg_path = run_dir / "config.json"
        if not cfg_path.exists():
            raise EvalError(f"{run_dir} is not a run folder: no config.json")
        try:
            self.run = read_section(cfg_path, "run", RunConfig)
            self.cfg = read_section(cfg_path, "learner", LearnerConfig)
            env_section = json.loads(cfg_path.read_text()).get("env", {})
        except (ValueError, KeyError) as err:
            raise EvalError(f"{cfg_path}: {err}") from None
        self.spec = algo(self.cfg.algo)
        self.linear_cfg = None
        if self.spec.linear:
            from agent_node.linear import LinearConfig
            self.linear_cfg = read_section(cfg_path, "linear", LinearConfig)
        try:
            self.env = make_task(self.run.task, self.run.n_agents, self.run.episode_length,
                                 env_section.get("task_kwargs", ""), render_mode=render_mode)
        except (ValueError, TypeError, ImportError, AttributeError) as err:
            raise EvalError(f"{cfg_path}: cannot build task {self.run.task!r}: {err}") from None
        first = self.env.possible_agents[0]
        self.obs_dim = int(self.env.observation_space(first).shape[0])
        space = self.env.action_space(first)
        self.n_actions = int(getattr(space, "n", 0) or 0)
        self.act_dim = 1 if self.n_actions else int(space.shape[0])
        self.learners: dict[str, object] = {}
        self.acting_for: dict[str, list[int]] = {}
        self.checkpoint_episode: dict[str, int] = {}
        for name, acting_for in self._learner_names().items():
            self._load(name, acting_for)

    def _learner_names(self) -> dict[str, list[int]]:
        """name -> the agents it acts for: from models/*.json, else from the algorithm (Table 1)."""
        n = self.run.n_agents
        expected = ({f"agent_{i}": [i] for i in range(n)} if self.spec.decentralized else {"central": list(range(n))})
        models = sorted((self.run_dir / "models").glob("*.json"))
        if not models:
            return expected
        found = {}
        for path in models:
            m = json.loads(path.read_text())
            if m.get("algo") != self.spec.name:
                raise EvalError(f"{path} is a model of {m.get('algo')!r}, config.json says {self.spec.name!r}")
            found[path.stem] = [int(j) for j in m["acting_for"]]
        covered = sorted(j for js in found.values() for j in js)
        if covered != list(range(n)):
            missing = sorted(set(range(n)) - set(covered))
            raise EvalError(f"{self.run_dir}/models lists no learner for agent(s) {missing}")
        return dict(sorted(found.items(), key=lambda kv: kv[1][0]))

    def _load(self, name: str, acting_for: list[int]) -> None:
        from agent_node import checkpoint
        from agent_node.factory import make_learner
        try:
            state = checkpoint.load(checkpoint.checkpoint_path(self.run_dir, name), name=name, algo=self.spec.name)
        except checkpoint.CheckpointError as err:
            raise EvalError(str(err)) from None
        learner = make_learner(self.spec, agent=acting_for[0] if self.spec.decentralized else -1,
                               n_agents=self.run.n_agents, obs_dim=self.obs_dim, act_dim=self.act_dim,
                               n_actions=self.n_actions, cfg=self.cfg, episode_length=self.run.episode_length, seed=0,
                               linear_cfg=self.linear_cfg)
        if self.spec.linear:
            learner.load_state_dict(checkpoint.to_arrays(state["learner"]))
        else:   # the sampled actions' noise is this learner's own (seeded 0), not where training left it
            learner.load_state_dict({k: v for k, v in state["learner"].items() if k != "policy_rng"})
        self.learners[name] = learner
        self.acting_for[name] = acting_for
        self.checkpoint_episode[name] = int(state.get("next_episode", -1))

    def actions(self, obs_ND: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """The joint action, (N, A) (a discrete action as its index in column 0): deterministic, or sampled."""
        joint = np.zeros((self.run.n_agents, self.act_dim), np.float32)
        for name, learner in self.learners.items():
            if self.spec.decentralized:
                j = self.acting_for[name][0]
                joint[j] = np.atleast_1d(np.asarray(learner.act(obs_ND[j], deterministic=deterministic), np.float32))
            else:
                joint[:] = np.asarray(learner.act_all(obs_ND, deterministic=deterministic),
                                      np.float32).reshape(joint.shape)
        return joint

    def actor_of(self, j: int):
        """The Gaussian actor that acts for agent j (None for the linear toy learners)."""
        if self.spec.linear:
            return None
        if self.spec.decentralized:
            return self.learners[f"agent_{j}"].actor
        actor = self.learners["central"].actor
        return actor.actors[j] if hasattr(actor, "actors") else actor

    def stack(self, observations: dict) -> np.ndarray:
        return stack_observations(observations, self.env.possible_agents)

    def __call__(self, observations: dict, deterministic: bool = True,
                 visited: list[np.ndarray] | None = None) -> dict:
        """The action dict; the joint observation (N, obs) is appended to ``visited`` when given."""
        names = self.env.possible_agents
        obs_ND = self.stack(observations)
        if visited is not None:
            visited.append(obs_ND)
        joint = self.actions(obs_ND, deterministic)
        if self.n_actions:
            return {a: int(joint[i, 0]) for i, a in enumerate(names) if a in observations}
        return {a: joint[i] for i, a in enumerate(names) if a in observations}


def play(policy: TeamPolicy, seed: int, deterministic: bool = True,
         visited: list[np.ndarray] | None = None, step_costs_out: list[float] | None = None) -> tuple[float, float]:
    """One episode: (team return, team cost) = mean over agents of each agent's undiscounted sums. Each step's
    joint observation (N, obs) is appended to ``visited``, and its team cost (the mean over agents) to
    ``step_costs_out``, when given."""
    env = policy.env
    observations, _ = env.reset(seed=seed)
    names = list(env.possible_agents)
    returns, costs = np.zeros(len(names)), np.zeros(len(names))
    while env.agents:
        observations, rewards, _, _, infos = env.step(policy(observations, deterministic, visited))
        returns += step_rewards(rewards, names)
        step = np.asarray(step_costs(infos, names), dtype=float)
        costs += step
        if step_costs_out is not None:
            step_costs_out.append(float(step.mean()))
    return float(returns.mean()), float(costs.mean())


def training_tail(run_dir: Path, n: int = TRAIN_TAIL) -> dict | None:
    path = Path(run_dir) / "metrics.csv"
    if not path.exists():
        return None
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))[-n:]
    if not rows:
        return None
    r = np.array([float(x["team_return"]) for x in rows])
    c = np.array([float(x["team_cost"]) for x in rows])
    return {"episodes": [int(x["episode"]) for x in rows], "return_mean": float(r.mean()), "return_std": float(r.std()),
            "cost_mean": float(c.mean()), "cost_std": float(c.std())}


def policy_stats(policy: TeamPolicy, visited: list[np.ndarray]) -> dict | None:
    """The Gaussian policies on the visited joint observations: entropy estimate, std, |tanh(mean)|, α."""
    if policy.spec.linear or not visited:
        return None
    obs_TND = torch.as_tensor(np.stack(visited))
    entropy, std, norm = [], [], []
    with torch.no_grad(), torch.random.fork_rng():
        torch.manual_seed(0)
        for j in range(policy.run.n_agents):
            actor, x = policy.actor_of(j), obs_TND[:, j]
            mean, log_std = actor(x)
            logp = torch.stack([actor.sample(x)[1] for _ in range(ENTROPY_SAMPLES)])
            entropy.append(float(-logp.mean()))
            std.append(float(log_std.exp().mean()))
            norm.append(float(torch.tanh(mean).norm(dim=-1).mean()))
    return {"entropy": float(np.mean(entropy)), "target_entropy": policy.cfg.target_entropy,
            "action_std": float(np.mean(std)), "deterministic_action_norm": float(np.mean(norm)),
            "alpha": float(np.mean([learner.alpha for learner in policy.learners.values()])),
            "states": len(visited), "samples_per_state": ENTROPY_SAMPLES}


def _moments(results: list[tuple[float, float]]) -> dict:
    returns = np.array([r for r, _ in results])
    costs = np.array([c for _, c in results])
    return {"returns": returns.tolist(), "costs": costs.tolist(),
            "return_mean": float(returns.mean()), "return_std": float(returns.std()),
            "cost_mean": float(costs.mean()), "cost_std": float(costs.std())}


def evaluate_run(run_dir: Path, episodes: int = 10, write: bool = True, sampled: bool = False) -> dict:
    """Play ``episodes`` deterministic episodes with the run's checkpoints (and, with ``sampled``, the same
    seeds with sampled actions); the report (also evaluation.json)."""
    if episodes < 1:
        raise EvalError("--episodes must be >= 1")
    run_dir = Path(run_dir)
    started = time.monotonic()
    policy = TeamPolicy(run_dir)
    seeds = [episode_seed(policy.run.seed, k) for k in range(episodes)]
    visited: list[np.ndarray] = []
    results = [play(policy, s, visited=visited) for s in seeds]
    threshold = cost_threshold({"learner": policy.cfg, "linear": policy.linear_cfg})
    report = {
        "run_dir": str(run_dir), "task": policy.run.task, "algo": policy.spec.name, "n_agents": policy.run.n_agents,
        "seed": policy.run.seed, "episodes": episodes, "deterministic": True, "episode_seeds": seeds,
        **_moments(results),
        "cost_threshold": threshold, "learners": sorted(policy.learners),
        "checkpoint_episode": min(policy.checkpoint_episode.values()),
        "training_last": training_tail(run_dir),
        "policy": policy_stats(policy, visited),
    }
    if sampled:
        with torch.random.fork_rng():     # a central learner samples from torch's generator
            torch.manual_seed(0)
            report["sampled"] = _moments([play(policy, s, deterministic=False) for s in seeds])
    report["seconds"] = time.monotonic() - started
    if write:
        write_json(run_dir / "evaluation.json", report)
    return report


def describe(report: dict) -> str:
    line = (f"{report['run_dir']}: {report['algo']} on {report['task']}, checkpoint after episode "
            f"{report['checkpoint_episode']}: return {report['return_mean']:.3f} ± {report['return_std']:.3f}, "
            f"cost {report['cost_mean']:.3f} ± {report['cost_std']:.3f} over {report['episodes']} deterministic "
            f"episodes (b̄ = {report['cost_threshold']:g})")
    tail = report.get("training_last")
    if tail:
        line += (f"; last {len(tail['episodes'])} training episodes: return {tail['return_mean']:.3f} ± "
                 f"{tail['return_std']:.3f}, cost {tail['cost_mean']:.3f} ± {tail['cost_std']:.3f}")
    sampled = report.get("sampled")
    if sampled:
        line += (f"; sampled actions: return {sampled['return_mean']:.3f} ± {sampled['return_std']:.3f}, "
                 f"cost {sampled['cost_mean']:.3f} ± {sampled['cost_std']:.3f}")
    pol = report.get("policy")
    if pol:
        line += (f"; policy entropy {pol['entropy']:.2f} (target {pol['target_entropy']:g}), pre-tanh std "
                 f"{pol['action_std']:.2f}, |tanh(mean)| {pol['deterministic_action_norm']:.2f}, α {pol['alpha']:.3f}")
    return line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--episodes", type=int, default=10, metavar="K", help="evaluation episodes (default 10)")
    parser.add_argument("--sampled", action="store_true",
                        help="also play the K episodes with sampled actions (reported under 'sampled')")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    for run_dir in args.run_dirs:
        try:
            report = evaluate_run(run_dir, args.episodes, sampled=args.sampled)
        except EvalError as err:
            print(f"evaluate: error: {err}", file=sys.stderr)
            return 2
        print(describe(report))
        print(f"  -> {Path(run_dir) / 'evaluation.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
