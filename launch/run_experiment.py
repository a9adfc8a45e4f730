"""Run a grid of algorithms × tasks × seeds (× swept settings) through run_swarm, then plot and evaluate it.

    python -m launch.run_experiment --tasks formation --algos dpdac-er dac-er --seeds 0 1 \\
        --set M=30 D=25 B=5000 hidden=32 --out runs/small

Each run starts from the task's config (``agent_node/table2.py``: the paper's Table 2, see
``launch/experiment_config.py`` for the key names), with ``--set KEY=VALUE`` applied to every run and
``--sweep KEY=V1,V2,...`` adding one variant per value. Every run is its own run folder

    OUT/<task>/<algo>/seed<k>/            (a swept setting: OUT/<task>/<algo>+<key>=<value>/seed<k>/)

started as ``python -m launch.run_swarm ... --out RUN_DIR`` in a subprocess (its output goes to
RUN_DIR/run_swarm.log), one after another or ``--parallel K`` at a time. Besides what run_swarm writes there
(config.json, metrics.csv, checkpoints/, ...), RUN_DIR/experiment.json holds this grid's entry: task,
algorithm, seed, variant, the resolved config in the paper's names and the exact run_swarm flags.

Resumable: a run whose metrics.csv holds all M episodes is skipped; one with fewer (an interrupted run, or M
raised since) is continued with ``run_swarm --resume``; a folder made with a different config is left alone
and reported. Ctrl-C stops the running runs cleanly (they checkpoint); the same command continues them.

One progress display covers the grid: runs done / total, the episode rate, the ETA, and each running run's
episode and mean return and cost over its last 10 episodes. Each run that finishes is evaluated at once,
beside the next run (``launch/evaluate.py RUN_DIR --episodes K --sampled`` in a subprocess: K deterministic
episodes, the same K with sampled actions, the policies' entropy against H_0; RUN_DIR/evaluation.json, its
output in RUN_DIR/evaluate.log), so a grid stopped early still leaves its finished runs evaluated. At the end
it writes OUT/curves.png (cost and return per task, mean ± std over seeds, the threshold dashed;
``launch/experiment_plots.py``), evaluates every finished run that has no up-to-date evaluation yet (one
finished by an earlier grid, say) and writes OUT/evaluation_summary.json and OUT/evaluation_summary.md. The
summary keeps the rows of earlier grids in the same OUT (runs this command did not list, e.g. other seeds)
whose evaluation.json is still there, so a grid run in pieces ends with one summary of all its runs.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from launch.experiment_config import TASKS
from launch.experiment.grid import expand_grid, parse_sweeps
from launch.experiment.runner import GridRunner
from launch.experiment.summary import finish_grid, report_outcomes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="run_experiment", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["formation"], choices=TASKS, metavar="TASK",
                        help=f"tasks ({', '.join(TASKS)})")
    parser.add_argument("--algos", nargs="+", default=["dpdac-er"], metavar="ALGO",
                        help="algorithms (agent_node/algorithms.py: dpdac-er, dpdac, dac-er, dac-er-shaped, "
                             "dpdac-er-local, masac-lag, masac)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0], metavar="K", help="seeds (default 0)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", dest="sets", action="extend",
                        help="override a config key for every run, e.g. M=300 D=25 (keys: experiment_config.py)")
    parser.add_argument("--sweep", nargs="+", default=[], metavar="KEY=V1,V2", action="extend",
                        help="one variant per value, e.g. graph=random,all,none")
    parser.add_argument("--out", type=Path, required=True, help="the grid's folder")
    parser.add_argument("--config-dir", type=Path, default=None,
                        help="read DIR/<task>.json instead of the paper's table (agent_node/table2.py); "
                             "python -m launch.experiment_config --write DIR writes editable copies")
    parser.add_argument("--parallel", type=int, default=1, metavar="K", help="runs at a time (default 1)")
    parser.add_argument("--eval-episodes", type=int, default=10, metavar="K",
                        help="deterministic evaluation episodes per finished run (0: no evaluation)")
    parser.add_argument("--smooth", type=int, default=None, metavar="W", help="moving-average window of the plot")
    parser.add_argument("--progress-every", type=float, default=10.0, metavar="S", help="seconds between progress lines")
    parser.add_argument("--dry-run", action="store_true", help="print what each run would do, and stop")
    args = parser.parse_args(argv)
    try:
        entries = expand_grid(args.tasks, args.algos, args.seeds, args.out, args.sets, parse_sweeps(args.sweep),
                              args.config_dir)
        runner = GridRunner(entries, parallel=args.parallel, progress_every=args.progress_every,
                            eval_episodes=args.eval_episodes)
    except ValueError as err:   # ConfigError, an unknown algorithm, a bad --parallel or --eval-episodes
        parser.error(str(err))
    if args.dry_run:
        for e, state, detail in runner.plan():
            print(f"{state:<9} {e.name:<45} {detail}\n          run_swarm {' '.join(e.flags())}")
        return 0
    try:
        runner.run()
    except KeyboardInterrupt:
        report_outcomes(runner)
        return 130
    status = report_outcomes(runner)
    finish_grid(entries, args.out, args.out / "curves.png", args.eval_episodes, args.smooth)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
