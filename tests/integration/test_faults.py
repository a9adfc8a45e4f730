"""Faults (issue 5): failed links keep W stochastic and consensus converging; killed, paused and restarted
processes never stop the run; a restarted agent continues from its checkpoint."""
from __future__ import annotations

import re

import numpy as np
import pytest

from swarm_helpers import FAST, config, id_list, launcher_log, rows, run
from swarm_consensus.graph import metropolis_weights, sample_graph

pytestmark = pytest.mark.timeout(400)
LEARNING_OFF = ["--lr-q", "0", "--lr-pi", "0", "--lr-lambda", "0", "--lr-alpha", "0"]
QUICK_TIMEOUTS = ["--lease-ms", "2000", "--round-timeout-s", "1.0", "--topology-timeout-s", "1.0",
                  "--verdict-grace-s", "0.3", "--barrier-timeout-s", "10"]


def effective_rows(out, n_agents: int) -> list[float]:
    """Σ_j w_eff(i, j) for every agent and round: the self weight actually used plus the weights of the links used."""
    cfg = config(out)
    seed, topo = cfg["run"]["seed"], cfg["topology"]
    sums = []
    for i in range(n_agents):
        for r in rows(out / f"agent_{i}.csv"):
            k = int(r["episode"])
            w = metropolis_weights(sample_graph(n_agents, k, seed, topo["graph"], topo["density"],
                                                topo["link_failure_rate"]))
            used = id_list(r["received_from"])
            assert used <= set(np.flatnonzero(w[i] > 0)) - {i}
            sums.append(float(r["self_weight"]) + sum(w[i, j] for j in used))
    return sums


@pytest.mark.parametrize("fault", [["--link-failure-rate", "0.3"], ["--transport-loss", "0.3"]],
                         ids=["graph-level", "transport-level"])
def test_failed_links_keep_rows_stochastic_and_consensus_converging(tmp_path, fault):
    out = tmp_path / "run"
    rc = run(out, "--agents", "3", "--episodes", "50", "--density", "0.67", *fault, *LEARNING_OFF, *FAST)
    assert rc == 0, launcher_log(out)
    sums = effective_rows(out, 3)
    assert len(sums) == 150 and np.allclose(sums, 1.0, atol=1e-6)
    metrics = rows(out / "metrics.csv")
    d = np.array([float(r["disagreement"]) for r in metrics])
    assert d[-1] <= 1e-3 * d[0], d
    # both ends of a failed link drop it, so the network average does not move (float32 rounding aside)
    drift = np.array([float(r["average_drift"]) for r in metrics])
    assert drift.max() < 1e-5, drift.max()
    if "--link-failure-rate" in fault:   # the topology removed links: fewer neighbours than 2 links per round give
        ends = sum(len(id_list(r["neighbours"])) for i in range(3) for r in rows(out / f"agent_{i}.csv"))
        assert 0 < ends < 2 * 2 * 50, ends
    else:                                # the agents discarded parameters and both ends dropped those links
        last = [rows(out / f"agent_{i}.csv")[-1] for i in range(3)]
        assert sum(int(r["params_dropped"]) for r in last) > 0
        assert sum(int(r["links_dropped_by_peer"]) for r in last) > 0


def test_one_sided_link_drops_move_the_average(tmp_path):
    """The same transport loss without the verdict exchange: rows stay stochastic but the average drifts."""
    out = tmp_path / "run"
    rc = run(out, "--agents", "3", "--episodes", "30", "--density", "0.67", "--transport-loss", "0.3",
             "--symmetric-links", "false", *LEARNING_OFF, *FAST)
    assert rc == 0, launcher_log(out)
    assert np.allclose(effective_rows(out, 3), 1.0, atol=1e-6)
    drift = max(float(r["average_drift"]) for r in rows(out / "metrics.csv"))
    assert drift > 1e-3, drift


