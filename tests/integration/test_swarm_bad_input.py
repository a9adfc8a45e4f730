"""Malformed messages on every key are rejected with a counted reason, and the run goes on (issue 2, check 5).

The test process is a real, hostile Zenoh peer: it joins a running 3-agent swarm through the env server's
endpoint and sends garbage, wrong shapes, NaN, forged senders, other runs' and old episodes' messages, and pushes
parameters in the name of an agent that is not a round-k neighbour.
"""
from __future__ import annotations

import json

import msgpack
import numpy as np
import pytest
import zenoh

from swarm_helpers import (FAST, config, finish, hostile_peer, launcher_log, rows, swarm, wait_for_file, wait_peers,
                           wait_rows)
from swarm_proto import keys
from swarm_proto.messages import SCHEMA_VERSION, Action, Control, Params, Ready, Step, encode
from swarm_consensus.graph import sample_graph

pytestmark = pytest.mark.timeout(300)
EPISODES = 60


def _envelope(body: dict, run_id: str, src, msg_type="step", version=SCHEMA_VERSION) -> bytes:
    return msgpack.packb({"v": version, "type": msg_type, "run": run_id, "src": src, "body": body})


def test_malformed_messages_are_counted_and_the_run_goes_on(tmp_path):
    out = tmp_path / "run"
    with swarm(out, "--agents", "3", "--episodes", str(EPISODES), *FAST) as proc:
        wait_for_file(out / "config.json", 60, proc)
        cfg = config(out)
        rid, seed = cfg["run"]["run_id"], cfg["run"]["seed"]
        done_rounds = wait_rows(out / "metrics.csv", 2, proc)

        with hostile_peer(cfg) as session:
            wait_peers(session, rid, 3, proc)
            good_obs = np.zeros((3, 15), np.float32)
            nan_obs = good_obs.copy()
            nan_obs[1, 2] = np.nan

            def step(episode, t, obs, run=rid, src="env", reward=0.0):
                return encode(Step(episode, t, obs, None, reward, 0.0, False, False), run, src)
            bad_steps = [
                b"\x00 definitely not msgpack",                               # decode
                _envelope({}, rid, "env", version=99),                         # schema_version
                step(10**6, 0, good_obs, run="another-run"),                   # run_id
                step(10**6, 0, np.zeros((3, 7), np.float32)),                  # shape
                step(10**6, 0, nan_obs),                                       # non_finite
                step(10**6, 0, good_obs, src="topology"),                      # sender
                step(0, 3, good_obs),                                          # stale
            ]
            for i in range(3):   # each agent's own step key
                for payload in bad_steps:
                    session.put(keys.agent_step(rid, i), payload, congestion_control=zenoh.CongestionControl.BLOCK)
            # Steps from the future: past the run's end, or inside an episode that has not begun (issue 20: one such
            # Step used to make every agent abandon every later episode); each a counted rejection, never stored
            ahead = int(wait_rows(out / "metrics.csv", done_rounds + 1, proc)) + 12
            for i in range(3):
                for payload in (step(10**6, 3, good_obs), step(EPISODES + 5, 0, good_obs), step(ahead, 5, good_obs)):
                    session.put(keys.agent_step(rid, i), payload, congestion_control=zenoh.CongestionControl.BLOCK)
            session.put(keys.agent_control(rid, 1), encode(Control("explode", 0), rid, "env"))          # field
            ready_key = keys.env_ready(rid, 2)
            digest = np.zeros(cfg["learner"]["digest_size"], np.float32)
            session.put(ready_key, encode(Ready(-5, {}, digest), rid, 2))                                # range
            session.put(ready_key, encode(Ready(2**64 - 1, {}, digest), rid, 2))                         # range
            session.put(ready_key, encode(Ready(3, {f"junk{k}": 1.0 for k in range(2000)}, digest), rid, 2))  # range
            session.put(ready_key, encode(Ready(3, {}, np.zeros(4)), rid, 2))                            # dtype
            session.put(keys.agent_step(rid, 0), step(10**6, 0, good_obs, reward=float("nan")))    # non_finite
            session.put(keys.agent_step(rid, 0), _envelope({"episode": 10**6, "t": 0}, rid, "env"))  # field
            action_key = keys.env_action(rid, 1)
            session.put(action_key, b"\xc1\xc1\xc1")                                                     # decode
            session.put(action_key, encode(Action(10**6, 0, np.zeros(5, np.float32)), rid, 1))          # shape
            session.put(action_key, encode(Action(10**6, 0, np.zeros(2, np.float32)), rid, 2))          # sender
            session.put(action_key, encode(Action(0, 0, np.zeros(2, np.float32)), rid, 1))              # stale
            session.put(keys.env_ready(rid, 1), b"garbage")                                              # decode
            push_key = keys.agent_params(rid, 2, 1)
            session.put(push_key, _envelope({"tensors": {}}, rid, 1, "params"))                          # field
            session.put(push_key, encode(Params(0, {"actor": np.zeros(4, np.float32)}), rid, 1))        # stale
            # push future rounds' parameters to agent 0 in the name of a non-neighbour (at most 3 per name, so
            # that they fit in what agent 0 keeps for rounds not begun yet)
            # (from rounds well past the one the swarm is in now, read again here: the puts above take time, and
            # a probe for a round already begun is counted as stale instead)
            probes = 0
            per_name = {1: 0, 2: 0}
            for k in range(wait_rows(out / "metrics.csv", 1, proc) + 10, EPISODES - 5):
                adj = sample_graph(3, k, seed, "random", 0.4)
                outsiders = [j for j in (1, 2) if not adj[0, j] and per_name[j] < 3]
                if outsiders:
                    j = outsiders[0]
                    session.put(keys.agent_params(rid, 0, j), encode(Params(k, {"actor": np.zeros(4, np.float32)}),
                                                                     rid, j))
                    per_name[j] += 1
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
    assert int(last[1]["rejected_field"]) == 1        # the unknown control command
    for i in range(3):   # the forged future Steps cost nothing: every agent played every episode whole
        assert int(last[i]["rejected_future"]) == 3, i
        agent_rows = rows(out / f"agent_{i}.csv")
        assert len(agent_rows) == EPISODES and all(r["complete"] == "1" for r in agent_rows), i
        assert int(agent_rows[-1]["steps_missed"]) == 0, i

    env = json.loads((out / "env_server.json").read_text())["rejects"]
    assert env["rejected_decode"] == 2 and env["rejected_shape"] == 1 and env["rejected_sender"] == 1
    assert env["rejected_stale"] >= 1
    assert env["rejected_range"] == 3 and env["rejected_dtype"] == 1
