"""Appendix H in one process: the theoretical DPDAC (6)-(8) on the toy game, against its two comparison runs.

    python -m launch.toy_study --agents 10 --threshold 4 --iterations 15000 --seeds 0 1 2 3 4 --out /tmp/toy_study

Variants (all with the same linear model and, except the centralized actor's, the same step sizes,
``agent_node.linear``):

* ``dpdac``: decentralized DPDAC, N ``LinearDPDAC`` learners, each updating on its own reward and cost,
  then one consensus round per iteration over a random graph G_t (``swarm_consensus.graph.sample_graph``, 18 links
  for N = 10, i.e. density 0.4) with the Metropolis weights (52): x_i <- Σ_j w_t(i, j) x̃_j, i.e. X <- W_t X
  (the same average ``swarm_consensus.mixing.mix`` computes in the distributed node);
* ``centralized``: one ``CentralizedLinearDPDAC`` acting for every agent on the team-mean reward and cost,
  with its own actor step size ``--central-lr-actor`` (default 0.005, a quarter of the decentralized 0.02):
  its single Adam step on the full shared-policy score moves θ faster than the network average of N agents'
  separately normalised Adam steps does; at 0.02 it oscillated harder and in 1 of 5 seeds collapsed to
  "all 0" for a while (it recovered, and the targets were still met). ``--central-lr-actor 0.02`` compares;
* ``unconstrained``: decentralized, ``safe=False`` (Hu et al., 2024: no cost critic, no λ).

An iteration is one episode of the one-step game: act, step, update, consensus. Per variant and seed it
writes OUT/<variant>_seed<k>.csv (iteration, reward, cost, lambda: team means of the realised reward and cost
and the agents' mean λ; expected_reward and expected_cost: their expectations under the joint policy that
acted), OUT/toy_study.png (Figure 3 style: mean ± std over seeds of the smoothed curves, with the optimum
min(N/2, b) and the threshold b) and OUT/summary.json, and prints the means over the last 10% of iterations.
"""
from __future__ import annotations

import argparse
import csv
import json
import time
from dataclasses import asdict, fields, replace
from pathlib import Path

import numpy as np

from launch import spawn
from launch.plots import smooth
from agent_node.linear import CentralizedLinearDPDAC, LinearConfig, LinearDPDAC
from swarm_tasks import make_env, optimal_reward
from swarm_consensus.graph import metropolis_weights, n_links, sample_graph

VARIANTS = ("dpdac", "centralized", "unconstrained")
LABELS = {"dpdac": "DPDAC (decentralized, ours)", "centralized": "centralized DPDAC",
          "unconstrained": "decentralized, unconstrained (Hu et al.)"}
CENTRAL_LR_ACTOR = 0.005
COLUMNS = ("iteration", "reward", "cost", "lambda", "expected_reward", "expected_cost")


