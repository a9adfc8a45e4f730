"""Milliseconds per DPDAC-ER gradient step with MLP critics vs GNN critics, side by side (not a test).

One step is ``agent_node.learner.Learner.update`` on a random batch: both reward critics (double Q) and the
cost critic on the buffer batch, the actor through all three critics, λ, α and the soft target updates
(``safe`` and ``entropy`` on: the full DPDAC-ER step). The GNN learner is an ordinary ``Learner`` whose
critics, target critics and critic optimizers are swapped on the instance (``install_critics``); learner.py
is not touched. Both learners are timed in turns, ``--steps`` steps at a time, ``--repeats`` times, so that
a change in machine load hits both alike; the table gives medians and the median of the paired ratios.

Run from the repository root: ``python -m bench.bench_critic [--out bench/results/critic.json]``.
"""
from __future__ import annotations

import argparse
import copy
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.nn.utils import parameters_to_vector

from agent_node.config import LearnerConfig
from agent_node.gnn import GNNCritic
from agent_node.learner import Learner
from agent_node.optim import Adam

TARGET_RATIO, TARGET_N = 1.5, 10


def install_critics(learner: Learner, make_critic: Callable[[], torch.nn.Module]) -> None:
    """Replace the learner's Q^r_1, Q^r_2 (and Q^c if safe), their targets and their optimizers, as
    ``Learner.__init__`` builds them, with critics from ``make_critic``."""
    cfg = learner.cfg
    learner.q1, learner.q2 = make_critic(), make_critic()
    learner.q1_target, learner.q2_target = copy.deepcopy(learner.q1), copy.deepcopy(learner.q2)
    learner.critic_r_opt = Adam([*learner.q1.parameters(), *learner.q2.parameters()], lr=cfg.lr_q)
    if cfg.safe:
        learner.qc = make_critic()
        learner.qc_target = copy.deepcopy(learner.qc)
        learner.critic_c_opt = Adam(learner.qc.parameters(), lr=cfg.lr_q)


def random_batch(rng: np.random.Generator, batch: int, n: int, obs_dim: int, act_dim: int) -> dict[str, np.ndarray]:
    f32 = np.float32
    return {"obs": rng.standard_normal((batch, n, obs_dim)).astype(f32),
            "act": rng.uniform(-1.0, 1.0, (batch, n, act_dim)).astype(f32),
            "next_obs": rng.standard_normal((batch, n, obs_dim)).astype(f32),
            "reward": rng.standard_normal(batch).astype(f32),
            "cost": rng.uniform(0.0, 1.0, batch).astype(f32),
            "terminated": np.zeros(batch, bool)}


def n_params(module: torch.nn.Module) -> int:
    return int(parameters_to_vector(module.parameters()).numel())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[3, 10, 20])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--obs-dim", type=int, default=18, help="18: the Swapping task's observation")
    ap.add_argument("--act-dim", type=int, default=2)
    ap.add_argument("--node-dim", type=int, default=None, help="GNNCritic node_dim (default: its own)")
    ap.add_argument("--rounds", type=int, default=1, help="GNNCritic message rounds")
    ap.add_argument("--head-layers", type=int, default=2, help="GNNCritic hidden head layers")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--steps", type=int, default=5, help="steps timed together in one repeat")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("bench/results/critic.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)

    cfg = LearnerConfig(batch_size=args.batch, hidden=args.hidden).resolved("swapping")
    rng = np.random.default_rng(0)
    setups = []
    for n in args.agents:
        def make(gnn: bool, n=n) -> Learner:
            learner = Learner(agent=0, n_agents=n, obs_dim=args.obs_dim, act_dim=args.act_dim, cfg=cfg,
                              episode_length=25, seed=0)
            if gnn:
                install_critics(learner, lambda: GNNCritic(n, args.obs_dim, args.act_dim, args.hidden,
                                                           node_dim=args.node_dim, rounds=args.rounds,
                                                           head_layers=args.head_layers))
            return learner
        learners = {"mlp": make(False), "gnn": make(True)}
        batch = random_batch(rng, args.batch, n, args.obs_dim, args.act_dim)
        for learner in learners.values():
            for _ in range(args.warmup):
                learner.update(batch)
        setups.append((n, learners, batch))

    samples = {(n, k): [] for n, learners, _ in setups for k in learners}
    for _ in range(args.repeats):
        for n, learners, batch in setups:
            for kind, learner in learners.items():
                start = time.perf_counter()
                for _ in range(args.steps):
                    learner.update(batch)
                samples[(n, kind)].append((time.perf_counter() - start) / args.steps * 1e3)

    rows = []
    for n, learners, _ in setups:
        mlp, gnn = np.array(samples[(n, "mlp")]), np.array(samples[(n, "gnn")])
        rows.append({"n_agents": n, "mlp_ms": float(np.median(mlp)), "gnn_ms": float(np.median(gnn)),
                     "ratio_of_medians": float(np.median(gnn) / np.median(mlp)),
                     "ratio_paired_median": float(np.median(gnn / mlp)),
                     "mlp_critic_params": n_params(learners["mlp"].q1),
                     "gnn_critic_params": n_params(learners["gnn"].q1),
                     "mlp_samples_ms": mlp.round(4).tolist(), "gnn_samples_ms": gnn.round(4).tolist()})

    print(f"DPDAC-ER gradient step (safe + entropy), batch {args.batch}, hidden {args.hidden}, obs {args.obs_dim}, "
          f"act {args.act_dim}, 1 thread, median of {args.repeats} x {args.steps} steps")
    print(f"{'N':>4} {'MLP ms':>9} {'GNN ms':>9} {'GNN/MLP':>8} {'paired':>7} {'MLP params':>11} {'GNN params':>11}")
    for r in rows:
        print(f"{r['n_agents']:>4} {r['mlp_ms']:>9.2f} {r['gnn_ms']:>9.2f} {r['ratio_of_medians']:>8.2f} "
              f"{r['ratio_paired_median']:>7.2f} {r['mlp_critic_params']:>11} {r['gnn_critic_params']:>11}")
    at_target = [r for r in rows if r["n_agents"] == TARGET_N]
    verdict = None
    if at_target:
        verdict = at_target[0]["ratio_paired_median"] <= TARGET_RATIO
        print(f"target GNN/MLP <= {TARGET_RATIO} at N = {TARGET_N}: {'met' if verdict else 'NOT met'}")

    gnn_cfg = {"node_dim": GNNCritic(2, args.obs_dim, args.act_dim, args.hidden, node_dim=args.node_dim).node_dim,
               "rounds": args.rounds, "head_layers": args.head_layers}
    result = {"config": {"batch": args.batch, "hidden": args.hidden, "obs_dim": args.obs_dim,
                         "act_dim": args.act_dim, "repeats": args.repeats, "steps": args.steps,
                         "threads": torch.get_num_threads(), "safe": cfg.safe, "entropy": cfg.entropy,
                         "gnn": gnn_cfg},
              "env": {"torch": torch.__version__, "python": platform.python_version(),
                      "machine": platform.machine(), "processor": platform.processor()},
              "target": {"n_agents": TARGET_N, "max_ratio": TARGET_RATIO, "met": verdict},
              "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
