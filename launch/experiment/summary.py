"""After the grid: the evaluation of every finished run, the summary tables (json and markdown, keeping the
rows of earlier grids in the same folder), the combined learning-curve plot and the closing report."""
from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from launch.common import write_json
from launch.experiment.grid import Entry
from launch.experiment.state import count_episodes, now_text

if TYPE_CHECKING:
    from launch.experiment.runner import GridRunner


# --- after the grid: evaluation summary and the combined plot ---------------------------------------------------
def evaluation_outdated(run_dir: Path) -> bool:
    """Whether a checkpoint of the run was written after its (existing) evaluation.json."""
    written = (run_dir / "evaluation.json").stat().st_mtime
    return any(c.stat().st_mtime > written for c in (run_dir / "checkpoints").glob("*.pt"))


def evaluation_fresh(run_dir: Path, episodes: int) -> dict | None:
    """The run's evaluation.json if it is for ``episodes`` episodes and newer than every checkpoint."""
    path = run_dir / "evaluation.json"
    if not path.exists() or evaluation_outdated(run_dir):
        return None
    try:
        report = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return report if report.get("episodes") == episodes else None


def eval_line(name: str, report: dict) -> str:
    return (f"[eval] {name}: return {report['return_mean']:.3f} ± {report['return_std']:.3f}, "
            f"cost {report['cost_mean']:.3f} ± {report['cost_std']:.3f} ({report['episodes']} episodes)")


def evaluate_entries(entries: list[Entry], episodes: int, say=print) -> list[dict]:
    """Evaluate every finished run (reusing an up-to-date evaluation.json); one row per run."""
    import torch

    from launch.evaluate import EvalError, evaluate_run
    torch.set_num_threads(1)
    rows = []
    for e in entries:
        if count_episodes(e.run_dir / "metrics.csv") < e.episodes:
            continue
        row = {"task": e.task, "label": e.label, "algo": e.algo, "seed": e.seed, "run_dir": str(e.run_dir.resolve()),
               "cost_threshold": e.config["b_bar"]}
        report = evaluation_fresh(e.run_dir, episodes)
        try:
            if report is None:
                report = evaluate_run(e.run_dir, episodes, sampled=True)
                say(eval_line(e.name, report))
        except EvalError as err:
            row["error"] = str(err)
            say(f"[eval] {e.name}: {err}")
            rows.append(row)
            continue
        row.update({k: report[k] for k in ("episodes", "return_mean", "return_std", "cost_mean", "cost_std",
                                           "checkpoint_episode")})
        row["training_last"] = report.get("training_last")
        rows.append(row)
    return rows


