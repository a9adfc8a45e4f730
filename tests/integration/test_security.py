"""TLS, mutual TLS and a deny-by-default access control list keep intruders out of a running swarm (issue 5, check 7;
issue 20: the secure mode a newcomer turns on with one flag).

``run_swarm --secure`` is started the way a newcomer would: from a folder outside the checkout, with a relative
``--out`` and no other security flag. It makes a fresh CA and one certificate per process (CN ``<name>@<run id>``)
in ``<out>/certs``, switches every endpoint to ``tls/``, and writes the absolute paths into config.json. While
the 3-agent run trains, the test process attacks it as real Zenoh peers:

* outsiders without a valid certificate (plain tcp; TLS without a client certificate; a self-signed certificate
  with agent 1's CN; agent 1's certificate of an earlier run of the same id, from that run's CA) connect to every
  port the swarm listens on, put garbage and forged actions on ``env/action/1``, push forged parameters to
  ``agent/0/params/1``, declare a liveliness token, subscribe to agents' steps, and query ``env/spec``: no link is
  ever set up, nothing arrives anywhere, and the listening processes count the failed handshakes;
* an insider holding agent 1's real certificate and key forges, in other processes' names, every message of
  issue 20's list: Control("stop") to every agent and to agent 0, a Step with done=True for agent 0, an Action as
  agent 2, a Verdict(got=False) and Parameters as agent 2 on agent 0's link, a Ready as agent 2; it declares a
  liveliness token for an agent that is not in the run and subscribes to agents 0's and 2's steps (which carry
  their rewards). The ACLs drop all of it, and each receiver's ``acl_denied`` count (``refused.json``) is at
  least what was sent to it; what agent 1 may do (subscribe to its own steps, put on ``env/action/1``) goes
  through, which shows that the link and the attack were real.

The env server's counters must then show exactly the honest traffic (3 agents x 25 steps x episodes actions)
plus the insider's allowed control puts (garbage on env/action/1, each counted as a 'decode' reject), every
agent's reject counters must be zero, and the run must play every episode and exit 0.

The same attack is made on a run in user/password mode (``make_certs --auth usrpwd``: the env server is a Zenoh
router that checks passwords and enforces the whole ACL by user name; the other processes are its clients).

The certificates themselves (make_certs) and the certificates that cannot work: test_security_certs.py.
"""
from __future__ import annotations

import json
import socket
import ssl
import stat
import time
from pathlib import Path

import numpy as np
import pytest

from security.certs import N_AGENTS, RID, run_make_certs
from security.intruders import Intruder, listening_ports, peer_config, tls_client, wait_until
from swarm_helpers import (FAST, ROOT, config, finish, id_list, launcher_log, rows, run, swarm, wait_for_file,
                           wait_rows)
from monitor_helpers import env_points, wait_state
from launch.make_certs import common_name, make_self_signed, process_names, write_run_certs
from launch.run_swarm import free_port
from swarm_proto import keys
from swarm_proto.messages import Action, Control, Params, Ready, Step, Verdict, encode

pytestmark = pytest.mark.timeout(300)
STEPS = 25          # the default episode length
EPISODES = 400      # 0.02-0.4 s each on loopback: the attack took episodes 2..66 on a quiet machine, 2..26 loaded,
                    # and ran past episode 200 on a fast one (2026-12-24)
CONTROL_PUTS = 3    # garbage the insider may legitimately put on agent/1/action (counted as 'decode' rejects)
ROUNDS = 5          # how many times the insider sends each forgery
BIG_BYTES = 70_000_000   # a put above swarm_proto's 64 MiB cap