def test_killed_agent_restarts_from_its_checkpoint_and_paused_agent_does_not_stall_the_rest(tmp_path):
    out = tmp_path / "run"
    every = 5
    # At up to ~35 episodes/s (3 agents, small networks), agent 1's restart (0.5 s, then a new process: imports,
    # sessions, its checkpoint) has taken 40-60 episodes, and a 3 s pause ~30-60 more. So the pause comes late
    # enough that agent 1 is back (only agent 2 is missing in it), and the run goes on long enough after it for
    # agent 2 to play again; with 120 episodes and the pause at 70 both were missed now and then.
    episodes = 220
    pause_at = 100
    rc = run(out, "--agents", "3", "--episodes", str(episodes), "--checkpoint-every", str(every), *QUICK_TIMEOUTS,
             "--fault", "kill_agent:agent=1,at=12,restart_after=0.5",
             "--fault", f"pause_agent:agent=2,at={pause_at},for=3", "--checkpoint-buffer-episodes", "3",
             *[f for f in FAST if f not in ("--checkpoint-every", "0")])
    assert rc == 0, launcher_log(out)
    faults = rows(out / "faults.csv")
    killed_at = int(next(f["episode"] for f in faults if f["action"] == "SIGKILL"))
    agent1 = rows(out / "agent_1.csv")
    episodes1 = [int(r["episode"]) for r in agent1]
    before = [r for r in agent1 if int(r["episode"]) < killed_at]
    after = [r for r in agent1 if int(r["episode"]) > int(before[-1]["episode"])]
    assert before and after, episodes1
    log1 = (out / "logs" / "agent_1.log").read_text()
    m = re.search(r"resumed from .* \(episode (\d+), λ ([\d.]+), α ([\d.]+)\)", log1)
    assert m, log1[-2000:]
    resumed = int(m.group(1))
    # a checkpoint no older than K episodes; the fault's episode is the launcher's count of metrics rows, which an
    # agent can be one episode ahead of: it writes the checkpoint of episode e when it ends e, before the env server
    # has the last ready report of e and writes its row
    assert killed_at - every <= resumed <= killed_at + 1
    at_checkpoint = next(r for r in agent1 if int(r["episode"]) == resumed - 1)
    assert float(m.group(2)) == pytest.approx(float(at_checkpoint["lambda"]), abs=1e-4)
    assert float(m.group(3)) == pytest.approx(float(at_checkpoint["alpha"]), abs=1e-4)
    # counters continue from the checkpoint: one more episode and one more gradient step per episode played
    assert int(after[0]["episodes"]) == int(at_checkpoint["episodes"]) + 1
    assert int(after[0]["gradient_steps"]) == int(at_checkpoint["gradient_steps"]) + 1
    # and so does the replay buffer, whole (not the 3 latest episodes a finished run's checkpoint keeps): the
    # restarted agent's first episode adds its steps to the buffer it had at the checkpoint
    steps = {int(r["episode"]): int(r["steps"]) for r in rows(out / "metrics.csv")}
    assert int(after[0]["buffer"]) == int(at_checkpoint["buffer"]) + steps[int(after[0]["episode"])]
    assert int(at_checkpoint["buffer"]) > 3 * 25
    print(f"agent 1 killed at episode {killed_at}, resumed from the checkpoint of episode {resumed}, "
          f"played again from episode {after[0]['episode']}")
    # a dead agent is noticed through liveliness: the env server stops waiting for its actions, and its round
    # neighbours stop waiting for its parameters (a restarted agent says "not in round k" for the rounds it
    # skipped) - neither an action timeout (2 s) nor a round timeout (1 s) is spent on it
    by_episode = {int(r["episode"]): r for r in rows(out / "metrics.csv")}
    assert float(by_episode[killed_at]["episode_s"]) < 1.5, by_episode[killed_at]
    for i in (0, 2):
        mine = {int(r["episode"]): r for r in rows(out / f"agent_{i}.csv")}
        for e in range(killed_at, int(after[0]["episode"]) + 1):
            if "1" in mine[e]["neighbours"].split(";"):
                assert float(mine[e]["round_s"]) < 0.9, (i, e, mine[e]["round_s"])

    metrics = rows(out / "metrics.csv")
    assert [int(r["episode"]) for r in metrics] == list(range(episodes))
    assert [int(r["episode"]) for r in rows(out / "agent_0.csv")] == list(range(episodes))   # never disturbed
    resumed2 = [int(r["episode"]) for r in rows(out / "agent_2.csv") if int(r["episode"]) > pause_at]
    assert resumed2 and resumed2[-1] == episodes - 1, "the paused agent did not come back"
    # nobody waited past its timeouts: a round is bounded by topology + round + verdict grace, an episode by the
    # lease (a paused agent is only noticed after one lease) plus a round
    round_bound = 1.0 + 1.0 + 0.3 + 0.5
    for i in (0, 1):
        assert max(float(r["round_s"]) for r in rows(out / f"agent_{i}.csv")) < round_bound
    assert max(float(r["episode_s"]) for r in metrics) < 2.0 + round_bound + 2.0
    # the pause came at its episode (the launcher's supervision is never held up, e.g. by the TensorBoard mirror)
    stopped = int(next(f["episode"] for f in faults if f["action"] == "SIGSTOP"))
    continued = int(next(f["episode"] for f in faults if f["action"] == "SIGCONT"))
    assert pause_at <= stopped <= pause_at + 10, faults
    # the others did not wait for the paused agent: they played episodes without it while it was stopped
    played2 = {int(r["episode"]) for r in rows(out / "agent_2.csv")}
    missed = [e for e in range(stopped, continued + 1) if e not in played2]
    ready = [int(by_episode[e]["agents_ready"]) for e in missed]
    # the first and last missed episodes may count it at their barrier (it stopped or came back during them)
    assert len(missed) >= 2 and 2 in ready and set(ready[1:-1]) <= {2}, (missed, ready)
    assert int(metrics[-1]["agents_ready"]) == 3
    print(f"agent 2 paused at episode {stopped} for 3 s (continued at {continued}), missed episodes {missed}, "
          f"played again from episode {resumed2[0]}")


def test_env_server_and_topology_restarts_are_survived(tmp_path):
    out = tmp_path / "run"
    rc = run(out, "--agents", "3", "--episodes", "50", *QUICK_TIMEOUTS, "--fault", "kill_topology:at=10,restart_after=0.5",
             "--fault", "kill_env:at=25,restart_after=0.5", *FAST)
    assert rc == 0, launcher_log(out)
    metrics = rows(out / "metrics.csv")
    logged = [int(r["episode"]) for r in metrics]
    # the episode the env server died in is lost, every other one is logged once, in order
    assert logged == sorted(set(logged)) and len(logged) >= 49 and logged[-1] == 49
    assert int(metrics[-1]["agents_ready"]) == 3
    for i in range(3):
        agent_rows = rows(out / f"agent_{i}.csv")
        assert int(agent_rows[-1]["episode"]) == 49
        # agents never acted on a stale episode: every episode they played is one the env server logged or lost
        assert set(int(r["episode"]) for r in agent_rows) <= set(range(50))
    assert "continuing at episode" in (out / "logs" / "env_server.log").read_text()
