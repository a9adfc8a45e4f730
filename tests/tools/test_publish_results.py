"""launch/publish_results.py on fixture run folders: what collect copies, and the tables and plots of report
(hand-computed final means), regenerated from the copied files alone."""
from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from launch.csv_store import open_csv
import numpy as np

from launch.experiment_plots import dual_panels, figure_learning_curves, find_runs
from launch.publish_results import collect, course, dual_threshold, lambda_curves, learns_lambda, main, report
from launch.toy_study import COLUMNS

pytestmark = pytest.mark.timeout(120)


def fake_run(grid: Path, task: str, algo: str, seed: int, episodes: int, ret_offset: float, cost: float,
             planned: int | None = None) -> Path:
    d = grid / task / algo / f"seed{seed}"
    d.mkdir(parents=True)
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "team_return", "team_cost", "episode_s", "lambda_mean", "loss_actor_mean"])
        for e in range(episodes):
            lam = 2.0 + seed if e == episodes - 1 else 1.6487212181091309     # λ at the end: 2 + seed
            w.writerow([e, e + ret_offset, cost, 0.5, lam, "" if e == 0 else -1.25e-05])
    (d / "config.json").write_text(json.dumps({"run": {"task": task, "seed": seed}}))
    (d / "experiment.json").write_text(json.dumps({
        "task": task, "algo": algo, "seed": seed, "label": algo, "overrides": {},
        "config": {"b_bar": 2.0, "M": planned or episodes}}))
    (d / "run_swarm.log").write_text("...\nwall time 1800.0 s\n=== resume\nwall time 1800.0 s\n")
    (d / "checkpoints").mkdir()
    (d / "checkpoints" / "agent_0.pt").write_bytes(b"x" * 100)
    return d


def fake_evaluation(run_dir: Path, returns: list[float], costs: list[float], stale: bool = False,
                    sampled: tuple[float, float] | None = None, entropy: float | None = None) -> None:
    report = {"run_dir": str(run_dir), "episodes": len(returns), "deterministic": True, "returns": returns,
              "costs": costs, "return_mean": sum(returns) / len(returns), "cost_mean": sum(costs) / len(costs),
              "checkpoint_episode": 20}
    if sampled is not None:
        report["sampled"] = {"return_mean": sampled[0], "cost_mean": sampled[1]}
    if entropy is not None:
        report["policy"] = {"entropy": entropy, "target_entropy": -2.0, "action_std": entropy / 2,
                            "deterministic_action_norm": 0.25, "alpha": 0.5, "states": 50}
    (run_dir / "evaluation.json").write_text(json.dumps(report))
    if stale:      # a checkpoint written after the evaluation
        ckpt = run_dir / "checkpoints" / "agent_0.pt"
        later = (run_dir / "evaluation.json").stat().st_mtime + 10
        os.utime(ckpt, (later, later))