def _attack(out: Path, rid: str, outsiders: dict, insider, big: int = 0, rounds: int = ROUNDS) -> tuple[dict, dict]:
    """Open every intruder (``outsiders``: name -> zenoh.Config; ``insider``: a Config holding agent 1's
    credentials) against the running swarm, attack ``rounds`` times, close them all. ``big``: how many 70 MB puts
    the insider adds to each of two keys. Returns (peers seen by each outsider, counts of what every intruder received)."""
    intruders: dict[str, Intruder] = {}
    try:
        for name, conf in outsiders.items():
            intruders[name] = Intruder(name, conf)
        intruders["insider_agent_1"] = ins = Intruder("insider_agent_1", insider)
        outs = [intruders[n] for n in outsiders]
        for who in outs:
            who.subscribe(keys.agent_step(rid, 0))
            who.subscribe(keys.agent_step(rid, 1))
            who.token(keys.alive(rid, "agent", 1))
        for i in range(N_AGENTS):
            ins.subscribe(keys.agent_step(rid, i))
        # a token for an agent that is not in the run: delivered, it would make the env server wait for "agent 7"
        # at every barrier (a forged token for agent 2, alive anyway, would merge with the real one unnoticed)
        ins.token(keys.alive(rid, "agent", 7))

        # the insider's link is up and live: it gets agent 1's steps (agent 1 may subscribe to them)
        wait_until(lambda: ins.peers() >= 1 and ins.counts()["samples"].get(keys.agent_step(rid, 1), 0) > 0, 30,
                   "the insider to receive a step")
        now = len(rows(out / "metrics.csv"))
        forged_as_2 = encode(Action(episode=now + 20, t=0, action=np.zeros(2, np.float32)), rid, 2)
        forged_as_1 = encode(Action(episode=now + 20, t=0, action=np.zeros(2, np.float32)), rid, 1)
        forged_params = {j: encode(Params(round=now + 5, tensors={"actor": np.zeros(4, np.float32)}), rid, j)
                         for j in (1, 2)}
        # issue 20's list, each in the name of a process agent 1 is not: key -> payload
        forgeries = {
            keys.agent_control(rid, "*"): encode(Control(command="stop", episode=now + 1), rid, "env"),
            keys.agent_control(rid, 0): encode(Control(command="stop", episode=now + 1), rid, "env"),
            keys.agent_step(rid, 0): encode(Step(episode=now + 1, t=3, obs=np.zeros((N_AGENTS, 4), np.float32),
                                                 joint_action=None, reward=0.0, cost=0.0, done=True, terminated=True),
                                            rid, "env"),
            keys.env_action(rid, 2): forged_as_2,
            keys.agent_verdict(rid, 0, 2): encode(Verdict(round=now + 1, got=False), rid, 2),
            keys.env_ready(rid, 2): encode(Ready(episode=now + 1, stats={}, digest=np.zeros(8, np.float32)), rid, 2),
            keys.agent_params(rid, 0, 2): forged_params[2],
        }
        # every forged key has a subscriber the insider knows of, so each put is really sent over a link (not
        # dropped locally for want of a route): only the receiving side's ACL can stop it
        for key in forgeries:
            assert ins.matching(key), key
        for _ in range(rounds):
            for who in outs:
                who.put(keys.env_action(rid, 1), b"\x00 garbage from an outsider")
                who.put(keys.env_action(rid, 1), forged_as_1)
                # arriving, these would be counted by agent 0 (a round ahead, then 'not a neighbour' or a bad shape)
                who.put(keys.agent_params(rid, 0, 1), forged_params[1])
                who.put(keys.agent_params(rid, 0, 1), b"\x00 garbage parameters")
                who.query(keys.env_spec(rid))
            for key, payload in forgeries.items():
                ins.put(key, payload)
            ins.put(keys.env_action(rid, 2), b"\x00 garbage as agent 2")
            time.sleep(0.3)
        for _ in range(CONTROL_PUTS):
            ins.put(keys.env_action(rid, 1), b"\x00 garbage agent 1 may send")
        for _ in range(big):
            ins.put(keys.env_action(rid, 1), bytes(BIG_BYTES))        # arrives: above the cap, 'too_large'
            ins.put(keys.agent_params(rid, 0, 2), bytes(BIG_BYTES))   # in agent 2's name: the ACL drops it
        # agent 1's steps reach the insider (positive control); anything forged gets time to land
        wait_until(lambda: ins.counts()["samples"].get(keys.agent_step(rid, 1), 0) > 0, 20,
                   "the insider to receive agent 1's steps")
        time.sleep(1.5)
        return ({who.name: who.peers() for who in outs}, {name: who.counts() for name, who in intruders.items()})
    finally:
        for who in intruders.values():
            who.close()


