"""Publish experiment results in the repository (``results/``), and regenerate their tables and plots.

Two steps. ``collect`` copies, from run folders, what a reader needs and git can hold: ``metrics.csv`` (per
episode: team return and cost, λ and α per agent, losses, disagreement, timings), ``config.json`` (every
resolved setting) and ``experiment.json`` (the grid's entry: the config in the paper's names and the exact
run_swarm flags), plus ``run_info.json`` (episodes done, the wall time of each launcher attempt read from
run_swarm.log, the machine) and, where the grid evaluated the run, ``evaluation.json`` (the deterministic
evaluation of launch/evaluate.py). Checkpoints, replay buffers and logs stay behind. The CSV's numbers are copied
with 7 significant digits (float32 parameters carry no more; it halves the files), integers as they are, and
stored xz-compressed as ``metrics.csv.xz`` (a quarter of the size); every loader reads ``x.csv`` or
``x.csv.xz`` alike (launch/csv_store.py). A run with fewer episodes than its config's M (stopped, or still
running) is skipped with a line saying so; ``--partial`` copies it, and the tables show its episodes as
"done of planned".

    python -m launch.publish_results collect runs/paper --out results/fig1     # layout <task>/<algo>/seed<k>/

``report`` reads only the committed files and rewrites, in ``results/``:

    fig1.png        Figure 1 style: per task a cost panel (threshold dashed) above a return panel, one line per
                    algorithm, mean ± std over seeds (launch/experiment_plots.py); likewise <name>.png for every
                    other folder of run folders in results/ (e.g. results/ablation_targets/); a folder named
                    for a figure of launch/figures.py with a plot (fig1[_...], fig5, fig6, fig7, fig8, fig9) is
                    drawn as that figure, e.g. fig6_20k/ as Figure 6 (a line and dashed b̄ per threshold)
    fig1_lambda.png where a folder's runs learn λ, <name>_lambda.png: λ (log scale) above the cost critics' Q̂_c
                    that λ's step tests, with b dashed, for the runs whose metrics.csv has it (a figure's
                    folder: its lines named and coloured as in the figure)
    fig3.png        Figure 3 style: the toy game of appendix H (results/toy/*.csv.xz, launch/toy_study.py)
    summary.json    the numbers of the tables below
    README.md       the blocks between ``<!-- generated:NAME -->`` and ``<!-- end:NAME -->`` (``fig1`` and the
                    other run-folder folders by name, ``toy``): per task and algorithm the final return and final
                    cost (mean over the last 10% of the episodes each run did, then mean ± std over seeds), the
                    threshold b̄, whether the constraint holds, the share of the final episodes that met it
                    on their own, and λ after the last episode (mean over agents, then over seeds);
                    ``<name>_eval`` for the folders whose runs have evaluation.json: per task and algorithm
                    the deterministic evaluation's return and cost, mean ± std over seeds, and where the
                    reports have them (``evaluate.py --sampled``) the sampled actions' return and
                    cost and the policies' entropy against H_0, pre-tanh std, |tanh(mean)| and α; the prose
                    around the blocks is left as it is; ``<name>_spans``, where the README has its marker:
                    per run the mean cost and return over each tenth of its episodes, its lowest 200-episode
                    mean cost and where that began, and log λ's rate per episode in units of l_λ

    python -m launch.publish_results report results

"Holds" means the mean over seeds of the final cost is at most b̄, strictly (the margin cost − b̄ is printed
next to it); the table also counts the seeds whose own final cost is at most b̄. A run that has not done all its episodes is reported with the episodes it did.

``course`` prints, per run folder, the figures the prose beside the tables quotes: the mean cost and return
per span of episodes, the lowest and highest moving-mean cost and where those windows start, where the
moving mean first rises above each of ``--levels`` (strictly; a window whose mean equals a level is not
above it), and the final means and those of the last episodes.

    python -m launch.publish_results course results/fig1_20k/swapping/dac-er --levels 1 5 10
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

from agent_node.algorithms import ALGORITHMS
from agent_node.config import discounted_threshold
from launch.common import machine
from launch.csv_store import copy_csv_rounded, csv_exists, find_csv
from launch.experiment.summary import evaluation_outdated
from launch.experiment_config import TASKS
from launch.experiment_plots import (ALGO_NAMES, TASK_NAMES, dual_panels, find_runs, has_column,
                                    learning_curves, variant_label)
from launch.figures import FIGURES
from launch.plots import read_metrics, smooth
from swarm_proto.config import cost_threshold

RUN_FILES = ("metrics.csv", "config.json", "experiment.json")
TAIL_FRACTION = 0.1
TOY_VARIANTS = ("dpdac", "centralized", "unconstrained")
TOY_NAMES = {"dpdac": "DPDAC (decentralized, linear)", "centralized": "DPDAC, centralized",
             "unconstrained": "unconstrained (Hu et al.)"}
ALGO_ORDER = ("dpdac-er", "dpdac", "masac-lag", "dac-er", "masac")
WALL_RE = re.compile(r"^wall time ([0-9.]+) s$", re.M)


class PublishError(ValueError):
    """A results folder that cannot be collected or reported; the message says which file and why."""


# --- collect -----------------------------------------------------------------------------------------------------
def run_info(run_dir: Path, host: dict, metrics: dict) -> dict:
    log = run_dir / "run_swarm.log"
    walls = [float(w) for w in WALL_RE.findall(log.read_text())] if log.exists() else []
    exp = json.loads((run_dir / "experiment.json").read_text())
    return {"episodes_done": int(len(metrics.get("episode", []))), "episodes_planned": int(exp["config"]["M"]),
            "attempt_wall_s": walls, "wall_s": float(sum(walls)),
            "episode_s_sum": float(np.sum(metrics["episode_s"])) if "episode_s" in metrics else None,
            "machine": host}


def collect(sources: list[Path], out: Path, say=print, variant: dict | None = None,
            partial: bool = False) -> list[Path]:
    """Copy every run folder (one with metrics.csv and experiment.json) below ``sources`` into ``out``, in the
    <task>/<label>/seed<k> layout. ``variant`` (settings such as {"mix_targets": False}) is recorded in the copy's
    experiment.json as the run's variant, for a run made before the setting had a flag; it joins the label.
    A run with fewer episodes than its config's M (stopped, or still running) is skipped, and said so, unless
    ``partial``: then it is copied and the tables show it as "done of planned"."""
    written, unfinished = [], []
    host = machine()   # bench/common.py: CPU model, cores, memory, versions; the same for every run copied
    for source in sources:
        source = Path(source)
        if not source.exists():
            raise PublishError(f"{source}: no such folder")
        for run_dir in find_csv(source, "metrics.csv"):
            if not (run_dir / "experiment.json").exists():
                say(f"skipped {run_dir}: no experiment.json (not a run_experiment run folder)")
                continue
            exp = json.loads((run_dir / "experiment.json").read_text())
            metrics = read_metrics(run_dir / "metrics.csv")
            done, planned = len(metrics.get("episode", [])), int(exp["config"]["M"])
            if done < planned and not partial:
                say(f"skipped {run_dir}: unfinished, {done} of {planned} episodes (--partial copies it anyway)")
                unfinished.append(run_dir)
                continue
            if variant:
                exp["overrides"] = {**exp.get("overrides", {}), **variant}
                exp["label"] = variant_label(exp["algo"], exp["overrides"])
                exp["variant_recorded_by"] = "publish_results collect --variant"
            dest = out / exp["task"] / exp["label"] / f"seed{exp['seed']}"
            dest.mkdir(parents=True, exist_ok=True)
            for name in RUN_FILES:
                if name.endswith(".csv"):
                    copy_csv_rounded(run_dir / name, dest / name)
                elif (run_dir / name).exists():
                    shutil.copy2(run_dir / name, dest / name)
            (dest / "experiment.json").write_text(json.dumps(exp, indent=2) + "\n")
            evaluation = run_dir / "evaluation.json"
            (dest / "evaluation.json").unlink(missing_ok=True)   # never keep an earlier copy's evaluation
            if evaluation.exists():
                if evaluation_outdated(run_dir):
                    say(f"{run_dir}: evaluation.json is older than the checkpoints, not copied")
                else:
                    try:
                        evaluated = json.loads(evaluation.read_text())
                    except json.JSONDecodeError as err:
                        raise PublishError(f"{evaluation}: not JSON ({err})") from None
                    evaluated.pop("run_dir", None)                # a path on the machine that ran it
                    (dest / "evaluation.json").write_text(json.dumps(evaluated, indent=2) + "\n")
            info = run_info(run_dir, host, metrics)
            (dest / "run_info.json").write_text(json.dumps(info, indent=2) + "\n")
            say(f"{dest}: {info['episodes_done']}/{info['episodes_planned']} episodes, "
                f"{info['wall_s'] / 3600:.2f} h of launcher wall time")
            written.append(dest)
    if not written:
        what = f"only unfinished run folders ({len(unfinished)}; --partial copies them)" if unfinished else \
            "no run folders (metrics.csv + experiment.json)"
        raise PublishError(f"{what} below {', '.join(map(str, sources))}")
    return written


# --- report ------------------------------------------------------------------------------------------------------
def tail_mean(values: np.ndarray, fraction: float = TAIL_FRACTION) -> float:
    k = max(1, int(round(fraction * len(values))))
    return float(np.mean(values[-k:]))


def _group_order(key: tuple[str, str]) -> tuple:
    task, label = key
    algo = label.split("+")[0]
    return (TASKS.index(task) if task in TASKS else 99,
            ALGO_ORDER.index(algo) if algo in ALGO_ORDER else 99, label)


def run_rows(runs: list) -> list[dict]:
    """The table rows of a folder's runs (``find_runs``), one per task and label, over its seeds."""
    runs = [r for r in runs if len(r.metrics.get("episode", []))]
    groups: dict[tuple[str, str], list] = {}
    for r in runs:
        groups.setdefault((r.task, r.label), []).append(r)

    rows = []
    for task, label in sorted(groups, key=_group_order):
        rs = sorted(groups[(task, label)], key=lambda r: r.seed)
        ret = np.array([tail_mean(r.metrics["team_return"]) for r in rs])
        cost = np.array([tail_mean(r.metrics["team_cost"]) for r in rs])
        threshold = rs[0].threshold
        infos = [json.loads((r.path / "run_info.json").read_text()) if (r.path / "run_info.json").exists() else {}
                 for r in rs]
        rows.append({
            "task": task, "label": label, "algo": rs[0].algo, "seeds": [r.seed for r in rs],
            "episodes": [int(len(r.metrics["episode"])) for r in rs],
            "episodes_planned": [i.get("episodes_planned") for i in infos],
            "final_return_mean": float(ret.mean()), "final_return_std": float(ret.std()),
            "final_cost_mean": float(cost.mean()), "final_cost_std": float(cost.std()),
            "final_return_per_seed": ret.tolist(), "final_cost_per_seed": cost.tolist(),
            "cost_threshold": threshold,
            "holds": None if threshold is None else bool(cost.mean() <= threshold),
            "seeds_within": None if threshold is None else int(np.sum(cost <= threshold)),
            # the share of the final episodes whose own cost met b̄ (the constraint bounds the expected cost)
            "episodes_within": None if threshold is None else float(np.mean(
                [tail_mean(np.asarray(r.metrics["team_cost"]) <= threshold) for r in rs])),
            "wall_h": [round(i["wall_s"] / 3600, 3) if i.get("wall_s") else None for i in infos],
            # λ after the last episode (mean over agents); an unconstrained algorithm has no λ to report
            "lambda_end_per_seed": lambda_end(rs),
        })
    return rows