def fake_toy(folder: Path) -> None:
    folder.mkdir(parents=True)
    (folder / "summary.json").write_text(json.dumps({"agents": 4, "threshold": 1.0, "seeds": [0, 1]}))
    for variant, level in (("dpdac", 1.0), ("unconstrained", 2.0)):
        for seed in (0, 1):
            with open(folder / f"{variant}_seed{seed}.csv", "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(COLUMNS)
                for t in range(100):
                    w.writerow([t, level + 0.1 * seed, level - 0.1 * seed, 0.5, level, level])


def test_collect_then_report_from_the_copies_alone(tmp_path):
    grid = tmp_path / "runs"
    fake_run(grid, "formation", "dpdac-er", 0, 20, 0.0, 1.5)
    fake_run(grid, "formation", "dpdac-er", 1, 20, 1.0, 2.5)
    dac_dir = fake_run(grid, "formation", "dac-er", 0, 10, -5.0, 4.0, planned=20)     # an unfinished run
    fake_evaluation(grid / "formation" / "dpdac-er" / "seed0", [-10.0, -12.0], [0.0, 1.0], sampled=(-8.0, 3.0),
                    entropy=1.0)
    fake_evaluation(grid / "formation" / "dpdac-er" / "seed1", [-13.0, -15.0], [4.0, 5.0], entropy=2.0)
    fake_evaluation(dac_dir, [-1.0], [9.0], stale=True)                        # not copied
    results = tmp_path / "results"
    fake_toy(results / "toy")
    said = []
    assert len(collect([grid], results / "fig1", say=said.append)) == 2          # the unfinished run is skipped
    assert said[0] == f"skipped {dac_dir}: unfinished, 10 of 20 episodes (--partial copies it anyway)"
    assert not (results / "fig1" / "formation" / "dac-er").exists()
    written = collect([grid], results / "fig1", say=lambda *_: None, partial=True)
    assert len(written) == 3
    copied = results / "fig1" / "formation" / "dpdac-er" / "seed0"
    assert sorted(p.name for p in copied.iterdir()) == ["config.json", "evaluation.json", "experiment.json",
                                                        "metrics.csv.xz", "run_info.json"]   # no checkpoints, no logs
    assert "run_dir" not in json.loads((copied / "evaluation.json").read_text())
    assert not (results / "fig1" / "formation" / "dac-er" / "seed0" / "evaluation.json").exists()
    with open_csv(copied / "metrics.csv") as f:                        # stored compressed, read as plain
        first, second = list(csv.reader(f))[1:3]
    assert first == ["0", "0", "1.5", "0.5", "1.648721", ""]           # 7 significant digits, ints as they are
    assert second == ["1", "1", "1.5", "0.5", "1.648721", "-1.25e-05"]
    info = json.loads((copied / "run_info.json").read_text())
    assert info["episodes_done"] == 20 and info["wall_s"] == 3600.0 and info["episode_s_sum"] == 10.0
    collect([grid / "formation" / "dac-er"], results / "fig1_20k", say=lambda *_: None, partial=True)   # a 2nd folder
    shutil.rmtree(grid)                                  # the report needs nothing but results/
    (results / "README.md").write_text("# Our results\n\nprose\n\n<!-- generated:fig1 -->\nold\n<!-- end:fig1 -->\n"
                                       "\nmore prose\n")
    summary = report(results, say=lambda *_: None)
    by_algo = {r["algo"]: r for r in summary["fig1"]}
    er = by_algo["dpdac-er"]
    # last 10% of 20 episodes = episodes 18, 19: returns 18.5 (seed 0) and 19.5 (seed 1)
    assert er["final_return_mean"] == pytest.approx(19.0) and er["final_return_std"] == pytest.approx(0.5)
    assert er["final_cost_mean"] == pytest.approx(2.0) and er["holds"] is True and er["seeds_within"] == 1
    assert er["episodes_within"] == pytest.approx(0.5)   # seed 0 (cost 1.5) always within 2, seed 1 (2.5) never
    dac = by_algo["dac-er"]
    assert dac["episodes"] == [10] and dac["final_return_mean"] == pytest.approx(4.0)   # episode 9 - 5
    assert dac["holds"] is False and dac["wall_h"] == [1.0] and dac["lambda_end_per_seed"] is None   # no λ
    assert er["lambda_end_per_seed"] == [2.0, 3.0]
    # evaluation means: seed 0 return -11, cost 0.5; seed 1 return -14, cost 4.5; b̄ = 2
    (ev,) = summary["fig1_eval"]
    assert ev["algo"] == "dpdac-er" and ev["seeds"] == [0, 1] and ev["eval_episodes"] == [2]
    assert ev["eval_return_mean"] == pytest.approx(-12.5) and ev["eval_return_std"] == pytest.approx(1.5)
    assert ev["eval_cost_mean"] == pytest.approx(2.5) and ev["eval_cost_std"] == pytest.approx(2.0)
    assert ev["seeds_within"] == 1
    # sampled actions on seed 0 alone; the policy statistics on both seeds (entropy 1 and 2, std half of it)
    assert ev["sampled_seeds"] == [0] and ev["sampled_cost_mean"] == pytest.approx(3.0)
    assert ev["sampled_return_std"] == pytest.approx(0.0) and ev["policy_seeds"] == [0, 1]
    assert ev["policy_entropy_mean"] == pytest.approx(1.5) and ev["policy_entropy_std"] == pytest.approx(0.5)
    assert ev["policy_action_std_mean"] == pytest.approx(0.75) and ev["policy_alpha_mean"] == pytest.approx(0.5)
    toy = {r["variant"]: r for r in summary["toy"]}
    assert toy["dpdac"]["final_reward_mean"] == pytest.approx(1.05)
    assert toy["dpdac"]["final_cost_mean"] == pytest.approx(0.95) and toy["dpdac"]["holds"] is True
    assert toy["unconstrained"]["holds"] is False
    text = (results / "README.md").read_text()
    assert text.startswith("# Our results\n\nprose\n") and "more prose" in text and "\nold\n" not in text
    assert "| Formation | DPDAC-ER | 2 | 20 | 19.00 ± 0.50 | 2.000 ± 0.500 | 2 | +0.000 | yes | 1/2 | 50% | 2.50 ± 0.50 | 1.00, 1.00 |" in text
    assert "| Formation | DAC-ER | 1 | 10 of 20 | 4.00 ± 0.00 | 4.000 ± 0.000 | 2 | +2.000 | **no** | 0/1 | 0% | n/a | 1.00 |" in text
    assert "<!-- generated:toy -->" in text
    assert ("| Formation | DPDAC-ER | 2 | 2 | -12.50 ± 1.50 | 2.500 ± 2.000 | 2 | 1/2 | -11.0, -14.0 | 0.50, 4.50 |"
            in text.split("<!-- generated:fig1_eval -->")[1])
    assert ("| Formation | DPDAC-ER | 2 (1 sampled) | -8.00 ± 0.00 | 3.000 ± 0.000 | 2 | 1.50 ± 0.50 | -2 | "
            "0.75 ± 0.25 | 0.25 ± 0.00 | 0.500 ± 0.000 |" in text.split("<!-- generated:fig1_eval -->")[1]), text
    for png in ("fig1.png", "fig1_20k.png", "fig3.png", "fig1_lambda.png"):   # each fig1* folder its own plot
        assert (results / png).stat().st_size > 20_000
    assert not (results / "fig1_20k_lambda.png").exists()     # DAC-ER alone: no λ to plot
    assert [r["algo"] for r in summary["fig1_20k"]] == ["dac-er"] and len(summary["fig1"]) == 2
    assert report(results, say=lambda *_: None) == summary and (results / "README.md").read_text() == text


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["collect", str(tmp_path / "nothing"), "--out", str(tmp_path / "r")]) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["collect", str(tmp_path / "empty"), "--out", str(tmp_path / "r")]) == 2
    assert "no run folders" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "empty")]) == 2
    assert "neither folders of run folders" in capsys.readouterr().err
    run = fake_run(tmp_path / "runs", "formation", "dpdac-er", 0, 10, 0.0, 1.0)
    (run / "evaluation.json").write_text("{not json")
    assert main(["collect", str(tmp_path / "runs"), "--out", str(tmp_path / "r" / "fig1")]) == 2
    assert "evaluation.json: not JSON" in capsys.readouterr().err
    (run / "evaluation.json").unlink()
    assert main(["collect", str(tmp_path / "runs"), "--out", str(tmp_path / "r" / "fig1")]) == 0
    fake_run(tmp_path / "stopped", "swapping", "masac", 0, 10, 0.0, 1.0, planned=20000)
    assert main(["collect", str(tmp_path / "stopped"), "--out", str(tmp_path / "r" / "fig1")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "only unfinished run folders (1; --partial copies them) below" in err
    assert not (tmp_path / "r" / "fig1" / "swapping").exists()
    assert main(["collect", str(tmp_path / "stopped"), "--out", str(tmp_path / "r" / "fig1"), "--partial"]) == 0
    info = json.loads((tmp_path / "r" / "fig1" / "swapping" / "masac" / "seed0" / "run_info.json").read_text())
    assert (info["episodes_done"], info["episodes_planned"]) == (10, 20000)
    shutil.rmtree(tmp_path / "r" / "fig1" / "swapping")
    (tmp_path / "r" / "fig1" / "formation" / "dpdac-er" / "seed0" / "evaluation.json").write_text('{"episodes": 2}')
    assert main(["report", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "evaluation.json: not an evaluation report" in err


def test_collect_records_a_variant_the_run_had_no_flag_for(tmp_path):
    fake_run(tmp_path / "runs", "formation", "dpdac-er", 0, 10, 0.0, 1.0)
    assert main(["collect", str(tmp_path / "runs"), "--out", str(tmp_path / "r"), "--variant", "mix_targets=false"]) == 0
    copied = tmp_path / "r" / "formation" / "dpdac-er+mix_targets=False" / "seed0"
    exp = json.loads((copied / "experiment.json").read_text())
    assert exp["overrides"] == {"mix_targets": False} and exp["label"] == "dpdac-er+mix_targets=False"
    (tmp_path / "results").mkdir()
    shutil.move(str(tmp_path / "r"), str(tmp_path / "results" / "ablation"))
    rows = report(tmp_path / "results", say=lambda *_: None)["ablation"]
    assert [r["label"] for r in rows] == ["dpdac-er+mix_targets=False"]
    assert "| Formation | DPDAC-ER+mix_targets=False | 1 | 10 |" in (tmp_path / "results" / "README.md").read_text()
    assert (tmp_path / "results" / "ablation.png").exists()


def test_the_spans_table_of_a_folder_whose_readme_asks_for_it(tmp_path):
    # 40 episodes: tenths of 4; the cost is 3 but for episodes 8-11 (5) and 24-27 (1), the return is the episode, and
    # λ = exp(2 l_λ e): log λ moves by 2 l_λ per episode
    results = tmp_path / "results"
    d = fake_run(results / "fig1_20k", "formation", "dpdac-er", 0, 40, 0.0, 3.0)
    exp = json.loads((d / "experiment.json").read_text())
    exp["config"]["l_lambda"] = 3e-5
    (d / "experiment.json").write_text(json.dumps(exp))
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "team_return", "team_cost", "episode_s", "lambda_mean"])
        for e in range(40):
            w.writerow([e, e, 1.0 if 24 <= e <= 27 else 5.0 if 8 <= e <= 11 else 3.0, 0.5, math.exp(2 * 3e-5 * e)])
    fake_run(results / "fig1", "formation", "dpdac-er", 0, 20, 0.0, 1.5)   # no marker: no spans table
    (results / "README.md").write_text("# R\n\n<!-- generated:fig1_20k_spans -->\n<!-- end:fig1_20k_spans -->\n")
    summary = report(results, say=lambda *_: None)
    assert "fig1_spans" not in summary
    (row,) = summary["fig1_20k_spans"]
    assert row["edges"] == list(range(0, 41, 4))
    assert row["cost"] == pytest.approx([3.0, 3.0, 5.0] + [3.0] * 3 + [1.0] + [3.0] * 3)
    assert row["return"] == pytest.approx([4 * k + 1.5 for k in range(10)])        # mean of 4k .. 4k + 3
    # the window is a tenth of the run (4 episodes < 200): lowest exactly on episodes 24-27
    assert row["low_window"] == 4 and row["low_cost"] == pytest.approx(1.0) and row["low_from"] == 24
    assert row["high_cost"] == pytest.approx(5.0) and row["high_from"] == 8          # episodes 8-11
    assert row["log_lambda_rate"] / row["l_lambda"] == pytest.approx(2.0)          # from episode 4 to 39
    text = (results / "README.md").read_text()
    assert "| 0-3 | 4-7 |" in text
    assert "| 36-39 | lowest 4-episode cost | highest 4-episode cost | log λ per episode |" in text
    assert ("| Formation | DPDAC-ER | 0 | cost | 3.000 | 3.000 | 5.000 | 3.000 | 3.000 | 3.000 | 1.000 | 3.000 | "
            "3.000 | 3.000 | 1.000 (from episode 24) | 5.000 (from episode 8) | 2.00 l_λ |") in text
    assert "| | | | return | 1.5 | 5.5 | 9.5 |" in text and text.count("| | | |\n") == 1
    assert "generated:fig1_spans" not in text


def qc_run(grid: Path, lam) -> Path:
    """A 20-episode Formation DPDAC-ER run (cost 3, return = episode) whose metrics have Q̂_c: none over episodes
    0-3 (the buffer filling), then episode / 4; λ at episode e is lam(e); γ = 0.95, T = 25, b̄ = 2."""
    d = fake_run(grid, "formation", "dpdac-er", 0, 20, 0.0, 3.0)
    (d / "config.json").write_text(json.dumps({"run": {"task": "formation", "seed": 0, "episode_length": 25},
                                               "learner": {"gamma": 0.95, "cost_threshold": 2.0}}))
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "team_return", "team_cost", "episode_s", "lambda_mean", "qc_mean_mean"])
        for e in range(20):
            w.writerow([e, e, 3.0, 0.5, lam(e), "" if e < 4 else e / 4])
    return d


