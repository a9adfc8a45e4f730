"""Hosts launched with different run flags (docs/multi-host.md): an agent whose shared settings differ from the
env server's names the settings and stops; the hosts that agree train on without it. Three launchers on
loopback stand for three hosts (the env/topology host and two agent hosts), each with its own run folder."""
from __future__ import annotations

import uuid

import pytest

from launch.run_swarm import free_port
from swarm_helpers import FAST, finish, launcher_log, rows, swarm

pytestmark = pytest.mark.timeout(300)


def test_an_agent_host_with_other_run_flags_is_refused_and_the_others_train_on(tmp_path):
    episodes = 12
    common = ["--agents", "3", "--episodes", str(episodes), "--run-id", "hosts" + uuid.uuid4().hex[:8],
              "--rendezvous", f"tcp/127.0.0.1:{free_port()}", "--start-timeout-s", "20", *FAST]
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    # host c: its own folder and checkpoint cadence are its own business; another critic learning rate is not.
    # A restart would be refused again: the agent exits with status 3 (unrecoverable), which host c's supervisor
    # does not restart, so its launcher gives up at the first refusal
    with swarm(a, "--role", "env,topology", *common) as env_host, \
            swarm(b, "--role", "agents", "--agent-ids", "0,1", *common) as agents_b, \
            swarm(c, "--role", "agents", "--agent-ids", "2", *common, "--lr-q", "0.002",
                  "--checkpoint-every", "7") as agents_c:
        assert finish(agents_c) == 1, launcher_log(c)
        assert ("run failed: agent_2 exited with status 3 (cannot take part in this run: not restarted); "
                "stopping the swarm") in launcher_log(c)
        assert "restart" not in (c / "faults.csv").read_text().split("\n", 1)[1]
        log_c = (c / "logs" / "agent_2.log").read_text()
        assert "run settings differ from the env server's" in log_c, log_c[-2000:]
        assert "learner.lr_q: 0.002 here, 0.005 there" in log_c   # Table 2: l_Q = 5e-3
        assert "checkpoint_every" not in log_c and "out_dir" not in log_c
        assert not (c / "agent_2.csv").exists()       # it never played
        assert finish(agents_b) == 0, launcher_log(b)
        assert finish(env_host) == 0, launcher_log(a)
    metrics = rows(a / "metrics.csv")
    assert [int(r["episode"]) for r in metrics] == list(range(episodes))
    assert {int(r["agents_ready"]) for r in metrics} == {2}
    for i in (0, 1):
        assert int(rows(b / f"agent_{i}.csv")[-1]["episode"]) == episodes - 1
