"""Figure-1-style learning curves of many run folders: per task a cost panel (upper row) and a reward panel
(lower row), as in the paper's Figure 1; one line per algorithm (or variant), the mean over seeds of the
smoothed per-seed curves with a ± one standard deviation band, and the cost threshold b̄ drawn dashed.

    python -m launch.experiment_plots runs/small --out runs/small/curves.png [--smooth 20]

A run folder is any folder with a ``metrics.csv`` (or ``metrics.csv.xz``, as results/ stores it). What it is comes from ``experiment.json`` (written by
``launch/run_experiment.py``: task, algorithm, variant, seed, resolved config) or, for a folder made by
``run_swarm`` directly, from ``config.json``. Runs are grouped by (task, label); label = algorithm, plus the
variant (e.g. ``dpdac-er+graph=all``) when a grid sweeps a setting.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from launch.csv_store import csv_exists, find_csv
from launch.plots import read_metrics, smooth
from swarm_proto.config import cost_threshold

# metrics.csv columns the learning curves need (the env server writes them: team-average undiscounted sums)
REQUIRED_COLUMNS = ("episode", "team_return", "team_cost")
ALGO_NAMES = {"dpdac-er": "DPDAC-ER", "dpdac": "DPDAC", "dac-er": "DAC-ER", "dac-er-shaped": "DAC-ER (shaped)",
              "dpdac-er-local": "DPDAC-ER-L", "masac-lag": "MASAC-Lag", "masac": "MASAC",
              "dpdac-linear": "DPDAC (linear)"}
# one colour per algorithm in every figure; variants take the others
ALGO_COLOURS = {"dpdac-er": "C0", "masac-lag": "C1", "dpdac": "C2", "dac-er": "C3", "masac": "C4"}
TASK_NAMES = {"aggregation": "Aggregation", "swapping": "Swapping", "formation": "Formation",
              "formation3d": "Formation-3D", "toy": "Toy"}
GRAPH_NAMES = {"random": "sparse", "all": "all-to-all", "none": "no communication"}
KEY_NAMES = {"b_bar": "b̄", "w": "w", "N": "N", "density": "density", "critic": "critic", "l_lambda": "l_λ",
             "log_lambda_0": "log λ₀", "lambda_update": "λ update", "dual_states": "dual states", "gradient_steps": "gradient steps"}


@dataclass
class RunInfo:
    path: Path
    task: str
    algo: str
    seed: int
    threshold: float | None
    overrides: dict = field(default_factory=dict)   # the variant's settings (empty: the task's config)
    metrics: dict = field(default_factory=dict, repr=False)

    @property
    def label(self) -> str:
        return variant_label(self.algo, self.overrides)


def fmt_value(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def variant_label(algo: str, overrides: Mapping) -> str:
    return "+".join([algo, *(f"{k}={fmt_value(v)}" for k, v in sorted(overrides.items()))])


def pretty_label(run: RunInfo) -> str:
    parts = []
    for key, value in sorted(run.overrides.items()):
        if key == "graph":
            parts.append(GRAPH_NAMES.get(value, value))
        else:
            parts.append(f"{KEY_NAMES.get(key, key)} = {fmt_value(value)}")
    name = ALGO_NAMES.get(run.algo, run.algo)
    return f"{name}, {', '.join(parts)}" if parts else name


def check_columns(metrics: Mapping, path: Path) -> None:
    missing = [c for c in REQUIRED_COLUMNS if c not in metrics]
    if missing:
        raise ValueError(f"{path} lacks the column(s) {', '.join(missing)} that the learning curves need")


def load_run(path: Path) -> RunInfo:
    """A run folder's metrics and what it is (from experiment.json, else config.json)."""
    path = Path(path)
    metrics_csv = path / "metrics.csv"
    if not csv_exists(metrics_csv):
        raise FileNotFoundError(f"{path} has no metrics.csv")
    metrics = read_metrics(metrics_csv)
    if metrics:
        check_columns(metrics, metrics_csv)
    exp = path / "experiment.json"
    if exp.exists():
        e = json.loads(exp.read_text())
        return RunInfo(path, e["task"], e["algo"], int(e["seed"]), float(e["config"]["b_bar"]),
                       dict(e.get("overrides", {})), metrics)
    cfg_path = path / "config.json"
    if not cfg_path.exists():
        raise FileNotFoundError(f"{path} has neither experiment.json nor config.json")
    cfg = json.loads(cfg_path.read_text())
    learner = cfg.get("learner", {})
    return RunInfo(path, cfg["run"]["task"], learner.get("algo", "dpdac-er"), int(cfg["run"]["seed"]),
                   cost_threshold(cfg), {}, metrics)