def test_the_spans_table_shows_the_cost_critics_estimate_against_b_where_metrics_have_it(tmp_path):
    # 20 episodes, tenths of 2: no dual step over episodes 0-3 (buffer filling), then Q̂_c = episode / 4
    results = tmp_path / "results"
    qc_run(results / "fig1_20k", lambda e: 1.65)
    fake_run(results / "fig1_20k", "aggregation", "masac-lag", 0, 20, 0.0, 1.0)   # a run from before the column
    (results / "README.md").write_text("# R\n\n<!-- generated:fig1_20k_spans -->\n<!-- end:fig1_20k_spans -->\n")
    rows = {r["task"]: r for r in report(results, say=lambda *_: None)["fig1_20k_spans"]}
    assert "qc" not in rows["aggregation"]
    # span k holds episodes 2k, 2k + 1: mean (4k + 1) / 8 from span 2 on
    qc = rows["formation"]["qc"]
    assert qc[:2] == [None, None] and qc[2:] == pytest.approx([(4 * k + 1) / 8 for k in range(2, 10)])
    # b = (1 - 0.95^25) 2 / (0.05 * 25) = 1.156
    assert rows["formation"]["b"] == pytest.approx((1 - 0.95 ** 25) * 2 / 1.25) == pytest.approx(1.1562, abs=1e-4)
    text = (results / "README.md").read_text()
    assert "| | | | Q̂_c (b = 1.156) | n/a | n/a | 1.125 | 1.625 | 2.125 |" in text
    assert text.count("Q̂_c (b =") == 1 and "the dual step's batches" in text


