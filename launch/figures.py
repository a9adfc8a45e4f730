"""The paper's figures, one command each: run the figure's grid (resumable), then plot and evaluate it.

    python -m launch.figures fig1 --out runs/paper                 # Figure 1 at the paper's scale
    python -m launch.figures fig5 fig9 --out runs/paper --seeds 0 1 --set M=2000
    python -m launch.figures fig1 --out runs/paper --plot-only      # re-plot what is there (partial runs too)

Figures (the paper's numbering; runs from ``agent_node/table2.py``, five seeds 0-4 by default, as the paper's
"five independent trials"):

=====  ==========================================================================================================
fig1   Figure 1: DPDAC-ER, DPDAC, MASAC-Lag, DAC-ER, MASAC on Aggregation, Swapping, Formation
fig4   Figure 4: one episode of DPDAC-ER (first seed) per task, as GIFs and a PNG of the three last frames
fig5   Figure 5 (J.3): DPDAC-ER with sparse (random, 18 of 45 links), all-to-all and no communication
fig6   Figure 6 (J.4): DPDAC-ER with b̄ = 0, 5, 10 on Swapping and b̄ = 0, 2, 5 on Formation
fig7   Figure 7 (J.5): Formation with N = 5 in the local observation setting (no agent observes the
       agents' mean position: ``local_observation=true``): DPDAC-ER, MASAC-Lag, DPDAC-ER-L (MLP critics on
       (o_i, a_i); sparse and no communication)
fig8   Figure 8 (J.6): DAC-ER on the shaped reward r - w c with w = 1, 5, 10 (the paper names only w = 10;
       1 and 5 are our choice), with DPDAC-ER, on Aggregation, Swapping, Formation
fig9   Figure 9 (J.6): DPDAC-ER and DPDAC on Formation-3D
=====  ==========================================================================================================

All figures share one folder (``--out``, default runs/paper) with the layout of ``run_experiment.py``,
``OUT/<task>/<algo>[+<variant>]/seed<k>/``, so a run two figures need (DPDAC-ER on Formation with the
Table 2 settings is in figures 1, 5, 6 and 8) is run once. Each run is evaluated as it finishes, beside the next
(RUN_DIR/evaluation.json, as ``run_experiment.py`` does), so a figure stopped halfway keeps the evaluations of
the runs it finished. Each figure writes OUT/figures/<fig>.png and OUT/figures/<fig>_evaluation.md / .json.
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from launch import experiment_plots as plots
from launch.experiment_config import ConfigError
from launch.experiment.grid import Entry, make_entry
from launch.experiment.runner import GridRunner
from launch.experiment.state import count_episodes
from launch.experiment.summary import finish_grid, report_outcomes

MAIN_TASKS = ("aggregation", "swapping", "formation")
FIG1_ALGOS = ("dpdac-er", "dpdac", "masac-lag", "dac-er", "masac")
THRESHOLDS = {"swapping": (0.0, 5.0, 10.0), "formation": (0.0, 2.0, 5.0)}
SHAPING_WEIGHTS = (1.0, 5.0, 10.0)


@dataclass(frozen=True)
class Figure:
    name: str
    title: str
    grid: Callable[..., list[Entry]]     # (seeds, out, sets, config_dir) -> entries
    plot: Callable | None                # (runs, png, smooth_window) -> png


def _entries(specs, seeds, out, sets, config_dir) -> list[Entry]:
    """specs: (task, algo, variant) triples, each run for every seed."""
    return [make_entry(task, algo, seed, out, variant, sets, config_dir)
            for task, algo, variant in specs for seed in seeds]


def grid_fig1(seeds, out, sets, config_dir):
    return _entries([(t, a, {}) for t in MAIN_TASKS for a in FIG1_ALGOS], seeds, out, sets, config_dir)


def grid_fig4(seeds, out, sets, config_dir):
    return _entries([(t, "dpdac-er", {}) for t in MAIN_TASKS], seeds[:1], out, sets, config_dir)


def grid_fig5(seeds, out, sets, config_dir):
    return _entries([(t, "dpdac-er", {"graph": g}) for t in MAIN_TASKS for g in ("random", "all", "none")],
                    seeds, out, sets, config_dir)


def grid_fig6(seeds, out, sets, config_dir):
    return _entries([(t, "dpdac-er", {"b_bar": b}) for t, bs in THRESHOLDS.items() for b in bs],
                    seeds, out, sets, config_dir)


def grid_fig7(seeds, out, sets, config_dir):
    # J.5: Formation with N = 5 where no agent observes the agents' mean position; DPDAC-ER-L's critics are
    # MLPs on the agent's own (o_i, a_i). DPDAC-ER and MASAC-Lag use the global state in their critics.
    task = {"N": 5, "task_kwargs": "local_observation=true"}
    local = {**task, "critic": "mlp"}
    specs = [("formation", "dpdac-er", task), ("formation", "masac-lag", task),
             ("formation", "dpdac-er-local", local), ("formation", "dpdac-er-local", {**local, "graph": "none"})]
    return _entries(specs, seeds, out, sets, config_dir)


def grid_fig8(seeds, out, sets, config_dir):
    specs = [(t, "dpdac-er", {}) for t in MAIN_TASKS]
    specs += [(t, "dac-er-shaped", {"w": w}) for t in MAIN_TASKS for w in SHAPING_WEIGHTS]
    return _entries(specs, seeds, out, sets, config_dir)


def grid_fig9(seeds, out, sets, config_dir):
    return _entries([("formation3d", a, {}) for a in ("dpdac-er", "dpdac")], seeds, out, sets, config_dir)


FIGURES = {f.name: f for f in (
    Figure("fig1", "Figure 1: learning curves of five algorithms across three tasks", grid_fig1, plots.plot_figure1),
    Figure("fig4", "Figure 4: episodes of DPDAC-ER's policies", grid_fig4, None),
    Figure("fig5", "Figure 5: communication (sparse, all-to-all, none)", grid_fig5, plots.plot_communication),
    Figure("fig6", "Figure 6: cost thresholds", grid_fig6, plots.plot_thresholds),
    Figure("fig7", "Figure 7: local observation", grid_fig7, plots.plot_local_observation),
    Figure("fig8", "Figure 8: reward shaping", grid_fig8, plots.plot_shaping),
    Figure("fig9", "Figure 9: 3D Formation", grid_fig9, plots.plot_formation3d),
)}


def render_fig4(entries: list[Entry], fig_dir: Path, say=print) -> Path | None:
    """A GIF per task and one PNG of the episodes' last frames side by side, titled by task (Figure 4)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from PIL import Image

    from launch.evaluate import EvalError
    from launch.render import render_run
    shots = []
    for e in entries:
        if count_episodes(e.run_dir / "metrics.csv") < 1:
            continue
        gif, last = fig_dir / f"fig4_{e.task}.gif", fig_dir / f"fig4_{e.task}_last.png"
        try:
            info = render_run(e.run_dir, gif, 0, last)
        except EvalError as err:
            say(f"[fig4] {e.name}: {err}")
            continue
        say(f"[fig4] {e.name}: {info['frames']} frames -> {gif}")
        done = count_episodes(e.run_dir / "metrics.csv")
        shots.append((f"{plots.TASK_NAMES.get(e.task, e.task)} ({done} episodes)", np.asarray(Image.open(last))))
    if not shots:
        return None
    fig, axes = plt.subplots(1, len(shots), figsize=(4 * len(shots), 4.4), squeeze=False)
    for ax, (title, frame) in zip(axes[0], shots):
        ax.imshow(frame)
        ax.set_title(title)
        ax.set_axis_off()
    fig.suptitle("Figure 4: the last frame of an episode of DPDAC-ER's policies (deterministic)")
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    png = fig_dir / "fig4.png"
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="figures", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("figures", nargs="+", choices=[*FIGURES, "all"], metavar="FIGURE",
                        help=f"{', '.join(FIGURES)} or all")
    parser.add_argument("--out", type=Path, default=Path("runs/paper"), help="the shared runs folder (default runs/paper)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4], metavar="K")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", dest="sets", action="extend",
                        help="override a config key in every run, e.g. M=2000 (a smaller budget)")
    parser.add_argument("--config-dir", type=Path, default=None,
                        help="read DIR/<task>.json instead of the paper's table (agent_node/table2.py)")
    parser.add_argument("--parallel", type=int, default=1, metavar="K", help="runs at a time (default 1)")
    parser.add_argument("--eval-episodes", type=int, default=10, metavar="K",
                        help="deterministic evaluation episodes per finished run (0: no evaluation)")
    parser.add_argument("--smooth", type=int, default=None, metavar="W", help="moving-average window of the plots")
    parser.add_argument("--progress-every", type=float, default=30.0, metavar="S")
    parser.add_argument("--plot-only", action="store_true", help="run nothing; plot and evaluate what is there")
    parser.add_argument("--dry-run", action="store_true", help="list each figure's runs and what they need, and stop")
    args = parser.parse_args(argv)
    names = list(FIGURES) if "all" in args.figures else list(dict.fromkeys(args.figures))
    try:
        grids = {n: FIGURES[n].grid(args.seeds, args.out, args.sets, args.config_dir) for n in names}
        # the runners check --parallel and --eval-episodes before any figure starts
        runners = {n: GridRunner(grids[n], parallel=args.parallel, progress_every=args.progress_every,
                                 eval_episodes=args.eval_episodes) for n in names}
    except ValueError as err:   # ConfigError, an unknown algorithm, a bad --parallel or --eval-episodes
        parser.error(str(err))
    status = 0
    fig_dir = args.out / "figures"
    for name in names:
        fig, entries, runner = FIGURES[name], grids[name], runners[name]
        print(f"== {name}: {fig.title} ({len(entries)} runs)", flush=True)
        if args.dry_run:
            for e, state, detail in runner.plan():
                print(f"  {state:<9} {e.name:<50} {detail}")
            continue
        if not args.plot_only:
            try:
                runner.run()
            except KeyboardInterrupt:
                report_outcomes(runner)
                return 130
            status |= report_outcomes(runner)
        fig_dir.mkdir(parents=True, exist_ok=True)
        if name == "fig4":
            png = render_fig4(entries, fig_dir)
            print(f"[fig4] last frames -> {png}" if png else "[fig4] nothing to render yet")
        else:
            finish_grid(entries, fig_dir, fig_dir / f"{name}.png", args.eval_episodes, args.smooth,
                        stem=f"{name}_evaluation", plot=fig.plot)
    return status


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except ConfigError as err:
        print(f"figures: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
