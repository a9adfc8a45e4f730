"""The experiment layer without processes: configs (Table 2, unknown keys), grid expansion, the skip/resume
decision on fixture run folders, the metrics columns the plots need, and a plot from fixture metrics."""
from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from agent_node import table2
from agent_node.config import LearnerConfig
from launch import experiment_plots as plots
from launch import figures
from launch.experiment_config import (PARAMS, TABLE2_KEYS, TASKS, ConfigError, load_config, load_file,
                                      main as config_main, parse_overrides, to_flags)
from launch.experiment.grid import Entry, expand_grid, make_entry, parse_sweeps
from launch.experiment.runner import GridRunner
from launch.experiment.state import final_checkpoints, latest, run_state, tail_rows
from launch.experiment.summary import summarize

# The paper's Table 2, column by column (Formation-3D takes Formation's: appendix J.6 gives no own column).
TABLE2 = {
    "aggregation": dict(M=20000, L=25, b_bar=0, l_Q=5e-3, l_pi=3e-4, l_lambda=3e-5, l_alpha=3e-4),
    "swapping": dict(M=20000, L=25, b_bar=0, l_Q=5e-3, l_pi=4e-4, l_lambda=2e-5, l_alpha=4e-4),
    "formation": dict(M=20000, L=25, b_bar=2, l_Q=5e-3, l_pi=4e-4, l_lambda=3e-5, l_alpha=4e-4),
    "formation3d": dict(M=20000, L=25, b_bar=2, l_Q=5e-3, l_pi=4e-4, l_lambda=3e-5, l_alpha=4e-4),
}
SHARED = dict(gamma=0.95, tau=0.01, log_lambda_0=0.5, log_alpha_0=0.0, H_0=-2.0, B=500000, D=256)
# what the env server writes to metrics.csv (header of a real 3-agent run)
METRICS_HEADER = ("episode,team_return,team_cost,steps,missing_actions,agents_ready,play_s,episode_s,lambda_mean,"
                  "alpha_mean,loss_critic_r_mean,loss_critic_c_mean,loss_actor_mean,round_s_mean,train_s_mean,"
                  "lambda_0,alpha_0,lambda_1,alpha_1,lambda_2,alpha_2,disagreement,average_drift,"
                  "neighbours_missing,agent_rejects,env_rejects").split(",")


# --- configs ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_each_task_config_holds_table2_and_the_setup(task):
    cfg = load_config(task)
    for key, value in {**TABLE2[task], **SHARED}.items():
        assert cfg[key] == pytest.approx(value), key
    assert (cfg["N"], cfg["graph"], cfg["density"], cfg["hidden"], cfg["gradient_steps"]) == (10, "random", 0.4, 128, 1)
    assert cfg["task"] == task and "Table 2" in cfg["source"] or "J.6" in cfg["source"]
    # ... and they agree with the learner's own per-task defaults (agent_node/config.py)
    b, lr_pi, lr_lambda, lr_alpha = table2.per_task(task)
    assert (cfg["b_bar"], cfg["l_pi"], cfg["l_lambda"], cfg["l_alpha"]) == (b, lr_pi, lr_lambda, lr_alpha)
    d = LearnerConfig()
    assert (cfg["l_Q"], cfg["gamma"], cfg["tau"], cfg["log_lambda_0"], cfg["log_alpha_0"], cfg["H_0"], cfg["B"],
            cfg["D"]) == (d.lr_q, d.gamma, d.tau, d.log_lambda_init, d.log_alpha_init, d.target_entropy,
                          d.buffer_size, d.batch_size)


