"""TLS, mutual TLS and a deny-by-default access control list keep intruders out of a running swarm (issue 5, check 7).

The certificates and Zenoh configs come from ``launch/make_certs.py``, generated into tmp_path at test time. A
3-agent run is started with ``tls/`` endpoints and ``--zenoh-config DIR/{name}.json5``; while it trains, the test
process attacks it as real Zenoh peers:

* outsiders without a valid certificate (plain tcp; TLS without a client certificate; a self-signed certificate
  with CN agent_1; a certificate with CN agent_1 from a rogue CA) connect to every port the swarm listens on, put
  garbage and forged actions on ``env/action/1``, push forged parameters to ``agent/0/params/1``, declare a
  liveliness token, subscribe to agents' steps, and query ``env/spec``: no link is ever set up, nothing arrives
  anywhere;
* an insider holding agent 1's real certificate and key puts forged actions as agent 2 on ``env/action/2``,
  a forged verdict and forged parameters as agent 2 on ``agent/0/verdict/2`` and ``agent/0/params/2``, declares a
  liveliness token for an agent that is not in the run and subscribes to agents 0's and 2's steps (which carry
  their rewards): the ACLs drop all of it, while what agent 1 may do (subscribe to its own steps, put on
  ``env/action/1``) goes through, which shows that the link and the attack were real.

The env server's counters must then show exactly the honest traffic (3 agents x 25 steps x episodes actions)
plus the insider's allowed control puts (garbage on env/action/1, each counted as a 'decode' reject), and every
agent's reject counters must be zero.

The same attack is made on a run in user/password mode (``make_certs --auth usrpwd``: the env server is a Zenoh
router that checks passwords and enforces the whole ACL by user name; the other processes are its clients).
"""
from __future__ import annotations

import json
import socket
import ssl
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from security.intruders import Intruder, listening_ports, peer_config, tls_client, wait_until
from swarm_helpers import FAST, ROOT, config, finish, id_list, launcher_log, rows, swarm, wait_for_file, wait_rows
from launch.make_certs import make_ca, make_leaf, make_self_signed, process_names
from launch.run_swarm import free_port
from swarm_proto import keys
from swarm_proto.messages import Action, Params, Verdict, encode

pytestmark = pytest.mark.timeout(300)
N_AGENTS = 3
STEPS = 25          # the default episode length
EPISODES = 200      # ~0.12 s each on loopback: long enough that the whole attack happens while the run goes on
CONTROL_PUTS = 3    # garbage the insider may legitimately put on agent/1/action (counted as 'decode' rejects)


def _make_certs(out: Path, *extra: str) -> Path:
    proc = subprocess.run([sys.executable, str(ROOT / "launch" / "make_certs.py"), "--out", str(out),
                           "--agents", str(N_AGENTS), *extra], cwd=str(ROOT), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture
def certs(tmp_path) -> Path:
    return _make_certs(tmp_path / "certs", "--host", "127.0.0.1")


def _openssl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["openssl", *args], input="", capture_output=True, text=True, timeout=30)


def test_make_certs_writes_a_ca_certificates_and_loadable_configs(certs):
    for name in process_names(N_AGENTS):
        cert, key = certs / f"{name}.pem", certs / f"{name}.key"
        assert _openssl("verify", "-CAfile", str(certs / "ca.pem"), str(cert)).returncode == 0, name
        text = _openssl("x509", "-in", str(cert), "-noout", "-subject", "-ext", "subjectAltName").stdout
        assert f"CN = {name}" in text and "IP Address:127.0.0.1" in text, text
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
        conf = zenoh.Config.from_file(str(certs / f"{name}.json5"))   # raises on any key zenoh does not know
        tls = json.loads(conf.get_json("transport/link/tls"))
        assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
        assert tls["listen_certificate"] == tls["connect_certificate"] == str(cert.resolve())
        acl = json.loads(conf.get_json("access_control"))
        assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert stat.S_IMODE((certs / "ca.key").stat().st_mode) == 0o600


def _attack(out: Path, rid: str, outsiders: dict, insider) -> tuple[dict, dict]:
    """Open every intruder (``outsiders``: name -> zenoh.Config; ``insider``: a Config holding agent 1's
    credentials) against the running swarm, attack, close them all. Returns (peers seen by each outsider, counts
    of what every intruder received)."""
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
        # the env server's subscriber of env/** is known to the insider: its put on env/action/2 is really sent over
        # the link (not dropped locally for want of a route); only the receiving side's ACL can stop it
        assert ins.matching(keys.env_action(rid, 2))
        # likewise agent 0's inbox: a verdict or parameters in agent 2's name would really be sent
        assert ins.matching(keys.agent_verdict(rid, 0, 2)) and ins.matching(keys.agent_params(rid, 0, 2))

        now = len(rows(out / "metrics.csv"))
        forged_as_2 = encode(Action(episode=now + 20, t=0, action=np.zeros(2, np.float32)), rid, 2)
        forged_as_1 = encode(Action(episode=now + 20, t=0, action=np.zeros(2, np.float32)), rid, 1)
        forged_verdict = encode(Verdict(round=0, got=False), rid, 2)
        forged_params = {j: encode(Params(round=now + 5, tensors={"actor": np.zeros(4, np.float32)}), rid, j)
                         for j in (1, 2)}
        for _ in range(5):
            for who in outs:
                who.put(keys.env_action(rid, 1), b"\x00 garbage from an outsider")
                who.put(keys.env_action(rid, 1), forged_as_1)
                # arriving, these would be counted by agent 0 (a round ahead, then 'not a neighbour' or a bad shape)
                who.put(keys.agent_params(rid, 0, 1), forged_params[1])
                who.put(keys.agent_params(rid, 0, 1), b"\x00 garbage parameters")
                who.query(keys.env_spec(rid))
            ins.put(keys.env_action(rid, 2), forged_as_2)
            ins.put(keys.env_action(rid, 2), b"\x00 garbage as agent 2")
            # a verdict and parameters as agent 2: arriving, agent 0 would count them
            ins.put(keys.agent_verdict(rid, 0, 2), forged_verdict)
            ins.put(keys.agent_params(rid, 0, 2), forged_params[2])
            time.sleep(0.3)
        for _ in range(CONTROL_PUTS):
            ins.put(keys.env_action(rid, 1), b"\x00 garbage agent 1 may send")
        # agent 1's steps reach the insider (positive control); anything forged gets time to land
        wait_until(lambda: ins.counts()["samples"].get(keys.agent_step(rid, 1), 0) > 0, 20,
                   "the insider to receive agent 1's steps")
        time.sleep(1.5)
        return ({who.name: who.peers() for who in outs}, {name: who.counts() for name, who in intruders.items()})
    finally:
        for who in intruders.values():
            who.close()


