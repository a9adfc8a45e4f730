"""The whole swarm as real OS processes over real Zenoh sessions on loopback (issue 2, checks 2 and 4)."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from swarm_helpers import FAST, config, id_list, launcher_log, rows, run
from swarm_consensus.graph import metropolis_weights, sample_graph

pytestmark = pytest.mark.timeout(300)


def round_neighbours(cfg: dict, round_k: int) -> list[set[int]]:
    run_cfg, topo = cfg["run"], cfg["topology"]
    adj = sample_graph(run_cfg["n_agents"], round_k, run_cfg["seed"], topo["graph"], topo["density"],
                       topo["link_failure_rate"])
    return [set(np.flatnonzero(adj[i]).tolist()) for i in range(run_cfg["n_agents"])]


def tensorboard_mirror_matches_csv(out, metrics) -> None:
    """The launcher's TensorBoard event files hold every episode of the CSV files once (when installed)."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    acc = EventAccumulator(str(out / "tensorboard" / "swarm"), size_guidance={"scalars": 0})
    acc.Reload()
    team = [(e.step, e.value) for e in acc.Scalars("team_return")]
    assert [s for s, _ in team] == [int(r["episode"]) for r in metrics]
    np.testing.assert_allclose([v for _, v in team], [float(r["team_return"]) for r in metrics], rtol=1e-6)
    for i in range(3):
        acc = EventAccumulator(str(out / "tensorboard" / f"agent_{i}"), size_guidance={"scalars": 0})
        acc.Reload()
        assert [e.step for e in acc.Scalars("lambda")] == list(range(len(metrics)))


def test_twenty_episodes_run_as_five_processes(tmp_path):
    out = tmp_path / "run"
    rc = run(out, "--agents", "3", "--episodes", "20", "--seed", "3", *FAST)
    assert rc == 0, launcher_log(out)

    metrics = rows(out / "metrics.csv")
    assert [int(r["episode"]) for r in metrics] == list(range(20))
    assert all(int(r["agents_ready"]) == 3 and int(r["steps"]) == 25 for r in metrics)
    assert (out / "curves.png").stat().st_size > 10_000

    pids = json.loads((out / "pids.json").read_text())
    assert sorted(pids) == ["agent_0", "agent_1", "agent_2", "env_server", "topology"]
    assert len(set(pids.values())) == 5
    for role, pid in pids.items():  # each process says its own pid, so these really were separate processes
        assert re.search(rf"\(pid {pid}\)", (out / "logs" / f"{role}.log").read_text()), role

    cfg = config(out)
    for i in range(3):
        agent_rows = rows(out / f"agent_{i}.csv")
        assert [int(r["episode"]) for r in agent_rows] == list(range(20))
        for k, r in enumerate(agent_rows):
            # one gradient step and one consensus round per episode (batch 25 = one episode of data)
            assert int(r["gradient_steps"]) == k + 1
            assert int(r["rounds"]) == k + 1
            expected = round_neighbours(cfg, k)[i]
            assert id_list(r["neighbours"]) == expected, (i, k)
            # parameter bytes come from, and go to, round-k neighbours only
            assert id_list(r["received_from"]) <= expected
            assert id_list(r["sent_to"]) <= expected
            assert id_list(r["received_from"]) == expected, f"lost a link on loopback: agent {i} round {k}"
        assert int(agent_rows[-1]["rejected_not_neighbour"]) == 0
        # one inbound message per step (26 Steps per 25-step episode: t = 0..25), one push and one verdict per
        # round-k neighbour; and about one wake-up of the main thread per message (two per step would fail this);
        # a wait that ends at its deadline with no message (a loaded machine's stall) is not a wake-up by a message
        previous = {"msgs_step": 0, "msgs_params": 0, "msgs_verdict": 0, "wakeups": 0, "wakeups_idle": 0}
        for k, r in enumerate(agent_rows):
            got = {name: int(r[name]) - previous[name] for name in previous}
            degree = len(round_neighbours(cfg, k)[i])
            assert got["msgs_step"] == 26, (i, k, got)
            assert got["msgs_params"] == degree and got["msgs_verdict"] == degree, (i, k, degree, got)
            assert got["wakeups"] - got["wakeups_idle"] <= 26 + 2 * degree + 4, (i, k, got)
            previous = {name: int(r[name]) for name in previous}

    tensorboard_mirror_matches_csv(out, metrics)

    env = json.loads((out / "env_server.json").read_text())
    assert set(env["received"]) <= {"action", "ready", "spec", "alive"}
    assert env["received"]["action"] == 3 * 25 * 20
    # ready reports are put again each second until the episode starts: at least one per agent per barrier
    assert env["received"]["ready"] >= 3 * 21
    assert env["wakeups"] <= sum(env["received"].values()), env
    # parameters are ~100 kB per agent even at hidden 32; the env server's largest message is a ready report
    assert env["max_payload_bytes"] < 8_000
    assert env["missing_actions"] == 0


def test_consensus_shrinks_disagreement_when_learning_is_off(tmp_path):
    out = tmp_path / "run"
    rc = run(out, "--agents", "3", "--episodes", "12", "--density", "0.67", "--lr-q", "0", "--lr-pi", "0",
             "--lr-lambda", "0", "--lr-alpha", "0", *FAST)
    assert rc == 0, launcher_log(out)
    cfg = config(out)
    for k in range(12):  # 2 of 3 links per round: every G_k is a connected path
        adj = sample_graph(3, k, cfg["run"]["seed"], "random", 0.67)
        assert adj.sum() == 4 and np.allclose(metropolis_weights(adj).sum(1), 1)
    d = np.array([float(r["disagreement"]) for r in rows(out / "metrics.csv")])
    assert d[0] > 0
    # each mixed vector is a convex combination of the old ones: the max deviation never grows
    assert np.all(d[1:] <= d[:-1] * (1 + 1e-4) + 1e-6), d
    # and on connected graphs it contracts (second eigenvalue of a 3-path's W is 2/3; (2/3)^11 ≈ 0.012)
    assert d[-1] < 0.05 * d[0], d