def test_written_config_files_name_every_key_and_load_back_as_the_table(tmp_path, capsys):
    assert config_main(["--write", str(tmp_path / "mine")]) == 0
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == sorted(f"{t}.json" for t in TASKS)
    for task in TASKS:
        raw = json.loads((tmp_path / "mine" / f"{task}.json").read_text())
        assert set(TABLE2_KEYS) <= set(raw), task
        assert load_config(task, config_dir=tmp_path / "mine") == load_config(task)
    # an edited copy is what a grid with --config-dir runs, and the entry records which file it came from
    raw = json.loads((tmp_path / "mine" / "swapping.json").read_text())
    (tmp_path / "mine" / "swapping.json").write_text(json.dumps({**raw, "b_bar": 5.0}))
    entry = make_entry("swapping", "dpdac-er", 0, tmp_path / "grid", config_dir=tmp_path / "mine")
    assert entry.config["b_bar"] == 5.0 and entry.config_file == str(tmp_path / "mine" / "swapping.json")
    assert make_entry("swapping", "dpdac-er", 0, tmp_path / "grid").config_file == "agent_node/table2.py:swapping"
    capsys.readouterr()
    assert config_main(["formation"]) == 0
    assert json.loads(capsys.readouterr().out) == load_config("formation")
    with pytest.raises(ConfigError, match="'toy'"):
        load_config("toy")


def test_the_flags_give_run_swarm_exactly_the_config(tmp_path):
    from launch.run_swarm import parse_args
    cfg = load_config("swapping", overrides=["M=40", "D=32"])
    _, sections = parse_args([*to_flags(cfg), "--algo", "dpdac-er", "--seed", "3", "--out", str(tmp_path / "r")])
    run, learner, topo = sections["run"], sections["learner"], sections["topology"]
    assert (run.task, run.n_agents, run.episodes, run.episode_length, run.seed) == ("swapping", 10, 40, 25, 3)
    assert (learner.cost_threshold, learner.lr_q, learner.lr_pi, learner.lr_lambda, learner.lr_alpha) == (
        0.0, 5e-3, 4e-4, 2e-5, 4e-4)
    assert (learner.gamma, learner.tau, learner.log_lambda_init, learner.log_alpha_init, learner.target_entropy) == (
        0.95, 0.01, 0.5, 0.0, -2.0)
    assert (learner.buffer_size, learner.batch_size, learner.hidden, learner.critic, learner.gradient_steps) == (
        500000, 32, 128, "gnn", 1)
    assert (topo.graph, topo.density) == ("random", 0.4)
    # an optional key at its default stays off the command line, and run_swarm's own default is the same value
    optional = {p.flag for p in PARAMS if p.default is not None}
    assert len(optional) == 5 and not optional & set(to_flags(cfg))
    assert (learner.shaping_weight, learner.checkpoint_every, learner.lambda_update, learner.dual_states) == (
        0.0, 50, "adam-log", "buffer")
    assert sections["env"].task_kwargs == ""
    # every key of the table reaches run_swarm as its flag
    flags = to_flags(load_config("formation", overrides={
        "w": 2.0, "task_kwargs": "max_cycles=25", "checkpoint_every": 7, "lambda_update": "projected",
        "dual_states": "start"}))
    assert {p.flag for p in PARAMS} <= set(flags)
    _, sections = parse_args([*flags, "--algo", "dac-er-shaped", "--out", str(tmp_path / "s")])
    assert sections["learner"].lambda_update == "projected" and sections["learner"].shaping_weight == 2.0
    assert sections["learner"].dual_states == "start" and sections["learner"].checkpoint_every == 7
    assert sections["env"].task_kwargs == "max_cycles=25"


def test_an_unknown_key_in_a_file_is_an_error_naming_it(tmp_path):
    raw = table2.config("formation")
    path = tmp_path / "formation.json"
    path.write_text(json.dumps({**raw, "l_pii": 1e-3}))
    with pytest.raises(ConfigError, match="'l_pii'") as info:
        load_config(path=path)
    assert str(path) in str(info.value)
    del raw["tau"]
    path.write_text(json.dumps(raw))
    with pytest.raises(ConfigError, match="'tau' missing"):
        load_file(path)