def _check(out: Path, rid: str, outsider_peers: dict, counts: dict, big: int = 0) -> None:
    # (a) the secure run trained: every episode logged, every agent took part in every round, with parameters
    metrics = rows(out / "metrics.csv")
    assert [int(r["episode"]) for r in metrics] == list(range(EPISODES))
    assert all(int(r["agents_ready"]) == N_AGENTS and int(r["steps"]) == STEPS for r in metrics)
    agent_rows = [rows(out / f"agent_{i}.csv") for i in range(N_AGENTS)]
    for i in range(N_AGENTS):
        mine, last = agent_rows[i], agent_rows[i][-1]
        assert [int(r["episode"]) for r in mine] == list(range(EPISODES)), i
        assert int(last["rounds"]) == EPISODES and int(last["gradient_steps"]) == EPISODES, i
        with_links = [r for r in mine if r["neighbours"]]
        assert with_links and int(last["params_received"]) > 0, i
        for r in with_links:   # loopback, nothing lost: every neighbour's parameters arrived
            assert id_list(r["received_from"]) == id_list(r["neighbours"]), (i, r["episode"])
        # i's parameters went to exactly the neighbours that got them, once each: none to an intruder
        for k, r in enumerate(mine):
            takers = sorted(j for j in range(N_AGENTS) if i in id_list(agent_rows[j][k]["received_from"]))
            assert [int(x) for x in r["sent_to"].split(";") if x] == takers, (i, k)
        # nothing any intruder sent reached an agent (forged parameters or verdicts, garbage ...)
        rejects = {k: int(v) for k, v in last.items() if k.startswith("rejected_")}
        assert rejects and not any(rejects.values()), (i, rejects)

    # (b) + (c): the env server saw exactly the honest traffic plus the insider's allowed control puts
    env = json.loads((out / "env_server.json").read_text())
    assert set(env["received"]) <= {"action", "ready", "spec", "alive"}, env["received"]
    assert env["received"]["action"] == N_AGENTS * STEPS * EPISODES + CONTROL_PUTS + big, env["received"]
    # every agent's token arrived (again, if a loaded link flapped); a forged token for agent 7 would have been
    # rejected as 'sender' (checked below), so none arrived
    assert env["received"]["alive"] >= N_AGENTS, env["received"]
    assert env["missing_actions"] == 0
    expected_rejects = {k: 0 for k in env["rejects"]}
    expected_rejects["rejected_decode"] = CONTROL_PUTS
    expected_rejects["rejected_too_large"] = big
    assert env["rejects"] == expected_rejects, env["rejects"]          # no 'sender', 'stale', 'duplicate' ...

    # (b) outsiders never had a link; they received nothing, and no parameters
    for who, peers in outsider_peers.items():
        assert peers == 0, who
        assert not any(counts[who]["samples"].values()) and not any(counts[who]["ok_replies"].values()), \
            (who, counts[who])
    # (c) the insider got what agent 1 may get, and nothing of agents 0 and 2
    ins = counts["insider_agent_1"]["samples"]
    assert ins.get(keys.agent_step(rid, 1), 0) > 0, ins
    assert ins.get(keys.agent_step(rid, 0), 0) == 0 and ins.get(keys.agent_step(rid, 2), 0) == 0, ins


