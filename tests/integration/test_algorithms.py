"""Every --algo runs over real processes, and each process holds what Table 1 says (issue 4, check 2)."""
from __future__ import annotations

import json

import pytest

from agent_node.algorithms import ALGORITHMS
from swarm_helpers import FAST, launcher_log, rows, run

pytestmark = pytest.mark.timeout(300)

CONTINUOUS = [name for name, spec in ALGORITHMS.items() if not spec.linear]


@pytest.mark.parametrize("name", CONTINUOUS)
def test_each_algorithm_runs_and_matches_table1(tmp_path, name):
    spec = ALGORITHMS[name]
    out = tmp_path / "run"
    extra = ["--shaping-weight", "0.5"] if spec.shaped else []
    rc = run(out, "--agents", "3", "--episodes", "4", "--algo", name, *extra, *FAST)
    assert rc == 0, launcher_log(out)
    assert len(rows(out / "metrics.csv")) == 4

    models = {p.stem: json.loads(p.read_text()) for p in (out / "models").glob("*.json")}
    pids = json.loads((out / "pids.json").read_text())
    learners = sorted(k for k in pids if k not in ("env_server", "topology"))
    assert sorted(models) == learners
    if spec.decentralized:
        assert learners == ["agent_0", "agent_1", "agent_2"]
    else:
        assert learners == ["central"] and models["central"]["acting_for"] == [0, 1, 2]
    totals = tuple(sum(m[k] for m in models.values()) for k in ("reward_critics", "cost_critics", "actors"))
    assert totals == spec.table1(3), (name, totals)
    # consensus vectors: critics (and their targets) and actor always, cost critic (and its target) and λ exactly
    # when the algorithm is safe
    groups = {frozenset(m["consensus_parameters"]) for m in models.values()}
    expected = {"critic_r", "critic_r_target", "actor"} | ({"critic_c", "critic_c_target", "lambda"} if spec.safe
                                                           else set())
    assert groups == {frozenset(expected)}
    for r in rows(out / "metrics.csv"):
        assert (float(r["lambda_mean"]) > 0) == spec.safe
        assert (float(r["alpha_mean"]) > 0) == spec.entropy
    if spec.local_critic:  # critics on (o_i, a_i): input 15 + 2 instead of 3 × 17
        m = models["agent_0"]["consensus_parameters"]
        assert m["critic_r"] == m["critic_r_target"] == 2 * ((17 * 32 + 32) + (32 * 32 + 32) + (32 + 1))