def test_an_unknown_override_is_an_error_naming_it():
    with pytest.raises(ConfigError, match="'batch_size'"):
        load_config("formation", overrides=["batch_size=25"])
    with pytest.raises(ConfigError, match="'bogus'"):
        parse_overrides({"bogus": 1})
    with pytest.raises(ConfigError, match="'task'"):
        parse_overrides(["task=swapping"])      # the task is a grid dimension, not an override
    with pytest.raises(ConfigError, match="not KEY=VALUE"):
        parse_overrides(["M"])
    with pytest.raises(ConfigError, match="'zap'"):
        parse_sweeps(["zap=1,2"])


def test_overrides_are_typed_and_checked():
    assert parse_overrides(["M=300", "D=25", "l_pi=1e-3", "graph=all", "M=2e4"]) == {
        "M": 20000, "D": 25, "l_pi": 1e-3, "graph": "all"}
    assert isinstance(parse_overrides(["b_bar=5"])["b_bar"], float)
    for bad, key in (("M=1.5", "'M'"), ("l_pi=fast", "'l_pi'"), ("graph=ring", "'graph'"), ("critic=cnn", "'critic'")):
        with pytest.raises(ConfigError, match=key):
            parse_overrides([bad])
    with pytest.raises(ConfigError, match="'D'"):
        load_config("formation", overrides=["D=1000", "B=500"])
    cfg = load_config("formation", overrides=["M=300"])
    assert cfg["M"] == 300 and cfg["l_pi"] == 4e-4 and load_config("formation")["M"] == 20000


# --- the grid ---------------------------------------------------------------------------------------------------
def test_grid_expands_tasks_algorithms_seeds_into_the_layout(tmp_path):
    entries = expand_grid(["formation", "swapping"], ["dpdac-er", "dac-er"], [0, 1], tmp_path, sets=["M=30"])
    assert [e.run_dir.relative_to(tmp_path).as_posix() for e in entries] == [
        f"{t}/{a}/seed{s}" for t in ("formation", "swapping") for a in ("dpdac-er", "dac-er") for s in (0, 1)]
    assert all(e.config["M"] == 30 and e.overrides == {} for e in entries)
    e = entries[0]
    assert e.flags()[-6:] == ["--algo", "dpdac-er", "--seed", "0", "--out", str(tmp_path / "formation/dpdac-er/seed0")]
    rec = e.record()
    assert rec["config"]["l_pi"] == 4e-4 and rec["label"] == "dpdac-er" and rec["run_swarm_flags"] == e.flags()


def test_sweep_values_are_variants_and_the_default_value_keeps_the_plain_folder(tmp_path):
    entries = expand_grid(["formation"], ["dpdac-er"], [0], tmp_path, sweeps=parse_sweeps(["graph=random,all,none"]))
    assert [e.label for e in entries] == ["dpdac-er", "dpdac-er+graph=all", "dpdac-er+graph=none"]
    assert [e.config["graph"] for e in entries] == ["random", "all", "none"]
    two = expand_grid(["formation"], ["dpdac-er"], [0], tmp_path, sweeps={"b_bar": ["0", "5"], "graph": ["all"]})
    assert [e.label for e in two] == ["dpdac-er+b_bar=0+graph=all", "dpdac-er+b_bar=5+graph=all"]


def test_grid_refuses_what_cannot_run(tmp_path):
    with pytest.raises(ConfigError, match="'w'"):
        make_entry("formation", "dpdac-er", 0, tmp_path, {"w": 5})
    assert make_entry("formation", "dac-er-shaped", 0, tmp_path, {"w": 5}).label == "dac-er-shaped+w=5"
    with pytest.raises(ValueError, match="unknown algorithm"):
        expand_grid(["formation"], ["ppo"], [0], tmp_path)
    with pytest.raises(ConfigError, match="toy"):
        make_entry("formation", "dpdac-linear", 0, tmp_path)
    with pytest.raises(ConfigError, match="unknown task"):
        expand_grid(["toy"], ["dpdac-er"], [0], tmp_path)


