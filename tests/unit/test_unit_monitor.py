"""The monitor's aggregation (``monitor.state``, ``monitor.links``) fed by hand: what it serves for what it heard, and
garbage in = a counted rejection, never an exception."""
from __future__ import annotations

import json
import math

import msgpack
import numpy as np
import pytest

from monitor.links import round_links
from monitor.state import MonitorState
from swarm_proto import keys
from swarm_proto.messages import Stats, encode
from swarm_consensus.graph import metropolis_weights, sample_graph

RUN = "mon-1"
SETTINGS = {"run": {"n_agents": 4, "episodes": 10, "seed": 3, "task": "formation"},
            "learner": {"algo": "dpdac-er", "cost_threshold": 2.0},
            "topology": {"graph": "all", "density": 0.4, "link_failure_rate": 0.0}}


def stats(episode, values, *, neighbours=(), arrived=(), received_from=(), sent_to=(), host="h", pid=7):
    return Stats(episode=episode, values=dict(values), neighbours=list(neighbours), arrived=list(arrived),
                 received_from=list(received_from), sent_to=list(sent_to), host=host, pid=pid)


def put_agent(state, i, episode, values, **lists):
    return state.on_sample(keys.monitor(RUN, "agent", i), encode(stats(episode, values, **lists), RUN, i), 1.0)


def put_env(state, episode, values):
    return state.on_sample(keys.monitor(RUN, "env"), encode(stats(episode, values), RUN, "env"), 1.0)


@pytest.fixture
def state():
    s = MonitorState(RUN)
    s.on_settings(SETTINGS)
    return s


def test_env_rows_become_curves_and_rows(state):
    for e in range(3):
        assert put_env(state, e, {"episode": e, "team_return": -10.0 + e, "team_cost": 1.5, "play_s": 0.1,
                                  "missing_actions": 2, "cpu_s": 4.0 + e, "rss_mb": 90.0})
    snap = state.snapshot()
    env = snap["series"]["env"]
    assert env["episode"] == [0.0, 1.0, 2.0]
    assert env["team_return"] == [-10.0, -9.0, -8.0]
    assert env["disagreement"] == [None, None, None]   # absent figures are gaps, not NaN (JSON has no NaN)
    json.dumps(snap, allow_nan=False)
    proc = {p["name"]: p for p in snap["processes"]}["env_server"]
    assert (proc["episode"], proc["missed"], proc["cpu_s"], proc["host"], proc["pid"]) == (2, 6, 6.0, "h", 7)
    rows = state.rows_of("env_server")
    assert [r["episode"] for r in rows] == [0, 1, 2] and rows[1]["team_return"] == -9.0
    assert snap["run"]["threshold"] == 2.0 and snap["run"]["n_agents"] == 4


def test_agent_rows_keep_the_csv_link_columns_and_rejection_reasons(state):
    put_agent(state, 1, 0, {"lambda": 1.5, "alpha": 0.9, "return": -3.0, "rejected_stale": 2, "rejected_decode": 0,
                            "steps_missed": 1, "self_weight": 0.5},
              neighbours=[0, 2], arrived=[0, 2], received_from=[2], sent_to=[0, 2])
    row = state.rows_of("agent_1")[0]
    assert (row["neighbours"], row["arrived"], row["received_from"], row["sent_to"], row["missing"]) == \
        ("0;2", "0;2", "2", "0;2", "0")
    proc = {p["name"]: p for p in state.snapshot()["processes"]}["agent_1"]
    assert proc["rejects"] == {"stale": 2} and proc["rejected"] == 2 and proc["missed"] == 1.0
    assert state.snapshot()["series"]["agent_1"]["lambda"] == [1.5]


def test_every_process_of_the_run_is_listed_once_the_settings_are_known(state):
    names = [p["name"] for p in state.snapshot()["processes"]]
    assert names == ["env_server", "topology", "agent_0", "agent_1", "agent_2", "agent_3"]


def test_liveliness_marks_processes_alive_and_dead_and_logs_departures(state):
    state.on_alive(keys.alive(RUN, "agent", 2), True, 1.0)
    state.on_alive(keys.alive(RUN, "env"), True, 1.0)
    put_env(state, 4, {"team_return": 0.0})
    state.on_alive(keys.alive(RUN, "agent", 2), False, 2.0)
    procs = {p["name"]: p for p in state.snapshot()["processes"]}
    assert procs["agent_2"]["alive"] is False and procs["env_server"]["alive"] is True
    assert procs["agent_0"]["alive"] is None    # never seen
    state.on_alive(keys.alive(RUN, "agent", 2), True, 3.0)
    faults = state.snapshot()["faults"]
    assert [(f["kind"], f["target"], f["episode"]) for f in faults] == [("left", "agent_2", 5), ("rejoined", "agent_2", 5)]


