"""In one process: N DPDAC-ER learners, one gradient step and one consensus round per episode, to see what the
consensus does to the critics. No Zenoh, no processes: the same Learner, replay, Metropolis weights and mix as
the swarm, stepped in turn (the loop of launch/inprocess.py).

    python -m launch.consensus_study --variants literal mixed-targets none --episodes 1000 --out runs/consensus

Variants:

=================  ==========================================================================================
literal            Algorithm 1 as printed: critics, actor and λ averaged; each agent's target critics follow
                   its own critic (``--mix-targets false`` in a swarm)
mixed-targets      the same, and the target critics averaged with the same weights (the swarm's default)
none               no consensus at all (``--graph none``)
=================  ==========================================================================================

Every 100 episodes it prints the mean team return, team cost and reward-critic loss of those episodes; it
writes OUT/<variant>.csv (per episode) and OUT/consensus_study.png (critic loss and return per variant).
A variant takes about 4 minutes per 1,000 episodes at N = 10 on one core of this machine.
"""
from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from launch import spawn


VARIANTS = ("literal", "mixed-targets", "none")
COLUMNS = ("episode", "team_return", "team_cost", "loss_critic_r", "loss_actor", "alpha", "lambda")


def run_variant(variant: str, n: int, task: str, episodes: int, seed: int, hidden: int, critic: str,
                density: float, buffer_size: int, out: Path) -> Path:
    import torch
    torch.set_num_threads(1)
    from agent_node.config import LearnerConfig
    from agent_node.learner import Learner
    from agent_node.replay import EpisodeReplay
    from launch.inprocess import consensus_step, play_episode
    from swarm_tasks import make_env

    env = make_env(task, n_agents=n, max_cycles=25)
    a0 = env.possible_agents[0]
    obs_dim, act_dim = env.observation_space(a0).shape[0], env.action_space(a0).shape[0]
    cfg = LearnerConfig(hidden=hidden, critic=critic, buffer_size=buffer_size,
                        mix_targets=variant == "mixed-targets").resolved(task)
    # seeded as AgentNode.build seeds agent i
    learners = [Learner(agent=i, n_agents=n, obs_dim=obs_dim, act_dim=act_dim, cfg=cfg, episode_length=25,
                        seed=seed * 7919 + i) for i in range(n)]
    replays = [EpisodeReplay(cfg.buffer_size, 25, n, obs_dim, act_dim) for _ in range(n)]
    rngs = [np.random.default_rng([seed, 1000 + i + 1]) for i in range(n)]
    timing = {k: [] for k in ("reset", "act_all", "env_step", "episode", "steps")}
    path = out / f"{variant}.csv"
    t0 = time.monotonic()
    window: list[dict] = []
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        for e in range(episodes):
            ep = play_episode(env, learners, e, seed, timing)
            stats = []
            for i in range(n):
                replays[i].add_episode(ep["obs"], ep["act"], ep["reward"][:, i], ep["cost"][:, i], ep["terminated"])
                if len(replays[i]) >= cfg.batch_size:
                    stats.append(learners[i].update(replays[i].sample(cfg.batch_size, rngs[i])))
            if variant != "none" and stats:
                consensus_step(learners, e, seed, density)
            row = {"episode": e, "team_return": float(ep["reward"].sum(0).mean()),
                   "team_cost": float(ep["cost"].sum(0).mean()), "alpha": learners[0].alpha,
                   "lambda": learners[0].lam}
            for k in ("loss_critic_r", "loss_actor"):
                row[k] = float(np.mean([s[k] for s in stats])) if stats else ""
            writer.writerow(row)
            window.append(row)
            if (e + 1) % 100 == 0 or e + 1 == episodes:
                def m(k):
                    vals = [r[k] for r in window if r[k] != ""]
                    return float(np.mean(vals)) if vals else float("nan")
                print(f"{variant:>13} episode {e + 1:>6}  return {m('team_return'):8.1f}  cost {m('team_cost'):6.2f}  "
                      f"critic loss {m('loss_critic_r'):9.1f}  {time.monotonic() - t0:6.0f} s", flush=True)
                window = []
                fh.flush()
    return path


def _job(args):
    return run_variant(*args)


def plot(paths: dict[str, Path], out_png: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from launch.plots import read_metrics, smooth
    fig, (ax_l, ax_r) = plt.subplots(1, 2, figsize=(11, 4))
    for variant, path in paths.items():
        m = read_metrics(path)
        ok = ~np.isnan(m["loss_critic_r"])
        ax_l.plot(m["episode"][ok], smooth(m["loss_critic_r"][ok], 50), label=variant)
        ax_r.plot(m["episode"], smooth(m["team_return"], 50), label=variant)
    ax_l.set_yscale("log")
    ax_l.set_title("reward-critic loss (50-episode mean)")
    ax_r.set_title("team return (50-episode mean)")
    for ax in (ax_l, ax_r):
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="consensus_study", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--task", default="formation")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--critic", default="gnn", choices=("gnn", "mlp"))
    p.add_argument("--density", type=float, default=0.4)
    p.add_argument("--buffer-size", type=int, default=60_000, help="transitions per agent (the run's whole history)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("runs/consensus_study"))
    a = p.parse_args(argv)
    if a.agents < 2 or a.episodes < 1:
        p.error("--agents must be at least 2 and --episodes at least 1")
    a.out.mkdir(parents=True, exist_ok=True)
    jobs = [(v, a.agents, a.task, a.episodes, a.seed, a.hidden, a.critic, a.density, a.buffer_size, a.out)
            for v in a.variants]
    if a.workers > 1 and len(jobs) > 1:
        with spawn.process_pool(min(a.workers, len(jobs))) as pool:
            paths = dict(zip(a.variants, pool.map(_job, jobs)))
    else:
        paths = {v: _job(j) for v, j in zip(a.variants, jobs)}
    print(f"wrote {', '.join(map(str, paths.values()))} and {plot(paths, a.out / 'consensus_study.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
