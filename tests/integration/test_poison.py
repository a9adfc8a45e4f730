"""A compromised agent serving poisoned parameters (red-team fault injection, issue 20): with --max-param-distance
its neighbours refuse every push, count each refusal, and their λ stays where their own dual steps put it."""
from __future__ import annotations

import pytest

from swarm_helpers import FAST, id_list, launcher_log, rows, run

pytestmark = pytest.mark.timeout(300)


def test_a_poisoning_neighbour_is_refused_in_every_round_it_is_a_neighbour(tmp_path):
    out = tmp_path / "run"
    episodes = 12
    rc = run(out, "--agents", "3", "--episodes", str(episodes), "--seed", "2", "--density", "0.67",
             "--poison-agents", "1", "--max-param-distance", "3", "--round-timeout-s", "1", *FAST)
    assert rc == 0, launcher_log(out)
    for i in (0, 2):
        agent = rows(out / f"agent_{i}.csv")
        assert [int(r["complete"]) for r in agent] == [1] * episodes
        # agent 1 pushes once per round it is a neighbour in: every one of those pushes is refused, as `far`
        rounds_with_1 = sum(1 in id_list(r["neighbours"]) for r in agent)
        assert rounds_with_1 >= 3, "the graph never linked agent 1: the test shows nothing"
        assert int(agent[-1]["rejected_far"]) == rounds_with_1
        assert not any(1 in id_list(r["received_from"]) for r in agent)
        # λ_max = 100 served every round would have pulled λ above 30 within a few rounds (launch/poison_study.py);
        # the agents' own dual steps move it by at most l_λ per gradient step from 1.65
        assert max(float(r["lambda"]) for r in agent) < 2.0
    # agent 1 itself learns and mixes honestly: it took the others' parameters whenever they linked both ways
    assert int(rows(out / "agent_1.csv")[-1]["rejected_far"]) == 0