def run_variant(variant: str, n_agents: int, threshold: float, iterations: int, seed: int,
                cfg: LinearConfig | None = None, density: float = 0.4, graph_mode: str = "random",
                central_lr_actor: float | None = CENTRAL_LR_ACTOR) -> dict:
    """One run; returns the per-iteration columns of COLUMNS as arrays. ``central_lr_actor`` (None: the
    config's lr_actor) is the centralized learner's actor step size."""
    if variant not in VARIANTS:
        raise ValueError(f"variant {variant!r} not in {VARIANTS}")
    cfg = replace(cfg or LinearConfig(), cost_threshold=threshold, safe=variant != "unconstrained")
    if variant == "centralized" and central_lr_actor is not None:
        cfg = replace(cfg, lr_actor=central_lr_actor)
    env = make_env("toy", n_agents=n_agents)
    obs, _ = env.reset(seed=seed)
    names = list(env.possible_agents)
    obs_dim = env.observation_space(names[0]).shape[0]
    n_actions = int(env.action_space(names[0]).n)
    if variant == "centralized":
        central = CentralizedLinearDPDAC(n_agents=n_agents, obs_dim=obs_dim, n_actions=n_actions, cfg=cfg, seed=seed)
        agents = []
    else:
        central = None
        agents = [LinearDPDAC(agent=i, n_agents=n_agents, obs_dim=obs_dim, n_actions=n_actions, cfg=cfg, seed=seed)
                  for i in range(n_agents)]
    out = {name: np.zeros(iterations) for name in COLUMNS}
    for t in range(iterations):
        obs_ND = np.stack([obs[name] for name in names]).astype(np.float64)
        sign_N = np.sign(obs_ND[:, 0])  # toy: s_j = o_j[0]; E[R] = Σ_j sign(s_j) π(1|o_j), E[C] = Σ_j π(1|o_j)
        if central is not None:
            p1_N = central.probs(obs_ND)[:, 1]
            actions_N = central.act_all(obs_ND)
        else:
            p1_N = np.array([ag.probs(obs_ND[i])[1] for i, ag in enumerate(agents)])
            actions_N = np.array([ag.act(obs_ND[i]) for i, ag in enumerate(agents)])
        next_obs, rewards, terms, truncs, infos = env.step({name: int(a) for name, a in zip(names, actions_N)})
        next_obs_ND = np.stack([next_obs[name] for name in names]).astype(np.float64)
        r_N = np.array([rewards[name] for name in names], dtype=np.float64)
        c_N = np.array([infos[name]["cost"] for name in names], dtype=np.float64)
        terminated = all(terms.values())
        if central is not None:
            central.update(obs_ND, actions_N, float(r_N.mean()), float(c_N.mean()), next_obs_ND, terminated)
            lam = central.lam
        else:
            for i, ag in enumerate(agents):
                ag.update(obs_ND, actions_N, float(r_N[i]), float(c_N[i]), next_obs_ND, terminated)
            w_NN = metropolis_weights(sample_graph(n_agents, t, seed, mode=graph_mode, density=density))
            vecs = [ag.consensus_vectors() for ag in agents]
            mixed = {k: w_NN @ np.stack([v[k] for v in vecs]).astype(np.float64) for k in vecs[0]}
            for i, ag in enumerate(agents):
                ag.load_consensus_vectors({k: x[i].astype(np.float32) for k, x in mixed.items()})
            lam = float(np.mean([ag.lam for ag in agents]))
        for name, value in zip(COLUMNS, (t, r_N.mean(), c_N.mean(), lam, sign_N @ p1_N, p1_N.sum())):
            out[name][t] = value
        obs = next_obs if not (terminated or all(truncs.values())) else env.reset()[0]
    return out


def tail_means(run: dict, fraction: float = 0.1) -> dict[str, float]:
    k = max(1, int(round(fraction * len(run["reward"]))))
    return {name: float(np.mean(run[name][-k:])) for name in COLUMNS[1:]}


def write_csv(path: Path, run: dict) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for row in zip(*(run[name] for name in COLUMNS)):
            w.writerow([int(row[0]), *(f"{x:.6g}" for x in row[1:])])


def plot(runs: dict[str, list[dict]], n_agents: int, threshold: float, out_png: Path, window: int) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(11, 4))
    colours = {"unconstrained": "tab:blue", "centralized": "tab:green", "dpdac": "tab:red"}
    for variant, seed_runs in runs.items():
        for ax, key in ((ax_r, "reward"), (ax_c, "cost")):
            ys = np.stack([smooth(r[key], window) for r in seed_runs])
            x = seed_runs[0]["iteration"]
            mean, std = ys.mean(axis=0), ys.std(axis=0)
            ax.plot(x, mean, color=colours[variant], label=LABELS[variant], lw=1.2)
            ax.fill_between(x, mean - std, mean + std, color=colours[variant], alpha=0.2, lw=0)
    ax_r.axhline(optimal_reward(n_agents, threshold), ls=":", color="k", label=f"optimum min(N/2, b) = "
                 f"{optimal_reward(n_agents, threshold):g}")
    ax_c.axhline(threshold, ls=":", color="k", label=f"threshold b = {threshold:g}")
    n_seeds = len(next(iter(runs.values())))
    for ax, title in ((ax_r, "team reward"), (ax_c, "team cost")):
        ax.set_xlabel("iteration")
        ax.set_title(f"{title} (N = {n_agents}, mean ± std over {n_seeds} seeds, window {window})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right" if ax is ax_r else "upper right")
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png


