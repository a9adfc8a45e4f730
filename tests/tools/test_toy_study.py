"""Appendix H at small scale, in one process: N = 4, b = 1 (optimum reward min(N/2, b) = 1).

The decentralized DPDAC (6)-(8) must end near the constrained optimum; the unconstrained decentralized
baseline must end clearly above the threshold (its optimum is reward 2 at cost 2). Both can fail."""

import csv

import pytest

from launch.toy_study import main, run_variant, tail_means
from swarm_tasks import optimal_reward


@pytest.mark.timeout(120)
def test_dpdac_reaches_the_constrained_optimum_n4_b1():
    assert optimal_reward(4, 1) == 1.0
    final = tail_means(run_variant("dpdac", n_agents=4, threshold=1.0, iterations=8000, seed=0))
    assert abs(final["reward"] - 1.0) <= 0.3, final
    assert final["cost"] <= 1.3, final
    assert 0.5 < final["lambda"] < 1.5, final  # the multiplier of this game is about 1


@pytest.mark.timeout(120)
def test_unconstrained_baseline_violates_the_threshold_n4_b1():
    final = tail_means(run_variant("unconstrained", n_agents=4, threshold=1.0, iterations=2000, seed=0))
    assert final["cost"] > 1.5, final
    assert final["reward"] > 1.5, final
    assert final["lambda"] == 0.0


@pytest.mark.timeout(120)
def test_cli_writes_csvs_plot_and_summary(tmp_path, capsys):
    summary = main(["--agents", "4", "--threshold", "1", "--iterations", "40", "--seeds", "0", "1",
                    "--workers", "1", "--out", str(tmp_path)])
    for variant in ("dpdac", "centralized", "unconstrained"):
        for seed in (0, 1):
            with open(tmp_path / f"{variant}_seed{seed}.csv", newline="") as fh:
                rows = list(csv.DictReader(fh))
            assert len(rows) == 40 and rows[0].keys() >= {"iteration", "reward", "cost", "lambda"}
            assert set(summary["results"][variant][str(seed)]) >= {"reward", "cost", "lambda"}
    assert (tmp_path / "toy_study.png").stat().st_size > 0 and (tmp_path / "summary.json").exists()
    assert "last 10%" in capsys.readouterr().out
    assert summary["links"] == 2  # round(0.4 * 6)