def _run_attacked(out: Path, flags: list[str], outsiders, insider, on_start=None, cwd: Path | None = None,
                  big: int = 0, rounds: int = ROUNDS):
    """Start the run (from ``cwd`` with ``--out`` relative to it, if given), attack it once 2 episodes are logged,
    let it finish; the intruders' observations."""
    out_arg = out.relative_to(cwd) if cwd is not None else out
    with swarm(out_arg, "--agents", str(N_AGENTS), "--episodes", str(EPISODES), *FAST, *flags, cwd=cwd) as proc:
        wait_for_file(out / "config.json", 60, proc)
        rid = config(out)["run"]["run_id"]
        before = wait_rows(out / "metrics.csv", 2, proc)
        ports = listening_ports(json.loads((out / "pids.json").read_text()).values())
        if on_start is not None:
            on_start(ports)
        outsider_peers, counts = _attack(out, rid, outsiders(ports), insider(ports), big, rounds)
        after = len(rows(out / "metrics.csv"))
        still_running = proc.poll() is None
        rc = finish(proc)
    print(f"\nattack during episodes {before}..{after} of {EPISODES}; intruders: {json.dumps(counts)}")
    assert still_running and after < EPISODES, "the run ended before the attack was over: raise EPISODES"
    assert rc == 0, launcher_log(out)
    return rid, outsider_peers, counts