def test_the_lambda_figure_plots_lambda_and_the_cost_critics_estimate_against_b(tmp_path):
    results = tmp_path / "results"
    qc_run(results / "ablation", lambda e: 1.5 + 0.1 * e)
    fake_run(results / "ablation", "aggregation", "masac-lag", 0, 20, 0.0, 1.0)   # no Q̂_c column
    fake_run(results / "ablation", "aggregation", "dac-er", 0, 20, 0.0, 1.0)      # no λ
    report(results, say=lambda *_: None)
    assert (results / "ablation_lambda.png").stat().st_size > 20_000
    runs = [r for r in find_runs([results / "ablation"]) if learns_lambda(r)]
    assert sorted(r.algo for r in runs) == ["dpdac-er", "masac-lag"]
    fig = figure_learning_curves(runs, smooth_window=1, panels=dual_panels(dual_threshold))
    (lam_agg, lam_form), (qc_agg, qc_form) = np.asarray(fig.axes).reshape(2, 2)
    assert lam_form.get_yscale() == "log" and lam_form.get_ylabel().startswith("λ")
    (line,) = lam_form.lines
    np.testing.assert_allclose(line.get_ydata(), [1.5 + 0.1 * e for e in range(20)])
    # the Q̂_c panel: the estimate from episode 4 on, and b = (1 - 0.95^25) 2 / (0.05 * 25) dashed
    curve, b_line = qc_form.lines
    np.testing.assert_allclose(curve.get_ydata()[4:], [e / 4 for e in range(4, 20)])
    assert np.isnan(curve.get_ydata()[:4]).all()
    assert b_line.get_linestyle() == "--" and b_line.get_ydata()[0] == pytest.approx(1.1562, abs=1e-4)
    # Aggregation's MASAC-Lag run has λ but no Q̂_c: its panel says so instead of drawing nothing
    assert len(lam_agg.lines) == 1 and not qc_agg.lines
    assert "no qc_mean_mean" in qc_agg.texts[0].get_text()
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[-1].startswith("discounted threshold b")