def find_runs(paths: Iterable[Path]) -> list[RunInfo]:
    """Every run folder at or below the given paths (a folder with a metrics.csv), in path order."""
    found: dict[Path, None] = {}
    for p in map(Path, paths):
        if csv_exists(p / "metrics.csv"):
            found[p.resolve()] = None
        else:
            for run_dir in find_csv(p, "metrics.csv"):
                found[run_dir.resolve()] = None
    return [load_run(p) for p in found]


def default_window(n_episodes: int) -> int:
    """The smoothing window when none is given: a tenth of the run, at most 200 episodes."""
    return max(1, min(n_episodes // 10, 200))


def seed_band(runs: list[RunInfo], column: str, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(episodes, mean, std) over seeds of the smoothed per-seed curves, on the episodes all seeds have."""
    curves = [r.metrics[column] for r in runs if r.metrics]
    n = min(len(c) for c in curves)
    stacked = np.stack([smooth(c[:n], window) for c in curves])
    episodes = next(r.metrics["episode"][:n] for r in runs if r.metrics)
    return episodes, stacked.mean(0), stacked.std(0)


def group_runs(runs: Iterable[RunInfo], key: Callable[[RunInfo], str] | None = None
               ) -> dict[str, dict[str, list[RunInfo]]]:
    """task -> line -> runs (its seeds), in first-seen order; a line is ``key(run)``, by default the label."""
    out: dict[str, dict[str, list[RunInfo]]] = {}
    for r in runs:
        if r.metrics:
            out.setdefault(r.task, {}).setdefault(key(r) if key else r.label, []).append(r)
    return out


def seed_counts(groups: dict, task_list: list[str], label: str) -> str:
    """The legend's seed count of one line: "3 seeds" where every panel that has the line has that many, else
    one count per panel, left to right, with "–" where the line is absent ("1/–/2 seeds")."""
    counts = [len(groups[t].get(label, [])) for t in task_list]
    present = {n for n in counts if n}
    if len(present) == 1:
        n = present.pop()
        return f"{n} seed{'s' if n != 1 else ''}"
    return "/".join(str(n) if n else "–" for n in counts) + " seeds"


@dataclass(frozen=True)
class Panel:
    """One row of a learning-curve figure: a metrics.csv column, its axis label, and the dashed line that each
    run is held against (``threshold(run)``; none where that is None), named ``name`` on the panel and
    ``legend`` in the figure's legend."""
    column: str
    ylabel: str
    threshold: Callable[[RunInfo], float | None] | None = None
    name: str = "b̄"
    legend: str = "cost threshold b̄ (dashed)"
    log: bool = False


# the paper's Figure 1 layout: the cost above the reward
COST_AND_RETURN = (Panel("team_cost", "team cost", lambda r: r.threshold), Panel("team_return", "team return"))


def dual_panels(b_of: Callable[[RunInfo], float | None]) -> tuple[Panel, Panel]:
    """The dual variable's figure: λ (log scale) above the cost critics' Q̂_c on the dual step's batches, with
    ``b_of(run)``, the discounted threshold that λ's step compares Q̂_c with, dashed."""
    return (Panel("lambda_mean", "λ (agents' mean)", log=True),
            Panel("qc_mean_mean", "Q̂_c on the dual step's batches", b_of, "b",
                  "discounted threshold b that λ's step compares Q̂_c with (dashed)"))


def has_column(run: RunInfo, column: str) -> bool:
    """Whether the run's metrics have the column with at least one finite value."""
    values = run.metrics.get(column)
    return values is not None and bool(np.isfinite(np.asarray(values, dtype=float)).any())


def figure_learning_curves(runs: Iterable[RunInfo], *, smooth_window: int | None = None, title: str = "",
                           names: Mapping[str, str] | None = None, tasks: Iterable[str] | None = None,
                           key: Callable[[RunInfo], str] | None = None,
                           panels: tuple[Panel, ...] = COST_AND_RETURN):
    """The matplotlib Figure: one column per task, one row per panel (by default the cost above the reward), one
    line per label (``algo[+variant]``), or per ``key(run)``. ``names`` maps a line's label or key to what the
    legend shows. A run without a panel's column is left out of that panel, which then names the lines drawn from
    only some of their seeds."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    groups = group_runs(runs, key)
    if not groups:
        raise ValueError("no run with any episode to plot")
    order = list(TASK_NAMES)   # the paper's order of tasks, when none is given
    task_list = [t for t in (tasks or sorted(groups, key=lambda t: order.index(t) if t in order else 99))
                 if t in groups]
    labels: list[str] = []
    for t in task_list:
        labels += [lab for lab in groups[t] if lab not in labels]
    colours = {lab: ALGO_COLOURS[lab] for lab in labels if lab in ALGO_COLOURS}
    spare = [c for c in (f"C{k}" for k in range(10)) if c not in colours.values()]
    for lab in labels:
        if lab not in colours:
            colours[lab] = spare.pop(0) if spare else "0.3"
            spare = spare or [f"C{k}" for k in range(10)]
    shown = {lab: (names or {}).get(lab) or (lab if key else pretty_label(
        next(r for t in task_list for r in groups[t].get(lab, [])))) for lab in labels}
    width, height = max(4.6 * len(task_list), 7.5), 3.4 * len(panels)
    fig, axes = plt.subplots(len(panels), len(task_list), figsize=(width, height), squeeze=False)
    windows: set[int] = set()
    for col, task in enumerate(task_list):
        for row, panel in enumerate(panels):
            ax = axes[row, col]
            thresholds: dict[str, float] = {}
            plotted: list[np.ndarray] = []
            partial: list[str] = []   # lines drawn from only some of their seeds (the others lack the column)
            for lab, all_seeds in groups[task].items():
                seeds = [r for r in all_seeds if has_column(r, panel.column)]
                if not seeds:
                    continue
                if len(seeds) < len(all_seeds):
                    partial.append(f"{shown[lab]}: {len(seeds)} of {len(all_seeds)} seeds")
                n_min = min(len(r.metrics["episode"]) for r in seeds)
                window = smooth_window or default_window(n_min)
                windows.add(window)
                ep, mean, std = seed_band(seeds, panel.column, window)
                plotted.append(mean)
                ax.plot(ep, mean, color=colours[lab], lw=1.8)
                ax.fill_between(ep, mean - std, mean + std, color=colours[lab], alpha=0.2, lw=0)
                thr = {v for v in map(panel.threshold, seeds) if v is not None} if panel.threshold else set()
                if thr:
                    thresholds[lab] = max(thr)
            if len(set(thresholds.values())) == 1:
                value = next(iter(thresholds.values()))
                ax.axhline(value, color="k", ls="--", lw=1.2, label=f"threshold {panel.name} = {value:.4g}")
            else:   # a threshold sweep: each line's own threshold, in its colour
                for lab, value in thresholds.items():
                    ax.axhline(value, color=colours[lab], ls="--", lw=1.2, label=f"{panel.name} = {value:.4g}")
            if partial:
                ax.text(0.98, 0.97, f"{panel.column} in\n" + "\n".join(partial), ha="right", va="top",
                        transform=ax.transAxes, fontsize=8, color="0.3",
                        bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
            if not plotted:
                ax.text(0.5, 0.5, f"no {panel.column} in these runs' metrics", ha="center", va="center",
                        transform=ax.transAxes, color="0.4")
                ax.set_xticks([])
                ax.set_yticks([])
            elif panel.log:
                ax.set_yscale("log")
                values = np.concatenate(plotted)
                values = values[np.isfinite(values) & (values > 0)]
                lo, hi = (values.min(), values.max()) if values.size else (1.0, 1.0)
                if hi / lo < 4:   # a flat line (a held λ): a span around it that shows a labelled tick
                    mid = np.sqrt(lo * hi)
                    ax.set_ylim(mid / 2.5, mid * 2.5)
            ax.set_ylabel(panel.ylabel)
            ax.grid(alpha=0.3)
        axes[0, col].set_title(TASK_NAMES.get(task, task))
        axes[-1, col].set_xlabel("episode")
    counted = {lab: seed_counts(groups, task_list, lab) for lab in labels}
    handles = [Line2D([], [], color=colours[lab], lw=2, label=f"{shown[lab]} ({counted[lab]})") for lab in labels]
    handles += [Line2D([], [], color="k", ls="--", lw=1.2, label=p.legend) for p in panels if p.threshold]
    longest = max(len(h.get_label()) for h in handles)
    ncol = max(1, min(len(handles), int(width * 72 / (longest * 5.6 + 40))))   # legend entries in points
    fig.legend(handles=handles, loc="lower center", ncol=ncol, fontsize=9, frameon=False)
    n_rows = (len(handles) + ncol - 1) // ncol
    smoothing = ", ".join(str(w) for w in sorted(windows))
    per_panel = any("/" in c for c in counted.values())
    fig.suptitle((title or "Learning curves") + f"\nmean ± std over seeds of the per-seed moving average "
                 f"over {smoothing} episode{'s' if smoothing != '1' else ''}"
                 + ("; a/b/c seeds: per panel, left to right" if per_panel else ""), fontsize=11)
    fig.tight_layout(rect=(0, (0.035 * n_rows + 0.01) * 6.8 / height, 1, 1))   # the legend's rows, in inches
    return fig


def as_runs(runs: Iterable[RunInfo] | Iterable[Path]) -> list[RunInfo]:
    runs = list(runs)
    return runs if all(isinstance(r, RunInfo) for r in runs) else find_runs(runs)


def learning_curves(runs: Iterable[RunInfo] | Iterable[Path], out_png: Path, **kwargs) -> Path:
    """Write the Figure-1-style PNG of the given runs (RunInfo objects, or run folders / folders above them)."""
    import matplotlib.pyplot as plt

    fig = figure_learning_curves(as_runs(runs), **kwargs)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


# --- the paper's figures (each takes its run folders and writes a PNG) ----------------------------------------
# Each names its lines its own way; ``style`` (other panels, a title) goes on to learning_curves, so that
# publish_results draws a figure's λ plot with the same lines and names as the figure.
def plot_figure1(runs, out_png: Path, smooth_window: int | None = None, **style) -> Path:
    """Figure 1: the paper's five algorithms on Aggregation, Swapping and Formation (the title counts the
    algorithms and tasks the runs hold, so a partial grid is not labelled as the whole figure)."""
    runs = as_runs(runs)
    algos = len({r.label for r in runs})
    tasks = len({r.task for r in runs})
    what = f"{algos} algorithm{'s' if algos != 1 else ''} on {tasks} task{'s' if tasks != 1 else ''}"
    longest = max((len(r.metrics.get("episode", [])) for r in runs), default=0)
    return learning_curves(runs, out_png, smooth_window=smooth_window,
                           **{"title": f"Figure 1: learning curves of {what}, {longest:,} episodes", **style})


def plot_communication(runs, out_png: Path, smooth_window: int | None = None, **style) -> Path:
    """Figure 5 (J.3): DPDAC-ER with sparse, all-to-all and no communication."""
    names = {"dpdac-er": "DPDAC-ER, sparse", "dpdac-er+graph=all": "DPDAC-ER, all-to-all",
             "dpdac-er+graph=none": "DPDAC-ER, no communication"}
    return learning_curves(runs, out_png, smooth_window=smooth_window, names=names,
                           **{"title": "Figure 5: DPDAC-ER in three communication scenarios", **style})


def plot_thresholds(runs, out_png: Path, smooth_window: int | None = None, **style) -> Path:
    """Figure 6 (J.4): DPDAC-ER under different cost thresholds (each line with its own dashed b̄)."""
    runs = sorted(as_runs(runs), key=lambda r: r.threshold)   # one line (and colour) per b̄, in every task
    return learning_curves(runs, out_png, smooth_window=smooth_window, key=lambda r: f"DPDAC-ER, b̄ = {r.threshold:g}",
                           **{"title": "Figure 6: DPDAC-ER under different cost thresholds", **style})


def plot_local_observation(runs, out_png: Path, smooth_window: int | None = None, **style) -> Path:
    """Figure 7 (J.5): DPDAC-ER-L (sparse and no communication) against DPDAC-ER and MASAC-Lag, N = 5."""
    names = {}
    runs = as_runs(runs)
    for r in runs:
        comm = GRAPH_NAMES.get(r.overrides.get("graph", "random"))
        base = ALGO_NAMES.get(r.algo, r.algo)
        names[r.label] = f"{base}, {comm}" if r.algo == "dpdac-er-local" else base
    return learning_curves(runs, out_png, smooth_window=smooth_window, names=names,
                           **{"title": "Figure 7: local observation, Formation with N = 5", **style})


def plot_shaping(runs, out_png: Path, smooth_window: int | None = None, **style) -> Path:
    """Figure 8 (J.6): DPDAC-ER against DAC-ER on the shaped reward r - w c for several w."""
    return learning_curves(runs, out_png, smooth_window=smooth_window,
                           **{"title": "Figure 8: DPDAC-ER and DAC-ER with reward shaping r - w c", **style})


def plot_formation3d(runs, out_png: Path, smooth_window: int | None = None, **style) -> Path:
    """Figure 9 (J.6): DPDAC-ER and DPDAC on Formation-3D."""
    return learning_curves(runs, out_png, smooth_window=smooth_window,
                           **{"title": "Figure 9: DPDAC-ER and DPDAC on the 3D Formation task", **style})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="experiment_plots", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="+", type=Path, help="run folders, or folders above them")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--smooth", type=int, default=None, help="moving-average window in episodes")
    parser.add_argument("--title", default="")
    args = parser.parse_args(argv)
    try:
        runs = find_runs(args.paths)
        png = learning_curves(runs, args.out, smooth_window=args.smooth, title=args.title)
    except (ValueError, FileNotFoundError) as err:
        print(f"experiment_plots: error: {err}", file=sys.stderr)
        return 2
    print(f"{len(runs)} runs -> {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