def test_figure_grids_share_runs_and_hold_the_paper_settings(tmp_path):
    seeds = [0, 1, 2, 3, 4]
    fig1 = figures.grid_fig1(seeds, tmp_path, [], None)
    assert len(fig1) == 5 * 3 * 5
    dirs = {e.run_dir for e in fig1}
    fig5 = figures.grid_fig5(seeds, tmp_path, [], None)
    assert {e.config["graph"] for e in fig5} == {"random", "all", "none"}
    assert {e.run_dir for e in fig5 if e.config["graph"] == "random"} <= dirs   # the sparse runs are Figure 1's
    fig6 = figures.grid_fig6(seeds, tmp_path, [], None)
    assert sorted({(e.task, e.config["b_bar"]) for e in fig6}) == [
        ("formation", 0.0), ("formation", 2.0), ("formation", 5.0), ("swapping", 0.0), ("swapping", 5.0),
        ("swapping", 10.0)]
    fig7 = figures.grid_fig7(seeds, tmp_path, [], None)
    assert {e.config["N"] for e in fig7} == {5} and not ({e.run_dir for e in fig7} & dirs)
    assert {e.config["task_kwargs"] for e in fig7} == {"local_observation=true"}
    assert {(e.algo, e.config["critic"], e.config["graph"]) for e in fig7 if e.algo == "dpdac-er-local"} == {
        ("dpdac-er-local", "mlp", "random"), ("dpdac-er-local", "mlp", "none")}
    fig8 = figures.grid_fig8(seeds, tmp_path, [], None)
    assert all((e.config["w"] > 0) == (e.algo == "dac-er-shaped") for e in fig8)
    fig9 = figures.grid_fig9([0], tmp_path, ["M=10"], None)
    assert [(e.task, e.algo, e.config["M"]) for e in fig9] == [("formation3d", "dpdac-er", 10), ("formation3d", "dpdac", 10)]


@pytest.mark.parametrize("flags, reason", [(["--parallel", "0"], "--parallel must be >= 1"),
                                           (["--eval-episodes", "-1"], "--eval-episodes must be >= 0")])
def test_figures_rejects_a_bad_runner_flag_in_one_line_before_running(tmp_path, capsys, flags, reason):
    # --eval-episodes reaches the runner, which evaluates each run as it finishes. --dry-run: were a flag let
    # through, the test fails at once instead of starting the figure's runs
    with pytest.raises(SystemExit) as stop:
        figures.main(["fig7", "--seeds", "0", "--out", str(tmp_path), "--dry-run", *flags])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].endswith(reason) and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


# --- skip / resume on fixture run folders ------------------------------------------------------------------------
def write_metrics(path: Path, episodes: int, seed: int = 0, ret0: float = -40.0, cost0: float = 6.0) -> None:
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(METRICS_HEADER)
        for e in range(episodes):
            row = dict.fromkeys(METRICS_HEADER, 0)
            row.update(episode=e, team_return=ret0 + 20 * e / max(episodes, 1) + rng.normal(0, 2),
                       team_cost=cost0 * np.exp(-3 * e / max(episodes, 1)) + abs(rng.normal(0, 0.3)), steps=25)
            w.writerow([row[c] for c in METRICS_HEADER])


def fixture_run(entry: Entry, episodes: int, *, experiment: dict | None = None) -> Path:
    d = entry.run_dir
    write_metrics(d / "metrics.csv", episodes, seed=entry.seed)
    (d / "config.json").write_text(json.dumps({"run": {"task": entry.task, "seed": entry.seed}}))
    (d / "experiment.json").write_text(json.dumps(experiment if experiment is not None else entry.record()))
    return d


