"""Thousands of mutated messages on every key of a running swarm (issue 5, check 6).

The test process is a hostile Zenoh peer. From a valid message of each kind it makes mutants (bit flips,
overwritten, inserted and deleted bytes, truncations, and msgpack-level edits of the envelope and body: fields
dropped, retyped, renamed, nested, oversized) and keeps those that the protocol's own decoder rejects, with the
reason it gives (a mutant that still decodes is not sent: it would be a valid forgery, which is the access
control's business, tests/integration/test_security.py). Every mutant goes to the key its kind travels on:
each agent's steps, pushed parameters, verdicts, control messages, actions and ready reports as puts; topology
queries as gets. Then:

* no process crashes and the run finishes every episode with every agent;
* no process logged a Python exception (the decoder raised nothing but its own error);
* every receiver counted exactly the rejections predicted for what it received, reason by reason.
"""
from __future__ import annotations

import string
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

from swarm_helpers import (FAST, config, finish, hostile_peer, launcher_log, rows, survived_and_counted, swarm,
                           wait_for_file, wait_peers, wait_rows)
from swarm_proto import keys
from swarm_proto.messages import (Action, Control, Params, ProtocolError, Ready, Reject, Step, Verdict, check_index,
                                  decode, encode)

pytestmark = pytest.mark.timeout(420)
N, OBS_DIM, ACT_DIM = 3, 15, 2
EPISODES = 400
PER_KIND = 600
DECODE_REASONS = [r.value for r in Reject if r not in (Reject.STALE, Reject.DUPLICATE, Reject.TIMEOUT,
                                                        Reject.NOT_NEIGHBOUR)]


# --- mutants ---------------------------------------------------------------------------------------------------
def _random_value(rng: np.random.Generator):
    choices = [None, True, -1, 2**63 + 5, -(2**70), 1e308, float("nan"), "", "x" * int(rng.integers(1, 300)),
               b"\x00\x01", [], [1, "a"], {}, {"k": [None]}, {1: 2}, msgpack.ExtType(1, b"\x00" * 7),
               msgpack.ExtType(99, b"zz"), list(range(int(rng.integers(0, 50))))]
    return choices[int(rng.integers(len(choices)))]


def _structural(payload: bytes, rng: np.random.Generator) -> bytes:
    env = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    target = env if rng.random() < 0.4 or not isinstance(env.get("body"), dict) else env["body"]
    names = list(target)
    op = int(rng.integers(4))
    if op == 0 and names:
        del target[names[int(rng.integers(len(names)))]]
    elif op == 1 and names:
        target[names[int(rng.integers(len(names)))]] = _random_value(rng)
    elif op == 2:
        target["".join(rng.choice(list(string.ascii_lowercase), 4))] = _random_value(rng)
    else:
        env = [env] if rng.random() < 0.5 else {"body": env}
    return msgpack.packb(env, use_bin_type=True)


def mutate(payload: bytes, rng: np.random.Generator) -> bytes:
    if rng.random() < 0.35:
        try:
            return _structural(payload, rng)
        except Exception:  # noqa: BLE001 - an earlier byte mutation may leave nothing to edit
            pass
    data = bytearray(payload)
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(5))
        pos = int(rng.integers(max(1, len(data))))
        if op == 0 and data:
            data[pos % len(data)] ^= 1 << int(rng.integers(8))
        elif op == 1 and data:
            data[pos % len(data)] = int(rng.integers(256))
        elif op == 2:
            data[pos:pos] = rng.integers(0, 256, int(rng.integers(1, 9))).astype(np.uint8).tobytes()
        elif op == 3 and data:
            del data[pos:pos + int(rng.integers(1, 9))]
        else:
            data = data[:pos]
    return bytes(data)


def rejected_mutants(base: bytes, expect: type, rid: str, src, count: int, rng: np.random.Generator):
    """``count`` mutants of ``base`` that ``decode`` rejects, with its reasons. Any other exception fails here."""
    out = []
    tries = 0
    while len(out) < count:
        tries += 1
        assert tries < 50 * count, "the mutator keeps making valid messages"
        payload = mutate(base, rng)
        try:
            decode(payload, expect, rid, src)
        except ProtocolError as err:
            out.append((payload, err.reason.value))
    return out


