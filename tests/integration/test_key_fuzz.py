"""Garbage keys under every inbox of a running swarm (issue 20): wrong, missing, extra, non-canonical and huge chunks.

The test process is a hostile Zenoh peer. Under each agent's inbox (``agent/<i>/...``) and the env server's
(``env/...``) it puts a few hundred well-formed payloads on keys that no message travels on, or whose sender chunk
is not a canonical index below N; and it queries the env server's spec with garbage after the key. Each put must
be one counted rejection at the process that received it (a key reason: ``sender``, ``msg_type`` or ``field``),
nothing may raise out of a pump, and the run must finish every episode (the topology service's query keys are
fuzzed in test_swarm_fuzz.py).
"""
from __future__ import annotations

import numpy as np
import pytest
import zenoh

from swarm_helpers import (FAST, config, finish, hostile_peer, launcher_log, rows, survived_and_counted, swarm,
                           wait_for_file, wait_peers, wait_rows)
from swarm_proto import keys
from swarm_proto.messages import Action, Control, Params, Ready, Reject, Step, Verdict, encode

pytestmark = pytest.mark.timeout(300)
N, EPISODES = 3, 60
KEY_REASONS = {Reject.SENDER.value, Reject.MSG_TYPE.value, Reject.FIELD.value}

AGENT_TAILS = ["step/x", "stepx", "Step", "step/step", "params", "params/01", "params/-1", "params/abc", "params/1/2",
               "params/" + "1" * 12, "params/7", "verdict", "verdict/007", "verdict/x/y", "verdict/5", "control/x",
               "controlx", "x", "x" * 3000, "step/" + "9" * 30, "ready", "action/1", "params/ 1", "verdict/１"]
ENV_TAILS = ["action", "action/01", "action/-1", "action/x", "action/1/2", "action/3", "action/" + "2" * 40,
             "actions/1", "ready", "ready/00", "ready/3", "ready/1/x", "ready/" + "y" * 3000, "spec/x", "other",
             "step/1", "action/１"]


def _payload(tail: str, rid: str, rng: np.random.Generator) -> bytes:
    """A well-formed message of the kind the tail names (so only the key can be wrong)."""
    src = int(rng.integers(0, N))
    if tail.startswith("step"):
        return encode(Step(0, 0, np.zeros((N, 15), np.float32), None, 0.0, 0.0, False, False), rid, "env")
    if tail.startswith("params"):
        return encode(Params(0, {"actor": np.zeros(4, np.float32)}), rid, src)
    if tail.startswith("verdict"):
        return encode(Verdict(0, True), rid, src)
    if tail.startswith("control"):
        return encode(Control("stop", 0), rid, "env")
    if tail.startswith("action"):
        return encode(Action(0, 0, np.zeros(2, np.float32)), rid, src)
    if tail.startswith("ready"):
        return encode(Ready(0, {}, np.zeros(4, np.float32)), rid, src)
    return bytes(rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8))


def test_garbage_keys_under_every_inbox_are_each_counted_and_the_run_goes_on(tmp_path):
    rng = np.random.default_rng(20)
    out = tmp_path / "run"
    sent = {f"agent_{i}": 0 for i in range(N)} | {"env": 0}
    with swarm(out, "--agents", str(N), "--episodes", str(EPISODES), *FAST) as proc:
        wait_for_file(out / "config.json", 60, proc)
        rid = config(out)["run"]["run_id"]
        wait_rows(out / "metrics.csv", 3, proc)
        base = keys.agent_step(rid, 0).rsplit("/agent/", 1)[0]
        with hostile_peer(config(out)) as session:
            wait_peers(session, rid, N, proc)
            for _ in range(4):   # every tail, four times over, with fresh payloads
                for i in range(N):
                    for tail in AGENT_TAILS:
                        session.put(f"{base}/agent/{i}/{tail}", _payload(tail, rid, rng),
                                    congestion_control=zenoh.CongestionControl.BLOCK)
                        sent[f"agent_{i}"] += 1
                for tail in ENV_TAILS:
                    session.put(f"{base}/env/{tail}", _payload(tail, rid, rng),
                                congestion_control=zenoh.CongestionControl.BLOCK)
                    sent["env"] += 1
            # the spec queryable answers its own key only: garbage after it reaches nobody, and nothing breaks
            for tail in ("x", "01/x", "z" * 2000):
                replies = list(session.get(f"{keys.env_spec(rid)}/{tail}", timeout=2.0))
                assert all(r.ok is None for r in replies), tail
            progress = len(rows(out / "metrics.csv"))
            assert progress < EPISODES - 5, f"the run ended ({progress} episodes) before the garbage was delivered"
            rc = finish(proc)
    assert rc == 0, launcher_log(out)
    assert sum(sent.values()) == 4 * (N * len(AGENT_TAILS) + len(ENV_TAILS)) > 300

    counted = survived_and_counted(out, N, EPISODES)
    for receiver, n_sent in sent.items():
        # (a timeout is a message that did not come, not one that was refused: a loaded machine may count some)
        got = {r.value: int(counted[receiver][f"rejected_{r.value}"]) for r in Reject if r is not Reject.TIMEOUT}
        assert sum(got.values()) == n_sent, (receiver, got)
        assert {r for r, n in got.items() if n} <= KEY_REASONS, (receiver, got)