def test_run_state_decides_new_done_resume_conflict(tmp_path):
    e = make_entry("formation", "dpdac-er", 0, tmp_path, sets=["M=30"])
    assert run_state(e)[0] == "new"                      # no folder
    e.run_dir.mkdir(parents=True)
    (e.run_dir / "config.json").write_text("{}")
    assert run_state(e)[0] == "new"                      # started, but not one episode logged
    fixture_run(e, 30)
    assert run_state(e) == ("done", "30/30 episodes")   # all episodes: skipped
    fixture_run(e, 12)
    assert run_state(e) == ("resume", "12/30 episodes")  # interrupted: continued
    more = make_entry("formation", "dpdac-er", 0, tmp_path, sets=["M=50", "checkpoint_every=10"])
    assert run_state(more) == ("resume", "12/50 episodes")   # a larger budget continues the same run
    fewer = make_entry("formation", "dpdac-er", 0, tmp_path, sets=["M=10"])
    assert run_state(fewer)[0] == "done"
    other = make_entry("formation", "dpdac-er", 0, tmp_path, sets=["M=30", "l_pi=1e-3"])
    state, why = run_state(other)
    assert state == "conflict" and "l_pi" in why        # another config: left alone, and said why
    # a folder made before an optional key existed holds its default: it resumes, unless the grid asks otherwise
    record = json.loads((e.run_dir / "experiment.json").read_text())
    del record["config"]["lambda_update"]
    (e.run_dir / "experiment.json").write_text(json.dumps(record))
    assert run_state(e) == ("resume", "12/30 episodes")
    projected = make_entry("formation", "dpdac-er", 0, tmp_path, sets=["M=30", "lambda_update=projected"])
    state, why = run_state(projected)
    assert state == "conflict" and "lambda_update" in why
    (e.run_dir / "config.json").unlink()
    assert run_state(e)[0] == "conflict"                 # nothing to resume from
    (e.run_dir / "experiment.json").unlink()
    assert run_state(e)[0] == "conflict"                 # not ours
    swapped = make_entry("formation", "dac-er", 0, tmp_path, sets=["M=30"])
    fixture_run(swapped, 30, experiment={**swapped.record(), "algo": "dpdac-er"})
    assert run_state(swapped)[0] == "conflict"


def test_a_run_counts_as_finished_only_with_every_final_checkpoint(tmp_path):
    import torch
    (tmp_path / "models").mkdir()
    (tmp_path / "checkpoints").mkdir()
    assert not final_checkpoints(tmp_path, 30)                 # no learners known
    for i in range(3):
        (tmp_path / "models" / f"agent_{i}.json").write_text("{}")
        torch.save({"next_episode": 30}, tmp_path / "checkpoints" / f"agent_{i}.pt")
    assert final_checkpoints(tmp_path, 30) and not final_checkpoints(tmp_path, 31)
    torch.save({"next_episode": 20}, tmp_path / "checkpoints" / "agent_1.pt")   # an older one
    assert not final_checkpoints(tmp_path, 30)
    (tmp_path / "checkpoints" / "agent_1.pt").unlink()
    assert not final_checkpoints(tmp_path, 30)


def test_a_run_whose_evaluation_fails_is_one_reported_line_and_the_grid_goes_on(tmp_path):
    import io
    e = make_entry("formation", "dpdac-er", 0, tmp_path, sets=["M=30"])
    fixture_run(e, 30)                                   # every episode logged, but no checkpoint to evaluate
    said = io.StringIO()
    runner = GridRunner([e], stream=said, eval_episodes=2)
    runner._evaluate(e)
    assert len(runner.evaluating) == 1
    runner.evaluating[0].proc.wait(timeout=60)
    runner._poll_evaluations()
    assert runner.evaluating == [] and not (e.run_dir / "evaluation.json").exists()
    line, = said.getvalue().splitlines()
    assert line.startswith("[eval] formation/dpdac-er/seed0: evaluation failed (exit status 2): evaluate: error:")
    assert "evaluate.log" in line
    with pytest.raises(ValueError, match="eval-episodes"):
        GridRunner([e], eval_episodes=-1)