def bad_topology_keys(rid: str, rng: np.random.Generator, count: int):
    """Topology query keys the service cannot use: a round or agent chunk that is no integer, or agent >= N."""
    alphabet = list(string.ascii_lowercase + string.digits)
    out = []
    while len(out) < count:
        chunks = ["".join(rng.choice(alphabet, int(rng.integers(1, 6)))) for _ in range(2)]
        if rng.random() < 0.3:
            chunks[1] = str(int(rng.integers(N, 10**6)))
        key = f"{keys.topology_all(rid).rsplit('/round/', 1)[0]}/round/{chunks[0]}/agent/{chunks[1]}"
        try:
            _, agent = keys.parse_topology_key(rid, key)
            check_index(agent, N, "agent")
        except (ValueError, ProtocolError):
            out.append(key)
    return out


# --- the test --------------------------------------------------------------------------------------------------
def test_thousands_of_mutants_on_every_key_are_each_counted_and_the_run_goes_on(tmp_path):
    rng = np.random.default_rng(2026)
    out = tmp_path / "run"
    expected = {name: dict.fromkeys(DECODE_REASONS, 0) for name in ("agent_0", "agent_1", "agent_2", "env",
                                                                      "topology")}
    sent = {}
    done = threading.Semaphore(0)

    def count(receivers, reason):
        for r in receivers:
            expected[r][reason] += 1

    with swarm(out, "--agents", str(N), "--episodes", str(EPISODES), *FAST) as proc:
        wait_for_file(out / "config.json", 60, proc)
        cfg = config(out)
        rid = cfg["run"]["run_id"]
        digest = np.zeros(cfg["learner"]["digest_size"], np.float32)
        wait_rows(out / "metrics.csv", 3, proc)
        agents = [f"agent_{i}" for i in range(N)]
        obs = np.zeros((N, OBS_DIM), np.float32)
        puts = [  # (kind, key, base message, sender, receivers)
            *[(f"step_{i}", keys.agent_step(rid, i), Step(0, 0, obs, None, 0.0, 0.0, False, False), "env",
               [f"agent_{i}"]) for i in range(N)],
            ("control", keys.agent_control(rid, "*"), Control("stop", 0), "env", agents),
            ("topology_control", keys.topology_control(rid), Control("stop", 0), "env", ["topology"]),
            ("verdict", keys.agent_verdict(rid, 0, 1), Verdict(0, True), 1, ["agent_0"]),
            ("params", keys.agent_params(rid, 2, 1), Params(0, {"actor": np.zeros(8, np.float32)}), 1, ["agent_2"]),
            *[(f"action_{j}", keys.env_action(rid, j), Action(0, 0, np.zeros(ACT_DIM, np.float32)), j, ["env"])
              for j in range(N)],
            *[(f"ready_{j}", keys.env_ready(rid, j), Ready(episode=0, stats={}, digest=digest), j, ["env"])
              for j in range(N)],
        ]
        with hostile_peer(cfg) as session:
            wait_peers(session, rid, N, proc)
            for kind, key, msg, src, receivers in puts:
                per = PER_KIND // N if kind[-2:-1] == "_" else PER_KIND
                mutants = rejected_mutants(encode(msg, rid, src), type(msg), rid, src, per, rng)
                for payload, reason in mutants:
                    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                    count(receivers, reason)
                sent[kind] = len(mutants)
            gets = []
            for key in bad_topology_keys(rid, rng, PER_KIND):
                gets.append((key, None, ["topology"], Reject.FIELD.value))
            answers = {"ok": 0, "err": 0}
            lock = threading.Lock()

            def on_reply(reply):
                with lock:
                    answers["ok" if reply.ok is not None else "err"] += 1

            for selector, payload, receivers, reason in gets:
                handler = zenoh.handlers.Callback(on_reply, done.release)
                session.get(selector, handler, payload=payload, timeout=30.0)
                count(receivers, reason)
            sent["gets"] = len(gets)
            deadline = time.monotonic() + 60
            for _ in gets:   # every query has ended (answered with an error, or timed out)
                assert done.acquire(timeout=max(0.0, deadline - time.monotonic())), "a query never ended"
            progress = len(rows(out / "metrics.csv"))
            assert progress < EPISODES - 5, f"the run ended ({progress} episodes) before the fuzz was delivered"
            rc = finish(proc)
    assert rc == 0, launcher_log(out)
    total = sum(sent.values())
    assert total == 8 * PER_KIND, sent          # 8 kinds of message, 600 mutants each
    assert answers["ok"] == 0, "a mutant got an ok answer"
    assert answers["err"] == sent["gets"], answers

    counted = survived_and_counted(out, N, EPISODES)
    assert "topology" in counted
    for receiver, reasons in expected.items():
        got = {reason: int(counted[receiver][f"rejected_{reason}"]) for reason in DECODE_REASONS}
        assert got == reasons, receiver
    assert sum(expected["agent_0"].values()) > 1000 and len([r for r, n in expected["agent_0"].items() if n]) >= 5
