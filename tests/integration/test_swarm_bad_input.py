"""Malformed messages on every key are rejected with a counted reason, and the run goes on (issue 2, check 5).

The test process is a real, hostile Zenoh peer: it joins a running 3-agent swarm through the env server's
endpoint and sends garbage, wrong shapes, NaN, forged senders, other runs' and old episodes' messages, and
asks for parameters it is not entitled to.
"""
from __future__ import annotations

import json
import threading

import msgpack
import numpy as np
import pytest
import zenoh

from swarm_helpers import (FAST, config, finish, hostile_peer, launcher_log, rows, swarm, wait_for_file, wait_peers,
                           wait_rows)
from swarm_proto import keys
from swarm_proto.messages import Action, Reward, Step, encode
from topology.graph import sample_graph

pytestmark = pytest.mark.timeout(300)
EPISODES = 60


def _envelope(body: dict, run_id: str, src, msg_type="step", version=1) -> bytes:
    return msgpack.packb({"v": version, "type": msg_type, "run": run_id, "src": src, "body": body})


def test_malformed_messages_are_counted_and_the_run_goes_on(tmp_path):
    out = tmp_path / "run"
    replies: list = []
    lock = threading.Lock()

    def on_reply(tag):
        def cb(reply):
            with lock:
                replies.append((tag, reply.ok is not None, bytes(reply.err.payload.to_bytes()) if reply.err else b""))
        return cb

    with swarm(out, "--agents", "3", "--episodes", str(EPISODES), *FAST) as proc:
        wait_for_file(out / "config.json", 60, proc)
        cfg = config(out)
        rid, seed = cfg["run"]["run_id"], cfg["run"]["seed"]
        done_rounds = wait_rows(out / "metrics.csv", 2, proc)

        with hostile_peer(cfg) as session:
            wait_peers(session, rid, 3, proc)
            step_key = keys.env_step(rid)
            good_obs = np.zeros((3, 15), np.float32)
            nan_obs = good_obs.copy()
            nan_obs[1, 2] = np.nan
            bad_steps = [
                b"\x00 definitely not msgpack",                                              # decode
                _envelope({}, rid, "env", version=99),                                        # schema_version
                encode(Step(10**6, 0, good_obs, None, False, False), "another-run", "env"),   # run_id
                encode(Step(10**6, 0, np.zeros((3, 7), np.float32), None, False, False), rid, "env"),  # shape
                encode(Step(10**6, 0, nan_obs, None, False, False), rid, "env"),              # non_finite
                encode(Step(10**6, 0, good_obs, None, False, False), rid, "topology"),        # sender
                encode(Step(0, 3, good_obs, None, False, False), rid, "env"),                 # stale
            ]
            for payload in bad_steps:
                session.put(step_key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            reward_key = keys.agent_reward(rid, 0)
            session.put(reward_key, encode(Reward(10**6, 0, float("nan"), 0.0), rid, "env"))           # non_finite
            session.put(reward_key, _envelope({"episode": 10**6, "t": 0}, rid, "env", "reward"))       # field
            action_key = keys.agent_action(rid, 1)
            session.put(action_key, b"\xc1\xc1\xc1")                                                     # decode
            session.put(action_key, encode(Action(10**6, 0, np.zeros(5, np.float32)), rid, 1))          # shape
            session.put(action_key, encode(Action(10**6, 0, np.zeros(2, np.float32)), rid, 2))          # sender
            session.put(action_key, encode(Action(0, 0, np.zeros(2, np.float32)), rid, 1))              # stale
            session.get(keys.env_ready(rid, 1), on_reply("ready"), payload=b"garbage", timeout=10.0)    # decode
            session.get(f"{keys.agent_params(rid, 2, 1)}?round=abc", on_reply("badq"), timeout=10.0)    # field
            session.get(keys.params_selector(rid, 2, 0, 1), on_reply("old"), timeout=10.0)             # stale
            # ask agent 0 for future rounds' parameters in the name of a non-neighbour
            probes = 0
            for k in range(done_rounds + 10, EPISODES - 5):
                adj = sample_graph(3, k, seed, "random", 0.4)
                outsiders = [j for j in (1, 2) if not adj[0, j]]
                if outsiders:
                    session.get(keys.params_selector(rid, 0, k, outsiders[0]), on_reply("outsider"), timeout=60.0)
                    probes += 1
            assert probes >= 5
            rc = finish(proc)
    assert rc == 0, launcher_log(out)

    metrics = rows(out / "metrics.csv")
    assert len(metrics) == EPISODES and all(int(r["agents_ready"]) == 3 for r in metrics)
    last = [rows(out / f"agent_{i}.csv")[-1] for i in range(3)]
    for i, r in enumerate(last):
        for reason in ("decode", "schema_version", "run_id", "shape", "sender"):
            assert int(r[f"rejected_{reason}"]) == 1, (i, reason)
        assert int(r["rejected_non_finite"]) == (2 if i == 0 else 1), i
        assert int(r["rejected_stale"]) >= 1, i
    assert int(last[0]["rejected_field"]) == 1
    assert int(last[2]["rejected_field"]) == 1
    assert int(last[2]["rejected_stale"]) >= 1
    assert int(last[0]["rejected_not_neighbour"]) == probes

    env = json.loads((out / "env_server.json").read_text())["rejects"]
    assert env["rejected_decode"] == 2 and env["rejected_shape"] == 1 and env["rejected_sender"] == 1
    assert env["rejected_stale"] >= 1

    with lock:
        got = list(replies)
    assert not [g for g in got if g[1]], "a hostile peer received an ok reply"
    outsider = [g for g in got if g[0] == "outsider"]
    assert len(outsider) == probes and all(b"not a neighbour" in g[2] for g in outsider)
    assert any(g[0] == "old" and b"stale" in g[2] for g in got)
    assert any(g[0] == "badq" for g in got) and any(g[0] == "ready" for g in got)