def test_a_grid_ended_by_an_error_stops_its_running_runs(tmp_path):
    """Not only Ctrl-C: any exception out of the loop (here from the progress line; in a test, its time limit)
    stops the runs, which live in their own sessions and would otherwise outlive the grid."""
    import io
    import sys
    from launch import spawn

    class Failing(GridRunner):
        started: list = []

        def _child(self, cmd, log):    # a real child in its own session, as run_swarm is, that waits for SIGINT
            proc = spawn.start([sys.executable, "-c", "import time; time.sleep(120)"], log=log, own_session=True)
            self.started.append(proc)
            return proc

        def progress(self, *args):
            raise RuntimeError("progress failed")

    e = make_entry("formation", "dpdac-er", 0, tmp_path, sets=["M=30"])
    said = io.StringIO()
    runner = Failing([e], stream=said, progress_every=0.0)
    try:
        with pytest.raises(RuntimeError, match="progress failed"):
            runner.run()
        proc, = runner.started
        assert proc.poll() is not None                    # stopped, not left sleeping
    finally:
        for p in runner.started:                          # also when the test fails
            spawn.kill_session(p)
    assert runner.outcome == {"formation/dpdac-er/seed0": "interrupted"}
    assert "[grid] stopped by an error" in said.getvalue()


def test_progress_reads_the_tail_of_a_long_metrics_file(tmp_path):
    path = tmp_path / "metrics.csv"
    write_metrics(path, 3000)
    rows = tail_rows(path, 10)
    assert [int(r["episode"]) for r in rows] == list(range(2990, 3000))
    done, ret, cost = latest(path)
    full = plots.read_metrics(path)
    assert done == 3000 and ret == pytest.approx(full["team_return"][-10:].mean())
    assert cost == pytest.approx(full["team_cost"][-10:].mean())
    empty = tmp_path / "empty.csv"
    empty.write_text(",".join(METRICS_HEADER) + "\n")
    assert latest(empty) is None and latest(tmp_path / "missing.csv") is None


# --- metrics columns and plots ------------------------------------------------------------------------------
def test_the_plots_need_columns_the_env_server_writes(tmp_path):
    assert set(plots.REQUIRED_COLUMNS) <= set(METRICS_HEADER)
    bad = tmp_path / "run"
    bad.mkdir()
    (bad / "metrics.csv").write_text("episode,team_return\n0,1.0\n")
    (bad / "config.json").write_text(json.dumps({"run": {"task": "formation", "seed": 0},
                                                 "learner": {"algo": "dpdac-er", "cost_threshold": 2.0}}))
    with pytest.raises(ValueError, match="team_cost"):
        plots.load_run(bad)


def grid_fixture(tmp_path: Path, seeds=(0, 1), episodes=(200, 180)) -> list[Path]:
    dirs = []
    for k, algo in enumerate(("dpdac-er", "dac-er")):
        for s in seeds:
            e = make_entry("formation", algo, s, tmp_path, sets=["M=200"])
            fixture_run(e, episodes[k], experiment=e.record())
            write_metrics(e.run_dir / "metrics.csv", episodes[k], seed=s + 10 * k, cost0=6.0 + 4 * k)
            dirs.append(e.run_dir)
    return dirs


def test_a_plot_is_produced_from_fixture_metrics(tmp_path):
    dirs = grid_fixture(tmp_path)
    png = plots.learning_curves(dirs, tmp_path / "curves.png")
    assert png.exists() and png.stat().st_size > 30_000
    from PIL import Image
    with Image.open(png) as im:
        assert im.size[0] > 600 and im.size[1] > 500
    # the same through the folder above the runs
    assert plots.learning_curves([tmp_path], tmp_path / "again.png").stat().st_size > 30_000