def summarize(rows: list[dict]) -> list[dict]:
    """Per (task, label): mean ± std over seeds of each seed's evaluation means, and of the training tail."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if "error" not in r:
            groups.setdefault((r["task"], r["label"]), []).append(r)
    out = []
    for (task, label), rs in groups.items():
        ret = np.array([r["return_mean"] for r in rs])
        cost = np.array([r["cost_mean"] for r in rs])
        tails = [r["training_last"] for r in rs if r.get("training_last")]
        g = {"task": task, "label": label, "seeds": sorted(r["seed"] for r in rs), "episodes_each": rs[0]["episodes"],
             "cost_threshold": rs[0]["cost_threshold"],
             "eval_return_mean": float(ret.mean()), "eval_return_std": float(ret.std()),
             "eval_cost_mean": float(cost.mean()), "eval_cost_std": float(cost.std()),
             "eval_safe_seeds": int(np.sum(cost <= rs[0]["cost_threshold"]))}
        if tails:
            tr = np.array([t["return_mean"] for t in tails])
            tc = np.array([t["cost_mean"] for t in tails])
            g.update(train_return_mean=float(tr.mean()), train_return_std=float(tr.std()),
                     train_cost_mean=float(tc.mean()), train_cost_std=float(tc.std()))
        out.append(g)
    return out


def summary_markdown(groups: list[dict], rows: list[dict]) -> str:
    lines = ["| task | run | seeds | eval return | eval cost | b̄ | seeds within b̄ | training return (last 10) | "
             "training cost (last 10) |", "|---|---|---|---|---|---|---|---|---|"]
    for g in groups:
        train_r = (f"{g['train_return_mean']:.3f} ± {g['train_return_std']:.3f}" if "train_return_mean" in g else "")
        train_c = (f"{g['train_cost_mean']:.3f} ± {g['train_cost_std']:.3f}" if "train_cost_mean" in g else "")
        lines.append(f"| {g['task']} | {g['label']} | {len(g['seeds'])} | {g['eval_return_mean']:.3f} ± "
                     f"{g['eval_return_std']:.3f} | {g['eval_cost_mean']:.3f} ± {g['eval_cost_std']:.3f} | "
                     f"{g['cost_threshold']:g} | {g['eval_safe_seeds']}/{len(g['seeds'])} | {train_r} | {train_c} |")
    errors = [r for r in rows if "error" in r]
    text = ("Evaluation: per run, the mean over K deterministic episodes (launch/evaluate.py); here the mean ± std "
            "over seeds of those per-run means.\n\n" + "\n".join(lines) + "\n")
    if errors:
        text += "\nNot evaluated:\n\n" + "\n".join(f"- {r['run_dir']}: {r['error']}" for r in errors) + "\n"
    return text


def earlier_rows(js: Path, listed: set[Path], episodes: int) -> list[dict]:
    """The rows of an earlier summary for runs not in ``listed`` that are still evaluated as they were."""
    try:
        old = json.loads(js.read_text())
    except (OSError, json.JSONDecodeError):
        return []
    if not isinstance(old, dict) or old.get("eval_episodes") != episodes or not isinstance(old.get("runs"), list):
        return []
    keep = []
    for r in old["runs"]:
        if not isinstance(r, dict) or "error" in r or not isinstance(r.get("run_dir"), str):
            continue
        run_dir = Path(r["run_dir"]).resolve()
        if run_dir not in listed and evaluation_fresh(run_dir, episodes) is not None:
            keep.append(r)
    return keep


def write_summary(entries: list[Entry], out_dir: Path, episodes: int, stem: str = "evaluation_summary",
                  say=print) -> tuple[Path, Path, list[dict]]:
    js, md = out_dir / f"{stem}.json", out_dir / f"{stem}.md"
    rows = evaluate_entries(entries, episodes, say=say)
    rows = earlier_rows(js, {e.run_dir.resolve() for e in entries}, episodes) + rows
    rows.sort(key=lambda r: (r["task"], r["label"], r["seed"]))
    groups = summarize(rows)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(js, {"written": now_text(), "eval_episodes": episodes, "groups": groups, "runs": rows})
    md.write_text(summary_markdown(groups, rows))
    return js, md, groups


def plot_entries(entries: list[Entry], png: Path, smooth_window: int | None = None, title: str = "",
                 names: Mapping[str, str] | None = None, plot=None) -> Path | None:
    """The combined learning curves of the entries that have at least one episode."""
    from launch.experiment_plots import find_runs, learning_curves
    dirs = [e.run_dir for e in entries if count_episodes(e.run_dir / "metrics.csv") > 0]
    if not dirs:
        return None
    runs = find_runs(dirs)
    if plot is not None:
        return plot(runs, png, smooth_window)
    return learning_curves(runs, png, smooth_window=smooth_window, title=title, names=names)


def finish_grid(entries: list[Entry], out_dir: Path, png: Path, eval_episodes: int, smooth_window: int | None,
                stem: str = "evaluation_summary", plot=None, title: str = "", say=print) -> None:
    """Plot and evaluate what the grid has (partial runs are plotted, only finished ones evaluated)."""
    png = plot_entries(entries, png, smooth_window, title=title, plot=plot)
    if png:
        say(f"[grid] learning curves -> {png}")
    if eval_episodes > 0:
        js, md, groups = write_summary(entries, out_dir, eval_episodes, stem=stem, say=say)
        say(summary_markdown(groups, []).rstrip())
        say(f"[grid] evaluation summary -> {md} and {js}")


def report_outcomes(runner: GridRunner, say=print) -> int:
    bad = {n: o for n, o in runner.outcome.items() if o in ("failed", "conflict", "interrupted")}
    counts: dict[str, int] = {}
    for o in runner.outcome.values():
        counts[o] = counts.get(o, 0) + 1
    say("[grid] " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    for n, o in bad.items():
        say(f"    {o}: {n}: {runner.detail.get(n, '')}")
    return 1 if bad else 0
