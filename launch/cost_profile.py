"""Where each dual test meets b, read from a trained run's cost profile within the episode.

    python -m launch.cost_profile RUN_DIR [RUN_DIR ...] [--episodes K]

λ's step compares the discounted threshold b = (1 − γ^T) b̄ / ((1 − γ) T) with the cost critics' Q̂_c, averaged
over the batch's transitions, t uniform in 0..T−1 ((15), ``dual_states=buffer``), or at the episodes' first
transitions ((8), ``dual_states=start``). A critic that bootstraps past the truncation at T estimates, at step t,

    G_t = Σ_{k < T−t} γ^k c_{t+k} + γ^{T−t} c_∞ / (1 − γ),

with c_t the cost per step and c_∞ the cost per step the episode ends at (here the mean of its last five steps).
This plays K episodes of the run's final policies with sampled actions, as training acts (the seeds and noise of
``evaluate.py --sampled``), averages the team cost per step over them, and prints mean_t G_t and G_0 as shares
of 20c = c̄ / (1 − γ), the estimate a cost spread evenly over the episode would give. If the profile kept its
shape, each test would be met at the episode cost T b (1 − γ) / share; for an even profile both shares are 1
and that is (1 − γ^T) b̄. A front-loaded cost (Formation: the ring starts away from the landmark) makes the
buffer's share small and its test lenient; the first states' share is then above 1 and their test strict.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from agent_node.config import discounted_threshold
from launch.evaluate import EvalError, TeamPolicy, episode_seed, play

TAIL_STEPS = 5


def cost_to_go(costs: np.ndarray, gamma: float, tail_steps: int = TAIL_STEPS) -> np.ndarray:
    """G_t for each step t of the cost profile ``costs`` (T,), bootstrapped past T with the mean of its last
    ``tail_steps`` steps as the cost per step from there on."""
    c = np.asarray(costs, dtype=float)
    T = len(c)
    tail = c[-tail_steps:].mean() / (1.0 - gamma)
    G = np.empty(T)
    ahead = tail
    for t in range(T - 1, -1, -1):
        ahead = c[t] + gamma * ahead
        G[t] = ahead
    return G


def dual_tests(costs: np.ndarray, gamma: float, b_bar: float, tail_steps: int = TAIL_STEPS) -> dict:
    """For the cost profile ``costs`` (T,): b, the shares of 20c that (15)'s buffer mean and (8)'s first state
    estimate, and the episode cost at which each would meet b if the profile kept its shape."""
    c = np.asarray(costs, dtype=float)
    T = len(c)
    b = discounted_threshold(b_bar, gamma, T)
    G = cost_to_go(c, gamma, tail_steps)
    even = c.mean() / (1.0 - gamma)
    if even <= 0:
        raise ValueError("the episodes cost nothing: no share of 20c to compute")
    shares = {"buffer": float(G.mean() / even), "start": float(G[0] / even)}
    return {"b": b, "episode_cost": float(c.sum()), "share": shares,
            "met_at": {k: T * b * (1.0 - gamma) / v for k, v in shares.items()}}


def profile(run_dir: Path, episodes: int) -> tuple[TeamPolicy, np.ndarray]:
    """The run's policies and the team cost per step, (episodes, T), of ``episodes`` sampled episodes."""
    policy = TeamPolicy(run_dir)
    rows = []
    with torch.random.fork_rng():     # the same noise as evaluate.py --sampled
        torch.manual_seed(0)
        for k in range(episodes):
            steps: list[float] = []
            play(policy, episode_seed(policy.run.seed, k), deterministic=False, step_costs_out=steps)
            rows.append(steps)
    return policy, np.array(rows)


def describe(run_dir: Path, policy: TeamPolicy, per_step: np.ndarray) -> str:
    c = per_step.mean(axis=0)
    tests = dual_tests(c, policy.cfg.gamma, policy.cfg.cost_threshold)
    fifths = ", ".join(f"{part.mean():.4f}" for part in np.array_split(c, 5))
    return "\n".join([
        f"{run_dir}: {len(per_step)} sampled episodes, episode cost {tests['episode_cost']:.3f}",
        f"  cost per step by fifth of the episode: {fifths}",
        f"  b = {tests['b']:.4f}; buffer mean (15): {tests['share']['buffer']:.3f} of 20c, meets b at an episode "
        f"cost of {tests['met_at']['buffer']:.3f}; first states (8): {tests['share']['start']:.3f} of 20c, "
        f"meets b at {tests['met_at']['start']:.3f}"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cost_profile", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--episodes", type=int, default=40, metavar="K", help="sampled episodes (default 40)")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    torch.set_num_threads(1)
    for run_dir in args.run_dirs:
        try:
            policy, per_step = profile(run_dir, args.episodes)
            print(describe(run_dir, policy, per_step))
        except (EvalError, ValueError) as err:
            print(f"cost_profile: error: {err}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