def test_a_panel_names_the_lines_drawn_from_only_some_seeds(tmp_path):
    runs_dir = tmp_path / "runs"
    qc_run(runs_dir, lambda e: 1.65)                                              # seed 0 has Q̂_c
    fake_run(runs_dir, "formation", "dpdac-er", 1, 20, 0.0, 3.0)                 # seed 1 does not
    fig = figure_learning_curves(find_runs([runs_dir]), smooth_window=1, panels=dual_panels(dual_threshold))
    lam, qc = fig.axes[:2]
    assert not lam.texts                                                          # λ: both seeds
    assert [t.get_text() for t in qc.texts] == ["qc_mean_mean in\nDPDAC-ER: 1 of 2 seeds"]
    np.testing.assert_allclose(qc.lines[0].get_ydata()[4:], [e / 4 for e in range(4, 20)])   # seed 0's alone


def test_runs_of_several_tasks_get_a_table_per_task(tmp_path):
    grid = tmp_path / "runs"
    fake_run(grid, "formation", "dpdac-er", 0, 10, 0.0, 3.0)
    fake_run(grid, "aggregation", "masac-lag", 0, 10, 0.0, 1.0)
    fake_run(grid, "aggregation", "dpdac-er", 0, 10, 0.0, 1.0)
    collect([grid], tmp_path / "results" / "fig1", say=lambda *_: None)
    report(tmp_path / "results", say=lambda *_: None)
    block = (tmp_path / "results" / "README.md").read_text().split("<!-- generated:fig1 -->\n")[1].split("<!--")[0]
    header = "| task | algorithm | seeds | episodes | final return |"
    agg, form = block.split("**Formation**\n\n")
    assert agg.startswith("**Aggregation**\n\n" + header) and form.startswith(header)
    assert block.count(header) == 2
    # the paper's order of algorithms within a task; final cost 1 and 3 against b̄ = 2
    assert [line.split(" | ")[1] for line in agg.splitlines() if line.startswith("| Aggregation")] == \
        ["DPDAC-ER", "MASAC-Lag"]
    assert "| Formation | DPDAC-ER | 1 | 10 | 9.00 ± 0.00 | 3.000 ± 0.000 | 2 | +1.000 | **no** |" in form