def _check(out: Path, rid: str, outsider_peers: dict, counts: dict) -> None:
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
    assert env["received"]["action"] == N_AGENTS * STEPS * EPISODES + CONTROL_PUTS, env["received"]
    # every agent's token arrived (again, if a loaded link flapped); a forged token for agent 7 would have been
    # rejected as 'sender' (checked below), so none arrived
    assert env["received"]["alive"] >= N_AGENTS, env["received"]
    assert env["missing_actions"] == 0
    expected_rejects = {k: 0 for k in env["rejects"]}
    expected_rejects["rejected_decode"] = CONTROL_PUTS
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


def _run_attacked(out: Path, flags: list[str], outsiders, insider, on_start=None):
    """Start the run, attack it once 2 episodes are logged, let it finish; the intruders' observations."""
    with swarm(out, "--agents", str(N_AGENTS), "--episodes", str(EPISODES), *FAST, *flags) as proc:
        wait_for_file(out / "config.json", 60, proc)
        rid = config(out)["run"]["run_id"]
        before = wait_rows(out / "metrics.csv", 2, proc)
        ports = listening_ports(json.loads((out / "pids.json").read_text()).values())
        if on_start is not None:
            on_start(ports)
        outsider_peers, counts = _attack(out, rid, outsiders(ports), insider(ports))
        after = len(rows(out / "metrics.csv"))
        still_running = proc.poll() is None
        rc = finish(proc)
    print(f"\nattack during episodes {before}..{after} of {EPISODES}; intruders: {json.dumps(counts)}")
    assert still_running and after < EPISODES, "the run ended before the attack was over: raise EPISODES"
    assert rc == 0, launcher_log(out)
    return rid, outsider_peers, counts


def test_tls_run_trains_and_keeps_outsiders_and_impostors_out(tmp_path, certs):
    rogue, selfsigned = tmp_path / "rogue", tmp_path / "selfsigned"
    rogue.mkdir()
    selfsigned.mkdir()
    make_ca(rogue, days=2, cn="rogue-ca")
    make_leaf(rogue, "agent_1", ["127.0.0.1"], days=2)          # right CN, wrong CA
    make_self_signed(selfsigned, "agent_1", ["127.0.0.1"])       # right CN, no CA at all
    ca = certs / "ca.pem"
    port = free_port()

    def on_start(ports):
        # env server: the rendezvous only; topology and every agent: one port each
        assert port in ports and len(ports) >= 2 + N_AGENTS, ports
        # the rendezvous speaks TLS with the env server's certificate (verified against the CA, IP SAN 127.0.0.1)
        # and, once the handshake is done, refuses a client that showed no certificate of its own
        ctx = ssl.create_default_context(cafile=str(ca))
        with socket.create_connection(("127.0.0.1", port), timeout=10) as raw:
            with ctx.wrap_socket(raw, server_hostname="127.0.0.1") as tls:
                assert tls.getpeercert()["subject"] == ((("commonName", "env_server"),),)
                with pytest.raises(ssl.SSLError, match="CERTIFICATE_REQUIRED"):
                    tls.recv(1)

    def outsiders(ports):
        tls = {"tcp": None,
               "tls_no_client_cert": tls_client(ca),
               "tls_self_signed_agent_1": tls_client(ca, selfsigned / "agent_1.key", selfsigned / "agent_1.pem"),
               "tls_rogue_ca_agent_1": tls_client(ca, rogue / "agent_1.key", rogue / "agent_1.pem")}
        return {name: peer_config([f"{'tcp' if t is None else 'tls'}/127.0.0.1:{p}" for p in ports], t)
                for name, t in tls.items()}

    def insider(ports):
        return peer_config([f"tls/127.0.0.1:{p}" for p in ports],
                           tls_client(ca, certs / "agent_1.key", certs / "agent_1.pem"))

    out = tmp_path / "run"
    rid, outsider_peers, counts = _run_attacked(
        out, ["--rendezvous", f"tls/127.0.0.1:{port}", "--listen", "tls/127.0.0.1:0",
              "--zenoh-config", str(certs / "{name}.json5")], outsiders, insider, on_start)
    assert config(out)["net"]["rendezvous"] == f"tls/127.0.0.1:{port}"
    _check(out, rid, outsider_peers, counts)


def test_user_password_run_behind_a_router_keeps_outsiders_and_impostors_out(tmp_path):
    creds = _make_certs(tmp_path / "creds", "--auth", "usrpwd")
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
        out, ["--rendezvous", router[0], "--zenoh-config", str(creds / "{name}.json5")],
        outsiders, lambda ports: peer_config(router, usrpwd=stolen), on_start)
    _check(out, rid, outsider_peers, counts)