def test_fault_rows_from_faults_csv(state):
    state.on_fault({"time_s": "3.5", "episode": "4", "kind": "kill_agent", "target": "agent_1", "action": "SIGKILL"})
    state.on_fault({"time_s": "x", "episode": "4", "kind": "k", "target": "t", "action": "a"})
    state.on_fault({"episode": "4"})
    assert [(f["episode"], f["kind"], f["source"]) for f in state.snapshot()["faults"]] == [(4, "kill_agent", "faults.csv")]
    assert state.rejects.counts["field"] == 2


def test_updates_send_only_what_is_new(state):
    put_env(state, 0, {"team_return": 1.0})
    first, cursor = state.updates(None)
    assert first["series"]["env"]["team_return"] == [1.0]
    put_env(state, 1, {"team_return": 2.0})
    put_agent(state, 0, 1, {"lambda": 1.0})
    state.on_fault({"time_s": "1", "episode": "1", "kind": "kill_env", "target": "env_server", "action": "SIGKILL"})
    second, cursor = state.updates(cursor)
    assert second["series"]["env"]["team_return"] == [2.0] and second["series"]["env"]["episode"] == [1.0]
    assert second["series"]["agent_0"]["lambda"] == [1.0]
    assert len(second["faults"]) == 1
    third, _ = state.updates(cursor)
    assert third["series"]["env"]["episode"] == [] and third["faults"] == []


GARBAGE = [
    ("not msgpack", keys.monitor(RUN, "env"), b"\xc1\xc1", "decode"),
    ("another run", keys.monitor(RUN, "env"), encode(stats(0, {}), "other", "env"), "run_id"),
    ("wrong sender", keys.monitor(RUN, "agent", 1), encode(stats(0, {}), RUN, 2), "sender"),
    ("agent beyond N", keys.monitor(RUN, "agent", 4), encode(stats(0, {}), RUN, 4), "sender"),
    ("unknown key", f"dpdac/{RUN}/monitor/params/1", encode(stats(0, {}), RUN, 1), "msg_type"),
    ("non-canonical index", f"dpdac/{RUN}/monitor/agent/01", encode(stats(0, {}), RUN, 1), "msg_type"),
    ("episode past the run", keys.monitor(RUN, "env"), encode(stats(11, {}), RUN, "env"), "range"),
    ("negative episode", keys.monitor(RUN, "env"), encode(stats(-1, {}), RUN, "env"), "range"),
    ("bad figure name", keys.monitor(RUN, "env"), encode(stats(0, {"Bad Name": 1.0}), RUN, "env"), "range"),
    ("huge figure", keys.monitor(RUN, "env"), encode(stats(0, {"x": 1e300}), RUN, "env"), "range"),
    ("too many figures", keys.monitor(RUN, "env"), encode(stats(0, {f"x{k}": 1.0 for k in range(300)}), RUN, "env"),
     "range"),
    ("neighbour beyond N", keys.monitor(RUN, "agent", 1), encode(stats(0, {}, neighbours=[9]), RUN, 1), "range"),
    ("negative pid", keys.monitor(RUN, "agent", 1), encode(stats(0, {}, pid=-5), RUN, 1), "range"),
    ("text figure", keys.monitor(RUN, "env"), msgpack.packb({"v": 3, "type": "stats", "run": RUN, "src": "env", "body": {
        "episode": 0, "values": {"x": "text"}, "neighbours": [], "arrived": [], "received_from": [], "sent_to": [],
        "host": "h", "pid": 1}}), "field"),
    ("NaN figure", keys.monitor(RUN, "env"), msgpack.packb({"v": 3, "type": "stats", "run": RUN, "src": "env", "body": {
        "episode": 0, "values": {"x": math.nan}, "neighbours": [], "arrived": [], "received_from": [], "sent_to": [],
        "host": "h", "pid": 1}}), "non_finite"),
    ("another message type", keys.monitor(RUN, "env"), msgpack.packb({"v": 3, "type": "control", "run": RUN,
                                                                       "src": "env", "body": {}}), "msg_type"),
]