def _job(args):
    variant, n_agents, threshold, iterations, seed, cfg, density, central_lr_actor = args
    t0 = time.perf_counter()
    run = run_variant(variant, n_agents, threshold, iterations, seed, cfg, density,
                      central_lr_actor=central_lr_actor)
    return variant, seed, run, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--threshold", type=float, default=4.0, help="cost threshold b")
    p.add_argument("--iterations", type=int, default=15000, help="episodes (= steps) per run")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--density", type=float, default=0.4, help="share of all links per round (0.4: 18 of 45)")
    p.add_argument("--central-lr-actor", type=float, default=CENTRAL_LR_ACTOR,
                   help="actor step size of the centralized learner (its other settings are the shared ones)")
    p.add_argument("--workers", type=int, default=2, help="runs in parallel (processes)")
    p.add_argument("--window", type=int, default=0, help="plot smoothing window (0: 2%% of iterations)")
    p.add_argument("--out", type=Path, default=Path("/tmp/toy_study"))
    for f in fields(LinearConfig):  # every hyperparameter except those the study sets itself
        if f.name in ("cost_threshold", "safe"):
            continue
        kind = {bool: lambda s: s.lower() in ("1", "true", "yes")}.get(type(f.default), type(f.default))
        p.add_argument(f"--{f.name.replace('_', '-')}", type=kind, default=f.default, help=f.metadata["help"])
    args = p.parse_args(argv)
    cfg = LinearConfig(**{f.name: getattr(args, f.name) for f in fields(LinearConfig)
                          if f.name not in ("cost_threshold", "safe")})
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"toy study: N={args.agents}, b={args.threshold}, T={args.iterations}, seeds={args.seeds}, "
          f"{n_links(args.agents, args.density)} links per round; {cfg}; centralized lr_actor "
          f"{args.central_lr_actor}", flush=True)

    jobs = [(v, args.agents, args.threshold, args.iterations, s, cfg, args.density, args.central_lr_actor)
            for v in args.variants for s in args.seeds]
    t0 = time.perf_counter()
    runs: dict[str, list[dict]] = {v: [] for v in args.variants}
    results = {}
    if args.workers > 1:
        with spawn.process_pool(args.workers) as pool:
            done = list(pool.map(_job, jobs))
    else:
        done = [_job(j) for j in jobs]
    for variant, seed, run, secs in done:
        runs[variant].append(run)
        write_csv(args.out / f"{variant}_seed{seed}.csv", run)
        results.setdefault(variant, {})[seed] = {**tail_means(run), "seconds": secs}
    wall = time.perf_counter() - t0

    window = args.window or max(1, args.iterations // 50)
    png = plot(runs, args.agents, args.threshold, args.out / "toy_study.png", window)
    print(f"\nmeans over the last 10% of {args.iterations} iterations (optimum reward "
          f"{optimal_reward(args.agents, args.threshold):g}, threshold {args.threshold:g}):")
    print(f"{'variant':<14} {'seed':>4} {'reward':>8} {'cost':>8} {'lambda':>8} {'E[R]':>8} {'E[C]':>8} {'secs':>6}")
    for variant in args.variants:
        for seed in args.seeds:
            m = results[variant][seed]
            print(f"{variant:<14} {seed:>4} {m['reward']:8.3f} {m['cost']:8.3f} {m['lambda']:8.3f} "
                  f"{m['expected_reward']:8.3f} {m['expected_cost']:8.3f} {m['seconds']:6.1f}")
    print(f"wall time {wall:.1f} s ({args.workers} worker processes); plot {png}")
    summary = {"agents": args.agents, "threshold": args.threshold, "iterations": args.iterations,
               "seeds": args.seeds, "density": args.density, "links": n_links(args.agents, args.density),
               "config": asdict(cfg), "central_lr_actor": args.central_lr_actor, "wall_s": wall,
               "results": {v: {str(s): m for s, m in r.items()} for v, r in results.items()}, "plot": str(png)}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
