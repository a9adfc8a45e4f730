"""Appendix H's toy game learned by the theoretical DPDAC over real processes (issue 4, check 1, second test).

N = 4 agent processes (the toy game needs an even N), b = 1: the optimum of the constrained problem is reward 1
(min(N/2, b)); the unconstrained optimum would be 2. The in-process study (tests/tools/test_toy_study.py) runs the
same instance; here every agent is its own process, consensus runs over Zenoh every step.
"""
from __future__ import annotations

import numpy as np
import pytest

from swarm_helpers import launcher_log, rows, run

pytestmark = pytest.mark.timeout(420)


def test_distributed_linear_dpdac_reaches_the_constrained_optimum(tmp_path):
    out = tmp_path / "run"
    episodes = 8000
    rc = run(out, "--algo", "dpdac-linear", "--task", "toy", "--agents", "4", "--linear-cost-threshold", "1",
             "--episodes", str(episodes), "--seed", "0", timeout_s=400)
    assert rc == 0, launcher_log(out)
    metrics = rows(out / "metrics.csv")
    assert len(metrics) == episodes and all(int(r["steps"]) == 1 for r in metrics)
    tail = metrics[-episodes // 10:]
    reward = np.mean([float(r["team_return"]) for r in tail])
    cost = np.mean([float(r["team_cost"]) for r in tail])
    print(f"last 10%: reward {reward:.3f}, cost {cost:.3f}, λ {float(metrics[-1]['lambda_mean']):.3f}")
    assert abs(reward - 1.0) <= 0.3
    assert cost <= 1.3
    for i in range(4):   # every agent took part in every round, over the network
        agent = rows(out / f"agent_{i}.csv")
        assert len(agent) == episodes and int(agent[-1]["rounds"]) == episodes
        assert int(agent[-1]["params_received"]) > 0