def learns_lambda(run) -> bool:
    """A constrained algorithm's run with its λ logged (an unconstrained one has no λ to report)."""
    spec = ALGORITHMS.get(run.algo)
    return spec is not None and spec.safe and "lambda_mean" in run.metrics


def lambda_end(runs: list) -> list[float] | None:
    if not all(learns_lambda(r) for r in runs):
        return None
    return [float(np.asarray(r.metrics["lambda_mean"], dtype=float)[-1]) for r in runs]


def display_name(r: dict) -> str:
    """The algorithm's name as the paper writes it, with the variant's settings after it."""
    return ALGO_NAMES.get(r["algo"], r["algo"]) + r["label"][len(r["algo"]):]


def _row_cells(r: dict) -> tuple[str, str, str]:
    """The cells every table shares: the algorithm's display name, b̄, and the seeds within b̄."""
    name = display_name(r)
    threshold = "n/a" if r["cost_threshold"] is None else format(r["cost_threshold"], "g")
    within = "n/a" if r["seeds_within"] is None else f"{r['seeds_within']}/{len(r['seeds'])}"
    return name, threshold, within


def runs_markdown(rows: list[dict]) -> str:
    """The runs table; one table per task, each under the task's name, when the rows span several tasks."""
    tasks = list(dict.fromkeys(r["task"] for r in rows))     # in the rows' order (``_group_order``)
    if len(tasks) > 1:
        return "\n".join(f"**{TASK_NAMES.get(t, t)}**\n\n" + runs_markdown([r for r in rows if r["task"] == t])
                         for t in tasks)
    lines = ["| task | algorithm | seeds | episodes | final return | final cost | b̄ | cost − b̄ | constraint holds | "
             "seeds within b̄ | final episodes within b̄ | λ at the end | wall time per run (h) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        done = sorted(set(r["episodes"]))
        planned = sorted({p for p in r["episodes_planned"] if p})
        episodes = "/".join(map(str, done)) + (f" of {'/'.join(map(str, planned))}" if planned and planned != done
                                               else "")
        holds = "n/a" if r["holds"] is None else ("yes" if r["holds"] else "**no**")
        walls = ", ".join(f"{w:.2f}" for w in r["wall_h"] if w is not None) or "n/a"
        name, threshold, within = _row_cells(r)
        share = "n/a" if r.get("episodes_within") is None else f"{100 * r['episodes_within']:.0f}%"
        margin = "n/a" if r["cost_threshold"] is None else f"{r['final_cost_mean'] - r['cost_threshold']:+.3f}"
        lam = r.get("lambda_end_per_seed")
        lam = "n/a" if not lam else f"{np.mean(lam):.2f} ± {np.std(lam):.2f}"
        lines.append(f"| {TASK_NAMES.get(r['task'], r['task'])} | {name} | {len(r['seeds'])} | {episodes} | "
                     f"{r['final_return_mean']:.2f} ± {r['final_return_std']:.2f} | "
                     f"{r['final_cost_mean']:.3f} ± {r['final_cost_std']:.3f} | "
                     f"{threshold} | {margin} | {holds} | {within} | {share} | {lam} | {walls} |")
    return "\n".join(lines) + "\n"


POLICY_KEYS = ("entropy", "target_entropy", "action_std", "deterministic_action_norm", "alpha")


def eval_rows(runs: list) -> list[dict]:
    """Per task and label, over the seeds that have evaluation.json: the deterministic evaluation's means."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in runs:
        path = r.path / "evaluation.json"
        if path.exists():
            try:
                ev = json.loads(path.read_text())
                entry = {"seed": r.seed, "algo": r.algo, "threshold": r.threshold, "episodes": int(ev["episodes"]),
                         "return": float(ev["return_mean"]), "cost": float(ev["cost_mean"]),
                         "checkpoint_episode": ev.get("checkpoint_episode")}
                if ev.get("sampled"):
                    entry["sampled"] = (float(ev["sampled"]["return_mean"]), float(ev["sampled"]["cost_mean"]))
                if ev.get("policy"):
                    entry["policy"] = {k: float(ev["policy"][k]) for k in POLICY_KEYS}
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
                raise PublishError(f"{path}: not an evaluation report ({err})") from None
            groups.setdefault((r.task, r.label), []).append(entry)
    rows = []
    for (task, label), es in sorted(groups.items(), key=lambda kv: _group_order(kv[0])):
        es.sort(key=lambda e: e["seed"])
        ret, cost = np.array([e["return"] for e in es]), np.array([e["cost"] for e in es])
        threshold = es[0]["threshold"]
        rows.append({"task": task, "label": label, "algo": es[0]["algo"], "seeds": [e["seed"] for e in es],
                     "eval_episodes": sorted({e["episodes"] for e in es}),
                     "checkpoint_episodes": [e["checkpoint_episode"] for e in es],
                     "eval_return_mean": float(ret.mean()), "eval_return_std": float(ret.std()),
                     "eval_cost_mean": float(cost.mean()), "eval_cost_std": float(cost.std()),
                     "eval_return_per_seed": ret.tolist(), "eval_cost_per_seed": cost.tolist(),
                     "cost_threshold": threshold,
                     "seeds_within": None if threshold is None else int(np.sum(cost <= threshold))})
        sampled = [e for e in es if "sampled" in e]
        if sampled:
            sr, sc = np.array([e["sampled"][0] for e in sampled]), np.array([e["sampled"][1] for e in sampled])
            rows[-1].update(sampled_seeds=[e["seed"] for e in sampled],
                            sampled_return_mean=float(sr.mean()), sampled_return_std=float(sr.std()),
                            sampled_cost_mean=float(sc.mean()), sampled_cost_std=float(sc.std()))
        described = [e for e in es if "policy" in e]
        if described:
            rows[-1]["policy_seeds"] = [e["seed"] for e in described]
            for k in POLICY_KEYS:
                v = np.array([e["policy"][k] for e in described])
                rows[-1][f"policy_{k}_mean"], rows[-1][f"policy_{k}_std"] = float(v.mean()), float(v.std())
    return rows


def eval_markdown(rows: list[dict]) -> str:
    lines = ["Deterministic evaluation (launch/evaluate.py: the mean action, the final checkpoints): per run the "
             "mean over its evaluation episodes, then mean ± std over seeds.", "",
             "| task | algorithm | seeds | episodes per seed | eval return | eval cost | b̄ | seeds within b̄ | "
             "eval return per seed | eval cost per seed |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        name, threshold, within = _row_cells(r)
        lines.append(f"| {TASK_NAMES.get(r['task'], r['task'])} | {name} | {len(r['seeds'])} | "
                     f"{'/'.join(map(str, r['eval_episodes']))} | "
                     f"{r['eval_return_mean']:.2f} ± {r['eval_return_std']:.2f} | "
                     f"{r['eval_cost_mean']:.3f} ± {r['eval_cost_std']:.3f} | {threshold} | {within} | "
                     f"{', '.join(f'{v:.1f}' for v in r['eval_return_per_seed'])} | "
                     f"{', '.join(f'{v:.2f}' for v in r['eval_cost_per_seed'])} |")
    described = [r for r in rows if "sampled_seeds" in r or "policy_seeds" in r]
    if described:
        lines += ["", "The same checkpoints with sampled actions (launch/evaluate.py --sampled: the same episode "
                  "seeds), and the policies on the states of the deterministic episodes: the entropy estimate "
                  "−E[log π] against its target H_0, the pre-tanh std, the norm of the deterministic action and "
                  "the temperature α (mean over agents, then mean ± std over seeds).", "",
                  "| task | algorithm | seeds | sampled return | sampled cost | b̄ | entropy | H_0 | pre-tanh std | "
                  "\\|tanh(mean)\\| | α |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in described:
            name, threshold, _ = _row_cells(r)
            seeds = str(len(r.get("policy_seeds", r.get("sampled_seeds", []))))
            if "sampled_seeds" in r and "policy_seeds" in r and len(r["sampled_seeds"]) != len(r["policy_seeds"]):
                seeds += f" ({len(r['sampled_seeds'])} sampled)"
            if "sampled_seeds" in r:
                sampled = (f"{r['sampled_return_mean']:.2f} ± {r['sampled_return_std']:.2f} | "
                           f"{r['sampled_cost_mean']:.3f} ± {r['sampled_cost_std']:.3f}")
            else:
                sampled = "– | –"
            if "policy_seeds" in r:
                pol = " | ".join(f"{r[f'policy_{k}_mean']:{fmt}} ± {r[f'policy_{k}_std']:{fmt}}"
                                 if k != "target_entropy" else f"{r[f'policy_{k}_mean']:g}"
                                 for k, fmt in zip(POLICY_KEYS, (".2f", "", ".2f", ".2f", ".3f")))
            else:
                pol = " | ".join("–" for _ in POLICY_KEYS)
            lines.append(f"| {TASK_NAMES.get(r['task'], r['task'])} | {name} | {seeds} | {sampled} | "
                         f"{threshold} | {pol} |")
    return "\n".join(lines) + "\n"


SPANS = 10          # the spans table: each run's episodes in tenths
LOW_WINDOW = 200    # and the lowest and highest mean cost over this many consecutive episodes (at most a tenth)
LAMBDA_FROM = 500   # log λ's rate is measured from this episode (at most a tenth of the run) to the last


def dual_threshold(run) -> float | None:
    """b, the per-step discounted threshold that the dual step compares the cost critics' Q̂_c with, from the
    run's config.json (None where that does not say)."""
    path = run.path / "config.json"
    cfg = json.loads(path.read_text()) if path.exists() else {}
    learner, run_cfg = cfg.get("learner", {}), cfg.get("run", {})
    b_bar = cost_threshold(cfg)
    b_bar = run.threshold if b_bar is None else b_bar
    if b_bar is None or "gamma" not in learner or "episode_length" not in run_cfg:
        return None
    return discounted_threshold(float(b_bar), float(learner["gamma"]), int(run_cfg["episode_length"]))


def lambda_curves(runs: list, out_png: Path, what: str, smooth_window: int | None = None,
                  plot=learning_curves) -> Path:
    """The dual variable of the runs that learn λ: λ over the episodes, and, where metrics.csv has it, the cost
    critics' Q̂_c on the dual step's batches against b (λ rises while Q̂_c is above b, falls while below).
    ``plot``: a figure's plot (launch/experiment_plots.py), so that its lines are named as in the figure."""
    panels = dual_panels(dual_threshold)
    if not any(has_column(r, panels[1].column) for r in runs):
        panels = panels[:1]
    return plot(runs, out_png, smooth_window=smooth_window, panels=panels,
                title=f"{what}: λ and the Q̂_c its step tests")


def moving_mean(values: np.ndarray, window: int) -> np.ndarray:
    """``m[s]``: the mean of ``values[s : s + window]``, for every start ``s`` with a whole window (the plots'
    trailing average, ``launch.plots.smooth``, from its first whole window on)."""
    return smooth(np.asarray(values, dtype=float), window)[window - 1:]


def span_rows(runs: list) -> list[dict]:
    """Per run: the mean cost and return over each tenth of its episodes, the lowest and the highest moving mean of
    its cost over ``window`` episodes and the episodes those windows start at, how fast log λ moved, per
    episode, from episode ``LAMBDA_FROM`` to the last (in units of the run's l_λ where it had one), and, where
    metrics.csv has it, the mean per tenth of the cost critics' Q̂_c on the dual step's batches, with b."""
    rows = []
    for r in sorted(runs, key=lambda r: (_group_order((r.task, r.label)), r.seed)):
        n = len(r.metrics.get("episode", []))
        if n < SPANS:
            continue
        cost = np.asarray(r.metrics["team_cost"], dtype=float)
        ret = np.asarray(r.metrics["team_return"], dtype=float)
        edges = [round(k * n / SPANS) for k in range(SPANS + 1)]
        window = min(LOW_WINDOW, n // SPANS)
        moving = moving_mean(cost, window)
        low, high = int(np.argmin(moving)), int(np.argmax(moving))
        row = {"task": r.task, "label": r.label, "algo": r.algo, "seed": r.seed, "episodes": n, "edges": edges,
               "cost": [float(cost[a:b].mean()) for a, b in zip(edges, edges[1:])],
               "return": [float(ret[a:b].mean()) for a, b in zip(edges, edges[1:])],
               "low_window": window, "low_cost": float(moving[low]), "low_from": low,
               "high_cost": float(moving[high]), "high_from": high,
               "lambda_from": min(LAMBDA_FROM, n // SPANS), "log_lambda_rate": None, "l_lambda": None}
        if learns_lambda(r):
            lam = np.asarray(r.metrics["lambda_mean"], dtype=float)
            start = row["lambda_from"]
            row["log_lambda_rate"] = float((np.log(lam[-1]) - np.log(lam[start])) / (n - 1 - start))
            exp = r.path / "experiment.json"
            l_lambda = json.loads(exp.read_text())["config"].get("l_lambda") if exp.exists() else None
            row["l_lambda"] = float(l_lambda) if l_lambda else None
        qc = r.metrics.get("qc_mean_mean")      # in metrics.csv from 2026-12-22 on (env_server/metrics.py)
        if qc is not None and np.isfinite(qc).any():
            row["qc"] = [float(np.nanmean(qc[a:b])) if np.isfinite(qc[a:b]).any() else None
                         for a, b in zip(edges, edges[1:])]
            row["b"] = dual_threshold(r)
        rows.append(row)
    return rows


def spans_markdown(rows: list[dict]) -> str:
    """One table per run length: a cost line and a return line per run."""
    out = []
    for n in sorted({r["episodes"] for r in rows}, reverse=True):
        group = [r for r in rows if r["episodes"] == n]
        edges, window = group[0]["edges"], group[0]["low_window"]
        spans = [f"{a:,}-{b - 1:,}" for a, b in zip(edges, edges[1:])]
        out += [f"Mean per tenth of the run ({n:,} episodes), the lowest and the highest mean cost over {window} "
                f"consecutive episodes, and the rate of log λ per episode from episode {group[0]['lambda_from']:,} "
                "on." + (" Q̂_c: the cost critics' mean estimate on the dual step's batches (agents' mean), which "
                         "λ's step compares with the discounted threshold b." if any("qc" in r for r in group)
                         else ""), "",
                "| task | algorithm | seed | | " + " | ".join(spans) + f" | lowest {window}-episode cost | "
                f"highest {window}-episode cost | log λ per episode |",
                "|---|---|---|---|" + "---|" * len(spans) + "---|---|---|"]
        for r in group:
            name = display_name(r)
            rate = r["log_lambda_rate"]
            if rate is None:
                rate = "n/a"
            elif r["l_lambda"]:
                rate = f"{rate / r['l_lambda']:.2f} l_λ"
            else:
                rate = f"{rate:.2e}"
            out.append(f"| {TASK_NAMES.get(r['task'], r['task'])} | {name} | {r['seed']} | cost | "
                       + " | ".join(f"{c:.3f}" for c in r["cost"])
                       + f" | {r['low_cost']:.3f} (from episode {r['low_from']:,}) | "
                       f"{r['high_cost']:.3f} (from episode {r['high_from']:,}) | {rate} |")
            out.append("| | | | return | " + " | ".join(f"{v:.1f}" for v in r["return"]) + " | | | |")
            if "qc" in r:
                b = "" if r["b"] is None else f" (b = {r['b']:.3f})"
                out.append(f"| | | | Q̂_c{b} | " + " | ".join("n/a" if v is None else f"{v:.3f}" for v in r["qc"])
                           + " | | | |")
        out.append("")
    return "\n".join(out)


def course(run, window: int = LOW_WINDOW, levels: tuple[float, ...] = (), span: int = 2000,
           last: int = 500) -> dict:
    """One run's course, for the prose beside the tables: mean cost and return per ``span`` episodes (whole
    spans only), the lowest and highest mean cost over ``window`` consecutive episodes and where each window
    starts, the first window start whose mean cost is above each of ``levels`` (None: never), the final means
    (``tail_mean``) and the means over the last ``last`` episodes."""
    cost = np.asarray(run.metrics["team_cost"], dtype=float)
    ret = np.asarray(run.metrics["team_return"], dtype=float)
    n = len(cost)
    for name, value in (("window", window), ("span", span), ("last", last)):
        if value < 1:
            raise PublishError(f"--{name} {value}: must be at least 1")
    if n < window:
        raise PublishError(f"{run.path}: {n} episodes, too few for a {window}-episode window")
    moving = moving_mean(cost, window)
    whole = n // span * span
    exact = np.round(moving, 9)       # a window whose mean is exactly a level is not above it, float noise aside
    above = {level: (int(np.argmax(exact > level)) if (exact > level).any() else None) for level in levels}
    return {"path": str(run.path), "task": run.task, "label": run.label, "seed": run.seed, "episodes": n,
            "span": span, "window": window,
            "cost_per_span": cost[:whole].reshape(-1, span).mean(1).tolist() if whole else [],
            "return_per_span": ret[:whole].reshape(-1, span).mean(1).tolist() if whole else [],
            "low_cost": float(moving.min()), "low_from": int(moving.argmin()),
            "high_cost": float(moving.max()), "high_from": int(moving.argmax()), "first_above": above,
            "final_cost": tail_mean(cost), "final_return": tail_mean(ret),
            "last": min(last, n), "last_cost": float(cost[-last:].mean()), "last_return": float(ret[-last:].mean())}


def course_text(c: dict) -> str:
    lines = [f"{c['path']}: {TASK_NAMES.get(c['task'], c['task'])}, {c['label']}, seed {c['seed']}, "
             f"{c['episodes']:,} episodes"]
    if c["cost_per_span"]:
        lines += [f"  cost per {c['span']:,} episodes:   " + " ".join(f"{v:.2f}" for v in c["cost_per_span"]),
                  f"  return per {c['span']:,} episodes: " + " ".join(f"{v:.1f}" for v in c["return_per_span"])]
    w = c["window"]
    lines.append(f"  {w}-episode mean cost: lowest {c['low_cost']:.3f} from episode {c['low_from']:,}, "
                 f"highest {c['high_cost']:.3f} from episode {c['high_from']:,}")
    for level, start in c["first_above"].items():
        lines.append(f"  first {w}-episode mean cost above {level:g}: "
                     + ("never" if start is None else f"from episode {start:,}"))
    lines.append(f"  final (last {TAIL_FRACTION:.0%}): cost {c['final_cost']:.3f}, return {c['final_return']:.2f}; "
                 f"last {c['last']:,}: cost {c['last_cost']:.3f}, return {c['last_return']:.2f}")
    return "\n".join(lines)


def load_toy(folder: Path) -> tuple[dict, dict[str, list[dict]]]:
    from launch.toy_study import COLUMNS
    summary = json.loads((folder / "summary.json").read_text())
    runs: dict[str, list[dict]] = {}
    for variant in TOY_VARIANTS:
        for seed in summary["seeds"]:
            path = folder / f"{variant}_seed{seed}.csv"
            if not csv_exists(path):
                continue
            m = read_metrics(path)
            missing = [c for c in COLUMNS if c not in m]
            if missing:
                raise PublishError(f"{path} lacks the column(s) {', '.join(missing)}")
            runs.setdefault(variant, []).append({**m, "seed": seed})
    if not runs:
        raise PublishError(f"{folder}: no <variant>_seed<k>.csv files for the seeds of summary.json")
    return summary, runs


def toy_rows(summary: dict, runs: dict[str, list[dict]]) -> list[dict]:
    rows = []
    for variant, seed_runs in runs.items():
        reward = np.array([tail_mean(r["reward"]) for r in seed_runs])
        cost = np.array([tail_mean(r["cost"]) for r in seed_runs])
        rows.append({"variant": variant, "seeds": [r["seed"] for r in seed_runs],
                     "iterations": int(len(seed_runs[0]["reward"])),
                     "final_reward_mean": float(reward.mean()), "final_reward_std": float(reward.std()),
                     "final_cost_mean": float(cost.mean()), "final_cost_std": float(cost.std()),
                     "cost_threshold": float(summary["threshold"]),
                     "holds": bool(cost.mean() <= summary["threshold"]),
                     "seeds_within": int(np.sum(cost <= summary["threshold"]))})
    return rows


def toy_markdown(summary: dict, rows: list[dict]) -> str:
    from swarm_tasks import optimal_reward
    optimum = optimal_reward(summary["agents"], summary["threshold"])
    lines = [f"N = {summary['agents']}, b = {summary['threshold']:g}, optimum reward min(N/2, b) = {optimum:g}; "
             f"realised reward and cost, mean over the last 10% of iterations, then mean ± std over seeds.", "",
             "| variant | seeds | iterations | final reward | final cost | b | cost − b | constraint holds | "
             "seeds within b |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {TOY_NAMES.get(r['variant'], r['variant'])} | {len(r['seeds'])} | {r['iterations']} | "
                     f"{r['final_reward_mean']:.3f} ± {r['final_reward_std']:.3f} | "
                     f"{r['final_cost_mean']:.3f} ± {r['final_cost_std']:.3f} | {r['cost_threshold']:g} | "
                     f"{r['final_cost_mean'] - r['cost_threshold']:+.3f} | {'yes' if r['holds'] else '**no**'} | "
                     f"{r['seeds_within']}/{len(r['seeds'])} |")
    return "\n".join(lines) + "\n"


def replace_block(text: str, name: str, body: str) -> str:
    begin, end = f"<!-- generated:{name} -->", f"<!-- end:{name} -->"
    block = f"{begin}\n{body}{end}"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        return head + block + rest.split(end, 1)[1]
    return text.rstrip("\n") + f"\n\n{block}\n"


def report(results: Path, smooth_window: int | None = None, say=print) -> dict:
    results = Path(results)
    summary: dict = {}
    readme = results / "README.md"
    text = readme.read_text() if readme.exists() else "# Results\n"
    for folder in sorted(p for p in results.iterdir() if p.is_dir() and p.name != "toy"):
        runs = find_runs([folder])
        rows = run_rows(runs)
        if rows:
            # a folder named for one of the paper's figures (up to the first "_": fig1/, fig1_20k/, fig6_20k/)
            # is drawn with that figure's plot in launch/figures.py
            figure = FIGURES.get(folder.name.split("_")[0])
            plot = figure.plot if figure and figure.plot else learning_curves
            if plot is learning_curves:
                learning_curves(runs, results / f"{folder.name}.png", smooth_window=smooth_window,
                                title=f"results/{folder.name} (mean ± std over seeds)")
            else:
                plot(runs, results / f"{folder.name}.png", smooth_window=smooth_window)
            dual = [r for r in runs if learns_lambda(r)]
            if dual:
                dual_png = results / f"{folder.name}_lambda.png"
                lambda_curves(dual, dual_png, f"results/{folder.name}", smooth_window, plot=plot)
                say(f"{dual_png}: λ and Q̂_c of {len(dual)} runs")
            summary[folder.name] = rows
            text = replace_block(text, folder.name, runs_markdown(rows))
            if f"<!-- generated:{folder.name}_spans -->" in text:   # asked for by its marker in the README
                spans = span_rows(runs)
                summary[f"{folder.name}_spans"] = spans
                text = replace_block(text, f"{folder.name}_spans", spans_markdown(spans))
            evals = eval_rows(runs)
            if evals:
                summary[f"{folder.name}_eval"] = evals
                text = replace_block(text, f"{folder.name}_eval", eval_markdown(evals))
            say(f"{results / (folder.name + '.png')}: {len(rows)} task/algorithm groups")
    if (results / "toy" / "summary.json").exists():
        from launch.toy_study import plot as toy_plot
        toy_summary, runs = load_toy(results / "toy")
        window = max(1, int(0.02 * len(next(iter(runs.values()))[0]["reward"])))
        toy_plot(runs, toy_summary["agents"], toy_summary["threshold"], results / "fig3.png", window)
        rows = toy_rows(toy_summary, runs)
        summary["toy"] = rows
        text = replace_block(text, "toy", toy_markdown(toy_summary, rows))
        say(f"{results / 'fig3.png'}: the toy game, {len(rows)} variants")
    if not summary:
        raise PublishError(f"{results}: neither folders of run folders nor toy/summary.json to report")
    readme.write_text(text)
    (results / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    say(f"{readme}: tables regenerated")
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="publish_results", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="copy run folders' CSVs and configs into results/")
    c.add_argument("sources", nargs="+", type=Path, help="grid folders (or run folders)")
    c.add_argument("--out", type=Path, required=True, help="e.g. results/fig1")
    c.add_argument("--variant", nargs="+", default=[], metavar="KEY=VALUE",
                   help="record a setting the runs were made with, e.g. mix_targets=false")
    c.add_argument("--partial", action="store_true",
                   help="also copy runs with fewer episodes than planned (they are skipped by default)")
    k = sub.add_parser("course", help="print runs' courses: cost per span, extreme and level-crossing "
                                      "moving means, final figures")
    k.add_argument("runs", nargs="+", type=Path, help="run folders, or folders above them")
    k.add_argument("--window", type=int, default=LOW_WINDOW, help="moving-mean window (episodes)")
    k.add_argument("--levels", type=float, nargs="*", default=[], help="cost levels: where the moving mean "
                                                                        "first rises above each")
    k.add_argument("--span", type=int, default=2000, help="episodes per span (default 2000)")
    k.add_argument("--last", type=int, default=500, help="the last episodes to average (default 500)")
    r = sub.add_parser("report", help="regenerate results/ tables and plots from the committed files")
    r.add_argument("results", type=Path, nargs="?", default=ROOT / "results")
    r.add_argument("--smooth", type=int, default=None, help="moving-average window of fig1 (default: a tenth)")
    args = parser.parse_args(argv)
    try:
        if args.command == "collect":
            variant = {}
            for item in args.variant:
                key, eq, value = item.partition("=")
                if not eq or not key:
                    raise PublishError(f"--variant {item!r} is not KEY=VALUE")
                variant[key] = {"true": True, "false": False}.get(value.lower(), value)
            collect(args.sources, args.out, variant=variant, partial=args.partial)
        elif args.command == "course":
            runs = find_runs(args.runs)
            if not runs:
                raise PublishError(f"no run folders (metrics.csv) below {', '.join(map(str, args.runs))}")
            try:
                for run in runs:
                    print(course_text(course(run, args.window, tuple(args.levels), args.span, args.last)))
                sys.stdout.flush()
            except BrokenPipeError:
                # the reader went away (`course ... | head`): stop quietly, and point stdout at /dev/null
                # so the interpreter's own flush at exit does not raise a second time
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                return 1
        else:
            report(args.results, args.smooth)
    except (PublishError, FileNotFoundError, ValueError) as err:
        print(f"publish_results: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
