"""What the env server takes from a ready report (env_server/metrics.py: check_ready_report)."""
import numpy as np
import pytest

from env_server.metrics import MAX_STAT, Summary, check_ready_report
from swarm_proto.messages import ProtocolError, Reject, Ready

DIGEST = np.zeros(8, np.float32)


def test_a_sane_report_passes_whole():
    assert check_ready_report(Ready(3, {"return": -12.5, "loss_critic_r": 1e11}, DIGEST)) == []


def test_a_figure_too_large_to_show_is_named_but_the_report_stands():
    # an honest agent whose critic diverged (seen with a poisoning neighbour: critic loss 1.5e10 and rising);
    # refusing its report would hold every barrier for its timeout (30 s an episode in launch/poison_study.py)
    report = Ready(3, {"return": -12.5, "loss_critic_r": 2 * MAX_STAT, "loss_critic_c": -3e13}, DIGEST)
    assert check_ready_report(report) == ["loss_critic_r", "loss_critic_c"]


@pytest.mark.parametrize("report, reason", [
    (Ready(3, {"Return": 1.0}, DIGEST), Reject.RANGE),                       # not a lowercase name
    (Ready(3, {"x" * 65: 1.0}, DIGEST), Reject.RANGE),                       # a name of 65 characters
    (Ready(3, {f"s{k}": 1.0 for k in range(65)}, DIGEST), Reject.RANGE),    # 65 figures > 64
    (Ready(3, {}, np.zeros((2, 4), np.float32)), Reject.SHAPE),             # not a flat sketch
    (Ready(3, {}, np.zeros(0, np.float32)), Reject.SHAPE),
    (Ready(3, {}, np.zeros(8, np.float64)), Reject.DTYPE),
])
def test_malformed_reports_are_refused_with_a_reason(report, reason):
    with pytest.raises(ProtocolError) as err:
        check_ready_report(report)
    assert err.value.reason is reason


def test_an_episode_row_averages_the_reports_that_closed_it():
    # two constrained agents and one that reported no dual step yet (its buffer still filling)
    reports = {0: Ready(3, {"lambda": 1.5, "alpha": 0.2, "qc_mean": 1.25, "loss_dual": -0.5, "rejected": 2.0},
                        np.array([1, 0], np.float32)),
               1: Ready(3, {"lambda": 2.5, "alpha": 0.4, "qc_mean": 0.75, "loss_dual": -1.5},
                        np.array([0, 1], np.float32)),
               2: Ready(3, {"lambda": 2.0, "alpha": 0.6}, np.array([1, 1], np.float32))}
    row = Summary(n_agents=4).summarise(reports, play_s=0.5, total_s=0.75, env_rejects=1)
    assert row["lambda_mean"] == pytest.approx(2.0) and row["alpha_mean"] == pytest.approx(0.4)
    # Q̂_c and J_D over the agents that reported them: (1.25 + 0.75) / 2 and (-0.5 - 1.5) / 2
    assert row["qc_mean_mean"] == pytest.approx(1.0) and row["loss_dual_mean"] == pytest.approx(-1.0)
    assert row["loss_actor_mean"] == ""                    # nobody reported it
    assert (row["lambda_0"], row["lambda_2"], row["lambda_3"]) == (1.5, 2.0, "")   # agent 3 sent no report
    assert row["agents_ready"] == 3 and row["agent_rejects"] == 2 and row["env_rejects"] == 1
    # max_i |x_i - mean| with mean (2/3, 2/3): |(1/3, -2/3)| = |(-2/3, 1/3)| = √5/3 > |(1/3, 1/3)|
    assert row["disagreement"] == pytest.approx(5 ** 0.5 / 3)
    assert row["average_drift"] == ""                      # drift needs all 4 agents' sketches


def test_an_unconstrained_learners_row_leaves_the_dual_columns_empty():
    row = Summary(n_agents=1).summarise({0: Ready(3, {"lambda": 0.0, "alpha": 0.1}, DIGEST)}, 0.5, 0.75, 0)
    assert row["qc_mean_mean"] == "" and row["loss_dual_mean"] == ""
    assert row["average_drift"] == 0.0                     # the first full sketch is the reference