def test_a_folder_named_for_figure_6_or_7_is_drawn_as_that_figure(tmp_path):
    from launch.experiment_plots import plot_local_observation, plot_thresholds
    grid = tmp_path / "runs"
    # Figure 6: DPDAC-ER on Swapping with Table 2's b̄ = 0 (no variant, as results/fig6_20k holds it) and b̄ = 5
    for b_bar, cost, label in ((0.0, 0.5, "dpdac-er"), (5.0, 4.0, "dpdac-er+b_bar=5")):
        d = fake_run(grid, "swapping", label, 0, 10, 0.0, cost)
        exp = json.loads((d / "experiment.json").read_text())
        exp.update(algo="dpdac-er", label=label, overrides={"b_bar": b_bar} if b_bar else {})
        exp["config"]["b_bar"] = b_bar
        (d / "experiment.json").write_text(json.dumps(exp))
    collect([grid], tmp_path / "results" / "fig6_20k", say=lambda *_: None)
    shutil.copytree(tmp_path / "results" / "fig6_20k", tmp_path / "results" / "fig7_20k")
    shutil.copytree(tmp_path / "results" / "fig6_20k", tmp_path / "results" / "other")
    rows = report(tmp_path / "results", say=lambda *_: None)["fig6_20k"]
    assert [(r["label"], r["cost_threshold"], r["holds"]) for r in rows] == \
        [("dpdac-er", 0.0, False), ("dpdac-er+b_bar=5", 5.0, True)]
    # each PNG is the one its figure's own plot function draws from the same files, and they differ from the
    # generic learning curves that any other folder gets
    for name, plot in (("fig6_20k", plot_thresholds), ("fig7_20k", plot_local_observation)):
        expected = plot(find_runs([tmp_path / "results" / name]), tmp_path / f"{name}_direct.png")
        assert (tmp_path / "results" / f"{name}.png").read_bytes() == expected.read_bytes(), name
    pngs = {n: (tmp_path / "results" / f"{n}.png").read_bytes() for n in ("fig6_20k", "fig7_20k", "other")}
    assert len(set(pngs.values())) == 3
    # the λ plot names its lines as the figure does (b̄ = 0 and b̄ = 5), not by the generic labels (DPDAC-ER for
    # Table 2's run)
    fig6 = find_runs([tmp_path / "results" / "fig6_20k"])
    named = lambda_curves(fig6, tmp_path / "named.png", "results/fig6_20k", plot=plot_thresholds)
    generic = lambda_curves(fig6, tmp_path / "generic.png", "results/fig6_20k")
    assert (tmp_path / "results" / "fig6_20k_lambda.png").read_bytes() == named.read_bytes()
    assert named.read_bytes() != generic.read_bytes()