def test_secure_run_from_any_folder_refuses_and_counts_every_forgery(tmp_path):
    elsewhere = tmp_path / "newcomer"      # a folder outside the checkout; --out relative to it
    elsewhere.mkdir()
    out = elsewhere / "run"
    state: dict = {}

    def on_start(ports):
        cfg = config(out)
        rid = cfg["run"]["run_id"]
        certs = out / "certs"
        # one flag did it all: tls endpoints, a folder of certificates outside the checkout, absolute paths
        assert cfg["security"] == {"mode": "tls", "certs_dir": str(certs), "ca_dir": ""}, cfg["security"]
        assert cfg["net"]["zenoh_config"] == str(certs / "{name}.json5")
        assert cfg["net"]["rendezvous"].startswith("tls/127.0.0.1:") and cfg["run"]["out_dir"] == str(out)
        assert ROOT not in certs.parents
        assert stat.S_IMODE(certs.stat().st_mode) == 0o700
        assert not (certs / "ca.key").exists()      # a fresh CA signs this run's certificates and no others
        for name in process_names(N_AGENTS):
            assert stat.S_IMODE((certs / f"{name}.key").stat().st_mode) == 0o600
        port = int(cfg["net"]["rendezvous"].rsplit(":", 1)[1])
        assert port in ports and len(ports) >= 2 + N_AGENTS, ports
        # the rendezvous speaks TLS with the env server's certificate of this run (verified against the run's CA
        # and the IP SAN) and, once the handshake is done, refuses a client that showed no certificate of its own
        ctx = ssl.create_default_context(cafile=str(certs / "ca.pem"))
        with socket.create_connection(("127.0.0.1", port), timeout=10) as raw:
            with ctx.wrap_socket(raw, server_hostname="127.0.0.1") as tls:
                assert tls.getpeercert()["subject"] == ((("commonName", common_name("env_server", rid)),),)
                with pytest.raises(ssl.SSLError, match="CERTIFICATE_REQUIRED"):
                    tls.recv(1)
        # outsiders' credentials: an earlier run of the same id (its own fresh CA), a self-signed certificate
        earlier, selfsigned = tmp_path / "earlier", tmp_path / "selfsigned"
        write_run_certs(earlier, rid, N_AGENTS, ["127.0.0.1"], days=2)
        selfsigned.mkdir()
        make_self_signed(selfsigned, "agent_1", ["127.0.0.1"])
        state.update(ca=certs / "ca.pem", certs=certs, earlier=earlier, selfsigned=selfsigned)

    def outsiders(ports):
        ca = state["ca"]
        tls = {"tcp": None,
               "tls_no_client_cert": tls_client(ca),
               "tls_self_signed_agent_1": tls_client(ca, state["selfsigned"] / "agent_1.key",
                                                     state["selfsigned"] / "agent_1.pem"),
               "tls_earlier_run_agent_1": tls_client(ca, state["earlier"] / "agent_1.key",
                                                     state["earlier"] / "agent_1.pem")}
        return {name: peer_config([f"{'tcp' if t is None else 'tls'}/127.0.0.1:{p}" for p in ports], t)
                for name, t in tls.items()}

    def insider(ports):
        certs = state["certs"]
        return peer_config([f"tls/127.0.0.1:{p}" for p in ports],
                           tls_client(certs / "ca.pem", certs / "agent_1.key", certs / "agent_1.pem"))

    monitor_port = free_port()

    def on_start_with_monitor(ports):
        on_start(ports)
        # the live monitor is one more process of the secure run, with its own certificate: it hears every
        # process's statistics (and its refusals, if the ACL denied it anything, would break the bounds below)
        base = f"http://127.0.0.1:{monitor_port}"
        def heard_all(st):
            return st["run"]["n_agents"] == N_AGENTS and env_points(st) >= 1 and all(
                st["series"].get(f"agent_{k}", {}).get("episode") for k in range(N_AGENTS))
        wait_state(base, heard_all, None, 60, "every process's rows at the monitor in the secure mode")

    rid, outsider_peers, counts = _run_attacked(out, ["--secure", "--monitor", str(monitor_port)], outsiders, insider,
                                                on_start_with_monitor, cwd=elsewhere)
    _check(out, rid, outsider_peers, counts)

    # refused, and counted where the operator sees it: each receiver's ACL dropped at least what was sent to it
    refused = json.loads((out / "refused.json").read_text())
    print(f"refused: {json.dumps(refused)}")
    assert sorted(refused) == sorted(n for n in process_names(N_AGENTS) if n != "monitor"), refused
    sent_to = {"env_server": 3 * ROUNDS,     # an Action and garbage as agent 2, a Ready as agent 2
               "agent_0": 5 * ROUNDS,        # stop to all, stop to 0, a Step, a Verdict and Parameters as agent 2
               "agent_1": ROUNDS, "agent_2": ROUNDS}     # stop to all
    # only the insider has a link, so no receiver can count more than everything it sent and declared: its puts,
    # 3 subscriptions, a token, and a publisher and a matching interest per forged key (7)
    insider_total = counts["insider_agent_1"]["puts"] + 3 + 1 + 2 * 7
    for name, n in sent_to.items():
        # measured above what was sent: 3 at the env server and agent 0, 1 to 14 at agent 1, which accepts
        # nothing from its twin (its declarations, and puts Zenoh sends to a peer before it knows its interests)
        assert n <= refused[name]["acl_denied"] <= insider_total, (name, refused[name], insider_total)
    assert json.loads((out / "env_server.json").read_text())["refused"] == refused["env_server"]
    # the outsiders' failed handshakes were counted by the processes they knocked at, the rendezvous among them
    assert refused["env_server"]["tls_handshake"] >= 1, refused
    assert sum(r["tls_handshake"] for r in refused.values()) >= 3, refused
    assert "refused: env_server acl_denied" in launcher_log(out)


