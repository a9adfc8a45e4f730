"""How much a compromised agent can do to its neighbours, and what the defences cost: real swarms (one process per
agent, Zenoh on loopback) of the same seed, with and without a poisoning agent and each defence.

    python -m launch.poison_study --out runs/poison --episodes 200

The poisoning agent (``--poison-agents``, red-team fault injection) acts, learns and mixes honestly, but serves
its neighbours λ = λ_max and every other parameter group moved ``--poison-scale`` times its norm in a random
direction, which passes every check a receiver makes by default (λ in [0, λ_max], norm below --max-param-norm).

Variants:

==================  =========================================================================================
clean               nobody attacks, no defence (the reference)
poison              agent 1 poisons, no defence
poison-clip         agent 1 poisons; the others mix with self-centred clipping (--robust-clip τ)
poison-far          agent 1 poisons; the others reject groups farther than d times their own norm
                    (--max-param-distance d)
clean-clip          nobody attacks, clipping on (what the defence costs in learning)
clean-far           nobody attacks, the distance check on
==================  =========================================================================================

It writes OUT/<variant>/ (a run folder each, resumable by running again) and OUT/poison_study.json and prints a
table: the honest agents' λ at the end, the team return and cost over the last quarter of the episodes, the
honest agents' rejections and their mean round time.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from launch import spawn

ROOT = Path(__file__).resolve().parent.parent

VARIANTS = ("clean", "poison", "poison-clip", "poison-far", "clean-clip", "clean-far")


def variant_flags(variant: str, clip: float, distance: float, poisoner: int, scale: float) -> list[str]:
    flags = []
    if variant.startswith("poison"):
        flags += ["--poison-agents", str(poisoner), "--poison-scale", str(scale)]
    if variant.endswith("-clip"):
        flags += ["--robust-clip", str(clip)]
    if variant.endswith("-far"):
        flags += ["--max-param-distance", str(distance)]
    return flags


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def summarize(run: Path, agents: int, honest: list[int]) -> dict:
    """The honest agents' view of one finished run."""
    metrics = read_rows(run / "metrics.csv")
    tail = metrics[-max(1, len(metrics) // 4):]
    out = {"episodes": len(metrics),
           "team_return_last_quarter": float(np.mean([float(r["team_return"]) for r in tail])),
           "team_cost_last_quarter": float(np.mean([float(r["team_cost"]) for r in tail]))}
    lams, rejected_far, rejected_timeout, round_s = [], 0, 0, []
    for i in honest:
        rows = read_rows(run / f"agent_{i}.csv")
        lams.append(float(rows[-1]["lambda"]) if rows[-1]["lambda"] else float("nan"))
        rejected_far += int(rows[-1].get("rejected_far") or 0)
        rejected_timeout += int(rows[-1].get("rejected_timeout") or 0)
        round_s += [float(r["round_s"]) for r in rows if r["round_s"]]
    out.update(honest_lambda_end=lams, honest_lambda_max=float(np.max(lams)),
               honest_rejected_far=rejected_far, honest_rejected_timeout=rejected_timeout,
               honest_round_s_mean=float(np.mean(round_s)) if round_s else float("nan"))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--agents", type=int, default=3)
    p.add_argument("--task", default="formation")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--gradient-steps", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--poisoner", type=int, default=1)
    p.add_argument("--poison-scale", type=float, default=10.0)
    p.add_argument("--clip", type=float, default=1.0, help="τ of --robust-clip")
    p.add_argument("--distance", type=float, default=3.0, help="d of --max-param-distance")
    p.add_argument("--round-timeout-s", type=float, default=1.0,
                   help="a rejected neighbour is a failed link after this wait (keeps the -far variants short)")
    args = p.parse_args(argv)
    if not 0 <= args.poisoner < args.agents:
        p.error(f"--poisoner {args.poisoner} is not an agent of {args.agents}")
    honest = [i for i in range(args.agents) if i != args.poisoner]
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    for variant in args.variants:
        run = args.out / variant
        if not (run / "metrics.csv").exists() or len(read_rows(run / "metrics.csv")) < args.episodes:
            cmd = spawn.module_command("launch.run_swarm", "--quiet",
                   "--agents", str(args.agents), "--task", args.task, "--episodes", str(args.episodes),
                   "--gradient-steps", str(args.gradient_steps), "--seed", str(args.seed),
                   "--round-timeout-s", str(args.round_timeout_s),
                   *variant_flags(variant, args.clip, args.distance, args.poisoner, args.poison_scale))
            cmd += ["--resume", str(run)] if (run / "config.json").exists() else ["--out", str(run)]
            print(f"[{variant}] {' '.join(cmd[3:])}", flush=True)
            rc = spawn.call(cmd, cwd=ROOT)
            if rc != 0:
                print(f"[{variant}] run_swarm exited {rc}; see {run}/logs", file=sys.stderr)
                return rc
        results[variant] = {"flags": variant_flags(variant, args.clip, args.distance, args.poisoner,
                                                    args.poison_scale), **summarize(run, args.agents, honest)}
    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    (args.out / "poison_study.json").write_text(json.dumps({"settings": settings, "results": results}, indent=2))
    print(f"{'variant':<12} {'λ honest (end)':>18} {'return':>8} {'cost':>7} {'far':>5} {'timeouts':>8} {'round s':>8}")
    for variant, r in results.items():
        lam = ", ".join(f"{x:.2f}" for x in r["honest_lambda_end"])
        print(f"{variant:<12} {lam:>18} {r['team_return_last_quarter']:8.2f} {r['team_cost_last_quarter']:7.2f} "
              f"{r['honest_rejected_far']:5d} {r['honest_rejected_timeout']:8d} {r['honest_round_s_mean']:8.3f}")
    print(f"wrote {args.out / 'poison_study.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
