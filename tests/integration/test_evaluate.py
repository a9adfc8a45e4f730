"""A real tiny run through run_swarm, then evaluate (checkpoints in one process) and render it; and a small grid
through run_experiment: folders, plot, evaluation summary, skipping finished runs, resuming an interrupted one."""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from PIL import Image, ImageSequence

from launch.experiment_plots import REQUIRED_COLUMNS
from swarm_helpers import FAST, ROOT, launcher_log, rows, run
from swarm_tasks import rendering

pytestmark = pytest.mark.timeout(300)
EPISODES = 30
TINY = ["N=3", "D=25", "B=5000", "hidden=32"]


def tool(name: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "launch" / name), *map(str, args)], cwd=str(ROOT),
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluate") / "run"
    rc = run(out, "--agents", "3", "--task", "formation", "--episodes", str(EPISODES), "--seed", "4", *FAST)
    assert rc == 0, launcher_log(out)
    return out


def test_evaluate_reproduces_the_last_training_episodes_within_noise(trained):
    metrics = rows(trained / "metrics.csv")
    assert len(metrics) == EPISODES and set(REQUIRED_COLUMNS) <= set(metrics[0])
    done = tool("evaluate.py", trained, "--episodes", "10")
    assert done.returncode == 0, done.stderr
    report = json.loads((trained / "evaluation.json").read_text())
    assert report["learners"] == ["agent_0", "agent_1", "agent_2"] and report["checkpoint_episode"] == EPISODES
    assert report["episodes"] == 10 and len(report["returns"]) == 10 and report["deterministic"]
    for key in ("return_mean", "return_std", "cost_mean", "cost_std"):
        assert np.isfinite(report[key]), key
    assert f"return {report['return_mean']:.3f}" in done.stdout
    # "within noise": the evaluated mean return lies within 3 std (episode to episode) of the mean of the last 10
    # training episodes. Training acts stochastically, evaluation deterministically, on other start states.
    last = np.array([float(r["team_return"]) for r in metrics[-10:]])
    tail = report["training_last"]
    assert tail["return_mean"] == pytest.approx(last.mean()) and tail["return_std"] == pytest.approx(last.std())
    gap = abs(report["return_mean"] - last.mean())
    print(f"\nevaluated {report['return_mean']:.3f} ± {report['return_std']:.3f} (10 deterministic episodes), "
          f"cost {report['cost_mean']:.3f} ± {report['cost_std']:.3f}; last 10 training {last.mean():.3f} ± "
          f"{last.std():.3f}, cost {tail['cost_mean']:.3f} ± {tail['cost_std']:.3f}; gap {gap:.3f} = "
          f"{gap / last.std():.2f} std")
    assert gap <= 3 * last.std(), (report["return_mean"], last.mean(), last.std())
    costs = np.array([float(r["team_cost"]) for r in metrics[-10:]])
    assert abs(report["cost_mean"] - costs.mean()) <= 3 * costs.std() + 1e-9
    # the policies act deterministically: evaluating again gives the very same numbers
    from launch.evaluate import evaluate_run
    again = evaluate_run(trained, 10, write=False)
    assert again["returns"] == report["returns"] and again["costs"] == report["costs"]


def test_sampled_actions_and_the_policy_statistics(trained):
    import torch

    from launch.evaluate import TeamPolicy, episode_seed, evaluate_run, play
    report = evaluate_run(trained, 3, write=False, sampled=True)
    plain = evaluate_run(trained, 3, write=False)
    assert report["returns"] == plain["returns"] and report["costs"] == plain["costs"]   # sampling changes nothing
    again = evaluate_run(trained, 3, write=False, sampled=True)
    assert again["sampled"] == report["sampled"]                                          # seeded: it repeats
    assert report["sampled"]["returns"] != report["returns"] and len(report["sampled"]["costs"]) == 3
    pol = report["policy"]
    run = json.loads((trained / "config.json").read_text())["run"]
    assert pol["states"] == 3 * run["episode_length"] and pol["target_entropy"] == -2.0
    alphas = [float(torch.load(trained / "checkpoints" / f"agent_{i}.pt", weights_only=True)["learner"]["log_alpha"]
                    .exp()) for i in range(3)]
    assert pol["alpha"] == pytest.approx(np.mean(alphas))
    # the entropy of tanh(u), u ~ N(m, s²) per action dimension, is the Gaussian's 0.5 log(2πe s²) plus
    # E[log(1 - tanh(u)²)]; the latter by 40-point Gauss-Hermite quadrature on each visited state, against the
    # report's 16-sample Monte Carlo estimate
    policy = TeamPolicy(trained)
    visited: list[np.ndarray] = []
    for k in range(3):
        play(policy, episode_seed(policy.run.seed, k), visited=visited)
    nodes, weights = np.polynomial.hermite_e.hermegauss(40)
    weights = weights / weights.sum()
    per_agent = []
    for j in range(3):
        with torch.no_grad():
            mean, log_std = policy.actor_of(j)(torch.as_tensor(np.stack(visited)[:, j]))
        m, s = mean.numpy().astype(np.float64), log_std.exp().numpy().astype(np.float64)
        u = m[..., None] + s[..., None] * nodes                                   # (T, A, nodes)
        log_jac = (np.log1p(-np.tanh(u) ** 2 + 1e-300) * weights).sum(-1)        # E[log(1 - tanh²)]
        per_agent.append((0.5 * np.log(2 * np.pi * np.e * s ** 2) + log_jac).sum(-1).mean())
        assert np.all(np.isfinite(log_jac))
    exact = float(np.mean(per_agent))
    print(f"\nentropy {pol['entropy']:.4f} (Monte Carlo) against {exact:.4f} (quadrature)")
    assert pol["entropy"] == pytest.approx(exact, abs=0.05)
    assert pol["action_std"] > 0 and 0 <= pol["deterministic_action_norm"] <= np.sqrt(2)


