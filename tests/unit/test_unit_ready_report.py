"""What the env server takes from a ready report (env_server/metrics.py: check_ready_report)."""
import numpy as np
import pytest

from env_server.metrics import MAX_STAT, check_ready_report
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