def test_the_plot_has_cost_and_reward_panels_one_line_per_algorithm_and_the_threshold(tmp_path):
    runs = plots.find_runs(grid_fixture(tmp_path))
    assert [r.label for r in runs] == ["dpdac-er", "dpdac-er", "dac-er", "dac-er"]
    fig = plots.figure_learning_curves(runs, smooth_window=10)
    ax_cost, ax_ret = fig.axes[:2]
    assert (ax_cost.get_ylabel(), ax_ret.get_ylabel()) == ("team cost", "team return")
    horizontal = [ln for ln in ax_cost.lines if len(set(ln.get_ydata())) == 1 and len(ln.get_ydata()) == 2]
    assert [ln.get_ydata()[0] for ln in horizontal] == [2.0]           # b̄ of Formation, dashed
    assert horizontal[0].get_linestyle() == "--"
    curves = [ln for ln in ax_ret.lines]
    assert len(curves) == 2                                             # one mean line per algorithm
    assert len(curves[1].get_xdata()) == 180                            # seeds cut to what all of them have
    assert len(ax_ret.collections) == 2                                 # and its ± std band
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[:2] == ["DPDAC-ER (2 seeds)", "DAC-ER (2 seeds)"] and "threshold" in legend[2]
    assert "per panel" not in fig._suptitle.get_text()
    # a second task with one DPDAC-ER seed: the legend counts per panel, left to right
    extra = dataclasses.replace(runs[0], task="aggregation")
    fig2 = plots.figure_learning_curves(runs + [extra], smooth_window=10)
    legend2 = [t.get_text() for t in fig2.legends[0].get_texts()]
    assert legend2[:2] == ["DPDAC-ER (1/2 seeds)", "DAC-ER (2 seeds)"]   # Aggregation's panel, then Formation's
    assert "a/b/c seeds: per panel, left to right" in fig2._suptitle.get_text()
    # the mean line is the mean over seeds of the smoothed per-seed curves
    seeds = [r for r in runs if r.label == "dpdac-er"]
    expected = np.mean([plots.smooth(r.metrics["team_return"], 10) for r in seeds], axis=0)
    np.testing.assert_allclose(curves[0].get_ydata(), expected)


def test_the_moving_average_skips_empty_entries():
    # trailing window of 2 over [nan, nan, 1, 3, nan, 5]: nan, nan, 1, (1 + 3) / 2, 3, 5
    out = plots.smooth(np.array([np.nan, np.nan, 1.0, 3.0, np.nan, 5.0]), 2)
    assert np.isnan(out[:2]).all()
    np.testing.assert_allclose(out[2:], [1.0, 2.0, 3.0, 5.0])
    np.testing.assert_allclose(plots.smooth(np.array([4.0, 2.0, 6.0]), 5), [4.0, 3.0, 4.0])


def test_a_threshold_sweep_draws_each_runs_threshold(tmp_path):
    dirs = []
    for b in (0.0, 2.0, 5.0):
        e = make_entry("formation", "dpdac-er", 0, tmp_path, {"b_bar": b}, sets=["M=50"])
        dirs.append(fixture_run(e, 50))
    runs = plots.find_runs(dirs)
    fig = plots.figure_learning_curves(runs)
    ys = sorted(ln.get_ydata()[0] for ln in fig.axes[0].lines if len(ln.get_ydata()) == 2)
    assert ys == [0.0, 2.0, 5.0]
    png = plots.plot_thresholds(runs, tmp_path / "fig6.png")
    assert png.stat().st_size > 20_000


def test_summary_is_mean_and_std_over_seeds():
    rows = [{"task": "formation", "label": "dpdac-er", "seed": s, "episodes": 10, "cost_threshold": 2.0,
             "return_mean": r, "cost_mean": c, "training_last": {"return_mean": r - 1, "cost_mean": c}}
            for s, r, c in ((0, -30.0, 1.0), (1, -20.0, 3.0))]
    rows.append({"task": "formation", "label": "dpdac-er", "seed": 2, "error": "missing checkpoint"})
    (g,) = summarize(rows)
    assert (g["eval_return_mean"], g["eval_return_std"], g["eval_cost_mean"]) == (-25.0, 5.0, 2.0)
    assert g["seeds"] == [0, 1] and g["eval_safe_seeds"] == 1 and g["train_return_mean"] == -26.0