def course_run(grid: Path, costs: list[float], returns: list[float]) -> Path:
    d = fake_run(grid, "swapping", "dac-er", 0, len(costs), 0.0, 0.0)
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "team_return", "team_cost"])
        w.writerows([e, r, c] for e, (r, c) in enumerate(zip(returns, costs)))
    return d


def test_course_by_hand(tmp_path, capsys):
    # window 2: moving means 0, 1, 2, 3, 4, 2.5, 1; a mean equal to a level is not above it
    d = course_run(tmp_path / "g", [0, 0, 2, 2, 4, 4, 1, 1], [-8, -7, -6, -5, -4, -3, -2, -1])
    c = course(find_runs([d])[0], window=2, levels=(1, 3, 5), span=4, last=3)
    assert c["cost_per_span"] == [1.0, 2.5] and c["return_per_span"] == [-6.5, -2.5]
    assert (c["low_cost"], c["low_from"], c["high_cost"], c["high_from"]) == (0.0, 0, 4.0, 4)
    assert c["first_above"] == {1: 2, 3: 4, 5: None}
    # the last 10% of 8 episodes is the last one; the last 3: costs 4, 1, 1 and returns -3, -2, -1
    assert (c["final_cost"], c["final_return"]) == (1.0, -1.0)
    assert (c["last_cost"], c["last_return"]) == (2.0, -2.0)

    assert main(["course", str(tmp_path / "g"), "--window", "2", "--levels", "1", "5", "--span", "4",
                 "--last", "3"]) == 0
    out = capsys.readouterr().out
    assert "Swapping, dac-er, seed 0, 8 episodes" in out
    assert "cost per 4 episodes:   1.00 2.50" in out
    assert "first 2-episode mean cost above 1: from episode 2" in out
    assert "first 2-episode mean cost above 5: never" in out
    assert "last 3: cost 2.000, return -2.00" in out


def test_course_ignores_float_noise_at_a_level(tmp_path):
    # (0.1 + 0.2) / 2 is 0.15000000000000002 in floats: not above 0.15; the next window, 0.25, is
    d = course_run(tmp_path / "g", [0.1, 0.2, 0.3, 0.3], [0.0] * 4)
    assert course(find_runs([d])[0], window=2, levels=(0.15,), span=2)["first_above"] == {0.15: 1}


def test_course_of_a_run_shorter_than_its_window_is_a_one_line_error(tmp_path, capsys):
    course_run(tmp_path / "g", [1.0, 2.0], [0.0, 0.0])
    assert main(["course", str(tmp_path / "g"), "--window", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2 episodes, too few for a 5-episode window" in err[0]
    assert main(["course", str(tmp_path / "nothing")]) == 2
    assert "no run folders" in capsys.readouterr().err
    assert main(["course", str(tmp_path / "g"), "--span", "0"]) == 2
    assert "--span 0: must be at least 1" in capsys.readouterr().err


def test_course_into_a_closed_pipe_stops_without_a_traceback(tmp_path):
    # `course ... | head` closes the pipe early: the reader here closes it before a line is written
    course_run(tmp_path / "g", [1.0, 2.0, 3.0, 4.0], [0.0] * 4)
    proc = subprocess.Popen([sys.executable, "-m", "launch.publish_results", "course", str(tmp_path / "g"),
                             "--window", "2", "--span", "2"], cwd=Path(__file__).resolve().parents[2],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()
    try:
        _, err = proc.communicate(timeout=100)
    finally:
        proc.kill()
    assert err == "" and proc.returncode == 1