@pytest.mark.parametrize("what, key, payload, reason", GARBAGE, ids=[g[0] for g in GARBAGE])
def test_garbage_is_a_counted_rejection(state, what, key, payload, reason):
    assert state.on_sample(key, payload) is False
    assert dict(state.rejects.counts) == {reason: 1}
    snap = state.snapshot()
    assert snap["rejected"] == {reason: 1} and snap["series"] == {}


def test_repeated_and_old_episodes_are_rejected(state):
    assert put_env(state, 3, {"team_return": 1.0})
    assert not put_env(state, 3, {"team_return": 1.0})
    assert not put_env(state, 2, {"team_return": 1.0})
    assert dict(state.rejects.counts) == {"duplicate": 1, "stale": 1}
    assert state.snapshot()["series"]["env"]["episode"] == [3.0]


def test_bad_liveliness_keys_and_settings_are_counted(state):
    state.on_alive(f"dpdac/{RUN}/alive/agent/x", True)
    state.on_alive(keys.alive(RUN, "agent", 7), True)
    state.on_settings("not a map")
    assert dict(state.rejects.counts) == {"msg_type": 1, "sender": 1, "field": 1}
    assert state.n_agents == 4


# --- the round's links --------------------------------------------------------------------------------------
def test_link_status_from_both_ends_reports():
    settings = {"run": {"seed": 0}, "topology": {"graph": "all", "density": 1.0, "link_failure_rate": 0.0}}
    rows = {0: {"arrived": [1, 2, 3], "received_from": [1], "self_weight": 0.5},
            1: {"arrived": [0], "received_from": [0], "self_weight": 0.5},
            2: {"arrived": [], "received_from": [], "self_weight": 1.0},
            3: {"arrived": [], "received_from": [], "self_weight": 1.0}}
    got = round_links(4, 5, rows, settings)
    status = {(l["source"], l["target"]): l["status"] for l in got["links"]}
    assert status == {(0, 1): "mixed", (0, 2): "dropped_by_peer", (0, 3): "dropped_by_peer", (1, 2): "failed",
                      (1, 3): "failed", (2, 3): "failed"}
    assert all(l["weight"] == pytest.approx(0.25) for l in got["links"])   # complete graph of 4: 1/(1+3)
    assert [n["self_weight"] for n in got["nodes"]] == [0.5, 0.5, 1.0, 1.0]
    one_way = round_links(2, 0, {0: {"received_from": [1]}, 1: {}}, {"run": {"seed": 0}, "topology": {"graph": "all"}})
    assert [l["status"] for l in one_way["links"]] == ["one_way"]
    # without settings G_k is what the agents named as neighbours
    named = round_links(3, 0, {0: {"neighbours": [2], "arrived": [2], "received_from": [2]},
                               2: {"neighbours": [0], "arrived": [0], "received_from": [0]}})
    assert [(l["source"], l["target"], l["status"], l["weight"]) for l in named["links"]] == [(0, 2, "mixed", 0.5)]


def test_links_removed_by_injection_are_marked_and_weights_are_the_topology_services():
    n, k, seed = 10, 4, 1
    settings = {"run": {"seed": seed}, "topology": {"graph": "random", "density": 0.4, "link_failure_rate": 0.5}}
    after = sample_graph(n, k, seed, "random", 0.4, 0.5)
    before = sample_graph(n, k, seed, "random", 0.4, 0.0)
    w = metropolis_weights(after)
    got = round_links(n, k, {}, settings)
    injected = {(l["source"], l["target"]) for l in got["links"] if l["status"] == "injected"}
    assert injected == {(i, j) for i in range(n) for j in range(i + 1, n) if before[i, j] and not after[i, j]}
    assert injected   # the seed was chosen so that some links fail
    for l in got["links"]:
        if l["status"] != "injected":
            assert after[l["source"], l["target"]] and l["weight"] == pytest.approx(w[l["source"], l["target"]])
            assert l["status"] == "failed"   # no agent reported: nothing was mixed
    assert len(got["links"]) == int(np.triu(before, 1).sum())


def test_graph_of_the_latest_round_the_env_server_logged(state):
    for i in range(4):
        put_agent(state, i, 0, {"self_weight": 0.25}, neighbours=[j for j in range(4) if j != i],
                  arrived=[j for j in range(4) if j != i], received_from=[j for j in range(4) if j != i])
    put_env(state, 0, {"team_return": 0.0})
    put_agent(state, 0, 1, {"self_weight": 1.0}, neighbours=[1, 2, 3])   # round 1 is still under way
    graph = state.snapshot()["graph"]
    assert graph["round"] == 0 and len(graph["nodes"]) == 4
    assert [l["status"] for l in graph["links"]] == ["mixed"] * 6