def test_a_hostile_client_changes_nothing_but_the_refusal_counts(tmp_path):
    """Issue 20's live hostile run: during a secure run, agent 1's stolen certificate sends every forgery of the
    list above 15 times, garbage, and four 70 MB puts, while three clients without a valid certificate knock (about
    350 messages in all). Every episode's team
    return and cost and every agent's λ, α and losses equal, to the last digit, those of a clean run of the same
    seed and certificates; only the rejection and refusal counters differ."""
    certs = run_make_certs(tmp_path / "certs", "--host", "127.0.0.1", "--run-id", RID)
    flags = ["--certs", str(certs), "--run-id", RID, "--seed", "11"]

    def outsiders(ports):
        selfsigned = tmp_path / "selfsigned"
        selfsigned.mkdir(exist_ok=True)
        make_self_signed(selfsigned, "agent_1", ["127.0.0.1"])
        tls = {"tcp": None, "tls_no_client_cert": tls_client(certs / "ca.pem"),
               "tls_self_signed_agent_1": tls_client(certs / "ca.pem", selfsigned / "agent_1.key",
                                                     selfsigned / "agent_1.pem")}
        return {name: peer_config([f"{'tcp' if t is None else 'tls'}/127.0.0.1:{p}" for p in ports], t)
                for name, t in tls.items()}

    def insider(ports):
        return peer_config([f"tls/127.0.0.1:{p}" for p in ports],
                           tls_client(certs / "ca.pem", certs / "agent_1.key", certs / "agent_1.pem"))

    attacked, clean = tmp_path / "attacked", tmp_path / "clean"
    rid, outsider_peers, counts = _run_attacked(attacked, flags, outsiders, insider, big=2, rounds=3 * ROUNDS)
    sent = sum(c["puts"] for c in counts.values())
    assert sent >= 300, counts      # a few hundred messages, four of them 70 MB
    _check(attacked, rid, outsider_peers, counts, big=2)
    assert run(clean, "--agents", str(N_AGENTS), "--episodes", str(EPISODES), *FAST, *flags) == 0, \
        launcher_log(clean)

    same = {"metrics.csv": ("team_return", "team_cost", "lambda_mean", "alpha_mean", "loss_critic_r_mean",
                            "loss_critic_c_mean", "loss_actor_mean", "disagreement")}
    same.update({f"agent_{i}.csv": ("return", "lambda", "alpha", "loss_critic_r", "loss_critic_c", "loss_actor",
                                    "loss_dual", "entropy", "neighbours", "received_from") for i in range(N_AGENTS)})
    for name, columns in same.items():
        a, b = rows(attacked / name), rows(clean / name)
        assert len(a) == len(b) == EPISODES, name
        for ra, rb in zip(a, b):
            assert [ra[c] for c in columns] == [rb[c] for c in columns], (name, ra["episode"])
    # the counters are where they differ: the clean run refused nothing and rejected nothing at the env server
    refused = {run_dir.name: json.loads((run_dir / "refused.json").read_text()) for run_dir in (attacked, clean)}
    assert not any(n for r in refused["clean"].values() for n in r.values()), refused["clean"]
    assert refused["attacked"]["agent_0"]["acl_denied"] >= 2 + 5 * 3 * ROUNDS, refused["attacked"]
    env = {run_dir.name: json.loads((run_dir / "env_server.json").read_text()) for run_dir in (attacked, clean)}
    assert not any(env["clean"]["rejects"].values()), env["clean"]["rejects"]
    assert env["attacked"]["rejects"]["rejected_too_large"] == 2, env["attacked"]["rejects"]


def test_user_password_run_behind_a_router_keeps_outsiders_and_impostors_out(tmp_path):
    creds = run_make_certs(tmp_path / "creds", "--auth", "usrpwd", "--run-id", RID)
    assert stat.S_IMODE((creds / "passwords.txt").stat().st_mode) == 0o600
    stolen = json.loads((creds / "agent_1.json5").read_text())["transport"]["auth"]["usrpwd"]
    port = free_port()
    router = [f"tcp/127.0.0.1:{port}"]

    def on_start(ports):
        assert ports == [port], ports       # only the router listens; its clients do not

    def outsiders(ports):
        return {"tcp_no_password": peer_config(router),
                "tcp_wrong_password_agent_1": peer_config(router, usrpwd={"user": "agent_1", "password": "guess"}),
                "tcp_unknown_user": peer_config(router, usrpwd={"user": "mallory", "password": "x"})}

    out = tmp_path / "run"
    rid, outsider_peers, counts = _run_attacked(
        out, ["--rendezvous", router[0], "--zenoh-config", str(creds / "{name}.json5"), "--run-id", RID],
        outsiders, lambda ports: peer_config(router, usrpwd=stolen), on_start)
    _check(out, rid, outsider_peers, counts)
