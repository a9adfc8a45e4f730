"""Where each dual test meets b, read from a trained run's cost profile within the episode.

    python -m launch.cost_profile RUN_DIR [RUN_DIR ...] [--episodes K] [--window W]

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

With ``--window W`` (2,000 by default) and a metrics.csv of at least W episodes it also says, over the run's last W
training episodes, how much costlier the buffer's episodes were than those W (older policies played many of
them), what that adds to the buffer's share to first order (``older_transitions``), and the Q̂_c the run logged.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from agent_node.config import discounted_threshold
from agent_node.replay import episode_slots
from launch.csv_store import csv_exists
from launch.evaluate import EvalError, TeamPolicy, episode_seed, play
from launch.plots import read_metrics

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


def older_transitions(episode_costs, buffer_episodes: int, window: int, gamma: float) -> dict:
    """What the buffer's older transitions add to (15)'s buffer mean, to first order.

    Over the run's last ``window`` episodes the buffer holds, at each, the run's last ``buffer_episodes`` episodes,
    many played by older, costlier policies. The critics evaluate Q_c(s, a) at the stored action a, which differs
    from the final policy's G_t there by about c(s, a) - c(s, π(s)) (the state the step leads to being about the
    same). Averaged over the buffer that adds (1 - γ)(ratio - 1) to the buffer's share of 20c, with ratio the
    buffer's mean episode cost over the window's. It leaves out that older policies also visit costlier states."""
    c = np.asarray(episode_costs, dtype=float)
    n = len(c)
    if not 1 <= window <= n or buffer_episodes < 1:
        raise ValueError(f"need 1 <= window <= {n} episodes and a buffer of at least one episode")
    total = np.concatenate([[0.0], np.cumsum(c)])
    ends = np.arange(n - window + 1, n + 1)            # after episode e - 1 the buffer holds [e - B, e)
    starts = np.maximum(0, ends - buffer_episodes)
    buffer_cost = float(((total[ends] - total[starts]) / (ends - starts)).mean())
    window_cost = float(c[-window:].mean())
    if window_cost <= 0:
        raise ValueError(f"the last {window} episodes cost nothing")
    ratio = buffer_cost / window_cost
    return {"buffer_cost": buffer_cost, "window_cost": window_cost, "ratio": ratio,
            "adds": (1.0 - gamma) * (ratio - 1.0)}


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


def describe(run_dir: Path, policy: TeamPolicy, per_step: np.ndarray, window: int) -> str:
    c = per_step.mean(axis=0)
    gamma = policy.cfg.gamma
    tests = dual_tests(c, gamma, policy.cfg.cost_threshold)
    fifths = ", ".join(f"{part.mean():.4f}" for part in np.array_split(c, 5))
    lines = [
        f"{run_dir}: {len(per_step)} sampled episodes, episode cost {tests['episode_cost']:.3f}",
        f"  cost per step by fifth of the episode: {fifths}",
        f"  b = {tests['b']:.4f}; buffer mean (15): {tests['share']['buffer']:.3f} of 20c, meets b at an episode "
        f"cost of {tests['met_at']['buffer']:.3f}; first states (8): {tests['share']['start']:.3f} of 20c, "
        f"meets b at {tests['met_at']['start']:.3f}"]
    metrics = read_metrics(run_dir / "metrics.csv") if csv_exists(run_dir / "metrics.csv") else {}
    costs = metrics.get("team_cost")
    if costs is not None and len(costs) >= window:
        T = policy.run.episode_length
        if costs[-window:].sum() <= 0:
            lines.append(f"  last {window} training episodes cost nothing: no buffer comparison")
            return "\n".join(lines)
        old = older_transitions(costs, episode_slots(policy.cfg.buffer_size, T), window, gamma)
        line = (f"  last {window} training episodes: the buffer's cost {old['buffer_cost']:.3f} per episode, "
                f"{old['ratio']:.2f} times theirs ({old['window_cost']:.3f}); its older actions add {old['adds']:+.3f} "
                f"to the buffer share: {tests['share']['buffer'] + old['adds']:.3f}")
        qc = metrics.get("qc_mean_mean")
        if qc is not None and np.isfinite(qc[-window:]).any():
            logged = np.nanmean(qc[-window:]) / (old["window_cost"] / T / (1.0 - gamma))
            if policy.cfg.dual_states == "buffer":
                line += f" (Q̂_c logged at the buffer test's states: {logged:.3f} of 20c)"
            else:
                line += (f"; Q̂_c logged at the first-state test's states: {logged:.3f} of 20c, against the first-state "
                         f"share {tests['share']['start']:.3f}")
        lines.append(line)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cost_profile", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--episodes", type=int, default=40, metavar="K", help="sampled episodes (default 40)")
    parser.add_argument("--window", type=int, default=2000, metavar="W",
                        help="the run's last W training episodes (metrics.csv) to compare the buffer with "
                             "(default 2000)")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.window < 1:
        parser.error("--window must be >= 1")
    torch.set_num_threads(1)
    for run_dir in args.run_dirs:
        try:
            policy, per_step = profile(run_dir, args.episodes)
            print(describe(run_dir, policy, per_step, args.window))
        except (EvalError, ValueError) as err:
            print(f"cost_profile: error: {err}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