def agent_centres(frame: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(np.all(frame == np.array(rendering.AGENT, np.uint8), axis=-1))
    return np.array([xs.mean(), ys.mean()]) if len(xs) else np.array([np.nan, np.nan])


def test_render_writes_a_gif_whose_frames_show_the_agents_moving(trained, tmp_path):
    gif = tmp_path / "episode.gif"
    done = tool("render.py", trained, "--out", gif, "--last-frame", tmp_path / "last.png")
    assert done.returncode == 0, done.stderr
    with Image.open(gif) as im:
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]
    assert len(frames) == 26                                     # the reset and 25 steps
    assert sum(np.any(a != b) for a, b in zip(frames, frames[1:])) >= 20
    first, last = agent_centres(frames[0]), agent_centres(frames[-1])
    assert np.all(np.isfinite(first)) and np.linalg.norm(first - last) > 2.0   # the agents' pixels moved


def test_a_missing_checkpoint_is_one_line_and_exit_status_2(trained, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(trained, broken)
    (broken / "checkpoints" / "agent_1.pt").unlink()
    for name, extra in (("evaluate.py", []), ("render.py", ["--out", tmp_path / "x.gif"]),
                        ("cost_profile.py", ["--episodes", "2"])):
        done = tool(name, broken, *extra)
        assert done.returncode == 2, (name, done.stdout, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and "agent_1.pt" in lines[0], (name, done.stderr)
    assert not (tmp_path / "x.gif").exists()


def test_the_cost_profile_is_of_the_sampled_episodes_that_evaluate_plays(trained):
    from launch.cost_profile import profile
    from launch.evaluate import evaluate_run
    T = json.loads((trained / "config.json").read_text())["run"]["episode_length"]
    _, per_step = profile(trained, 3)
    assert per_step.shape == (3, T) and (per_step >= 0).all()
    # each episode's steps add up to the team cost evaluate.py --sampled reports for the same seed and noise
    sampled = evaluate_run(trained, 3, write=False, sampled=True)["sampled"]
    np.testing.assert_allclose(per_step.sum(axis=1), sampled["costs"], rtol=1e-9)
    done = tool("cost_profile.py", trained, "--episodes", "3")
    assert done.returncode == 0, done.stderr
    b = (1 - 0.95 ** T) * 2.0 / (0.05 * T)                       # Formation: b̄ = 2, γ = 0.95
    assert "3 sampled episodes" in done.stdout and f"b = {b:.4f}" in done.stdout, done.stdout
    assert f"episode cost {per_step.sum(axis=1).mean():.3f}" in done.stdout
    assert "training episodes" not in done.stdout       # the run has fewer than the default window's 2,000
    # over a window the run has, the buffer comparison is read from its metrics.csv
    from launch.cost_profile import older_transitions
    costs = np.array([float(r["team_cost"]) for r in rows(trained / "metrics.csv")])
    done = tool("cost_profile.py", trained, "--episodes", "1", "--window", "10")
    assert done.returncode == 0, done.stderr
    buffer = json.loads((trained / "config.json").read_text())["learner"]["buffer_size"]
    old = older_transitions(costs, buffer // T, 10, 0.95)
    assert (f"last 10 training episodes: the buffer's cost {old['buffer_cost']:.3f} per episode, "
            f"{old['ratio']:.2f} times theirs ({old['window_cost']:.3f})") in done.stdout, done.stdout
    assert "(Q̂_c logged at the buffer test's states: " in done.stdout


def grid(out, *extra: str) -> subprocess.CompletedProcess:
    return tool("run_experiment.py", "--tasks", "formation", "--algos", "dpdac-er", "dac-er", "--seeds", "0", "1",
                "--set", *TINY, "M=8", "--eval-episodes", "3", "--out", out, *extra, timeout=280)


def test_small_grid_gives_folders_plot_summary_and_skips_finished_runs(tmp_path):
    out = tmp_path / "grid"
    done = grid(out)
    assert done.returncode == 0, done.stdout + done.stderr
    dirs = [out / "formation" / a / f"seed{s}" for a in ("dpdac-er", "dac-er") for s in (0, 1)]
    for d in dirs:
        assert len(rows(d / "metrics.csv")) == 8
        exp = json.loads((d / "experiment.json").read_text())
        cfg = json.loads((d / "config.json").read_text())
        assert exp["config"]["M"] == 8 and exp["config"]["l_pi"] == 4e-4 and exp["attempts"][-1]["returncode"] == 0
        assert cfg["learner"]["algo"] == exp["algo"] and cfg["run"]["n_agents"] == 3
        assert (d / "evaluation.json").exists()
    assert (out / "curves.png").stat().st_size > 30_000
    summary = json.loads((out / "evaluation_summary.json").read_text())
    assert sorted(g["label"] for g in summary["groups"]) == ["dac-er", "dpdac-er"]
    assert all(g["seeds"] == [0, 1] for g in summary["groups"])
    assert "| formation | dpdac-er | 2 |" in (out / "evaluation_summary.md").read_text()
    stamps = {d: (d / "metrics.csv").stat().st_mtime_ns for d in dirs}

    again = grid(out)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "4 finished already (skipped)" in again.stdout and "starting" not in again.stdout
    assert {d: (d / "metrics.csv").stat().st_mtime_ns for d in dirs} == stamps

    # a grid of seed 1 alone keeps seed 0's rows (still evaluated) in the summary; a run whose evaluation is
    # gone drops out
    (dirs[2] / "evaluation.json").unlink()          # dac-er seed 0
    part = tool("run_experiment.py", "--tasks", "formation", "--algos", "dpdac-er", "dac-er", "--seeds", "1",
                "--set", *TINY, "M=8", "--eval-episodes", "3", "--out", out, timeout=280)
    assert part.returncode == 0, part.stdout + part.stderr
    summary = json.loads((out / "evaluation_summary.json").read_text())
    seeds = {g["label"]: g["seeds"] for g in summary["groups"]}
    assert seeds == {"dpdac-er": [0, 1], "dac-er": [1]}, summary
    assert [(r["label"], r["seed"]) for r in summary["runs"]] == [("dac-er", 1), ("dpdac-er", 0), ("dpdac-er", 1)]


@pytest.mark.timeout(480)
def test_an_interrupted_grid_continues_where_it_stopped_and_kept_its_finished_run_evaluated(tmp_path):
    out = tmp_path / "grid"
    cmd = [sys.executable, str(ROOT / "launch" / "run_experiment.py"), "--tasks", "formation", "--algos", "dpdac-er",
           "--seeds", "0", "1", "--set", *TINY, "M=80", "checkpoint_every=10", "--eval-episodes", "2",
           "--progress-every", "1", "--out", str(out)]
    first, second = (out / "formation" / "dpdac-er" / f"seed{s}" for s in (0, 1))
    metrics = second / "metrics.csv"
    proc = subprocess.Popen(cmd, cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # seed 0 finishes and is evaluated beside seed 1, before the grid ends
        deadline = time.monotonic() + 200
        while (not (first / "evaluation.json").exists() or not metrics.exists() or len(rows(metrics)) < 15) \
                and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stdout.read()
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        text, _ = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, text
    assert "interrupted" in text and "episodes" in text
    assert "[eval] formation/dpdac-er/seed0: return" in text and "(2 episodes)" in text, text
    report = json.loads((first / "evaluation.json").read_text())
    assert report["episodes"] == 2 and report["checkpoint_episode"] == 80
    assert not (second / "evaluation.json").exists()
    stopped = len(rows(metrics))
    assert 15 <= stopped < 80, text
    evaluated = (first / "evaluation.json").stat().st_mtime_ns

    done = subprocess.run(cmd, cwd=str(ROOT), capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 finished already (skipped), 1 to resume" in done.stdout
    assert "resuming formation/dpdac-er/seed1" in done.stdout
    assert [int(r["episode"]) for r in rows(metrics)] == list(range(80))
    attempts = json.loads((second / "experiment.json").read_text())["attempts"]
    assert [a["state"] for a in attempts] == ["new", "resume"] and attempts[-1]["episodes"] == 80
    assert "resumed from" in (second / "logs" / "agent_0.log").read_text()
    # every agent resumed with its whole replay buffer, at the end of the episode the interruption let finish: one
    # more 25-step episode a row, as if it had never stopped
    for i in range(3):
        sizes = [int(r["buffer"]) for r in rows(second / f"agent_{i}.csv")]
        assert sizes == [25 * (k + 1) for k in range(80)], (i, sizes)
    assert not (second / "checkpoints" / "agent_0.replay").exists()   # a finished run keeps its latest episodes only
    # seed 0's evaluation is reused, seed 1 evaluated once, as it finished; the summary has both
    assert (first / "evaluation.json").stat().st_mtime_ns == evaluated
    assert done.stdout.count("[eval] formation/dpdac-er/seed1: return") == 1, done.stdout
    summary = json.loads((out / "evaluation_summary.json").read_text())
    assert [(r["seed"], r["episodes"]) for r in summary["runs"]] == [(0, 2), (1, 2)]
