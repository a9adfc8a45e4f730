"""Agents on separate hosts (issue 5, check 5): three Linux network namespaces on this machine stand for three hosts.

Host a runs ``--role env,topology``; hosts b and c run ``--role agents`` (agents 0-1 on b, agent 2 on c). Every
endpoint is explicit, on the hosts' bridge addresses; Zenoh shared memory is off, because namespaces share
/dev/shm and messages would otherwise skip the network. Each host has its own run folder and the same run id;
every agent listens on a fixed port (``--agent-port-base``) and lists the other agent host's agents in
``--connect``, which is what brings the links back after a partition. docs/multi-host.md is the same recipe for
real hosts.

1. Training runs and every agent takes part, with parameters crossing between hosts.
2. With 20% random loss on host c's input (iptables), the run still finishes and every episode is logged.
3. Host c cut off (its switch port down) for longer than the lease heals: c's agents rejoin and keep learning,
   and the other hosts go on without c meanwhile.

``netns.start_launcher`` gives every launcher more Zenoh rx threads (``ZENOH_RUNTIME``): with the default, a link
closing to a cut-off host stalls the other links of the process too (see docs/multi-host.md).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from netns import HostRun, Network, NamespacesUnavailable, launchers
from swarm_helpers import FAST, ROOT, config, id_list, rows
from swarm_consensus.graph import sample_graph

N_AGENTS = 3
AGENTS_ON = {"b": [0, 1], "c": [2]}
RENDEZVOUS_PORT = 7447
AGENT_PORT_BASE = 7600
SEED = 3
# Every round and topology wait below the lease, as the config requires; a partitioned host is noticed after about
# one lease. Under 20% loss a link's lease runs out only if ~5 retransmissions of one TCP segment in a row are lost
# (200 ms, 400 ms, ... of backoff add up to the 4 s). Steps, barrier and start-up get generous bounds: a loaded
# 2-core machine runs 3 launchers, 5 processes and the test here.
LEASE_S = 4.0
ACTION_TIMEOUT_S = 2.0
TIMEOUTS = ["--lease-ms", str(int(LEASE_S * 1000)), "--round-timeout-s", "2.0", "--topology-timeout-s", "2.0",
            "--verdict-grace-s", "0.5", "--action-timeout-s", str(ACTION_TIMEOUT_S), "--step-timeout-s", "5.0",
            "--barrier-timeout-s", "20", "--start-timeout-s", "90"]
LOSS = 0.2
PARTITION_S = 8.0   # twice the lease: c's links are torn down and must come back through --connect


@pytest.fixture
def hosts():
    net = Network(["a", "b", "c"])
    try:
        net.create()
    except NamespacesUnavailable as err:
        pytest.skip(f"cannot run hosts as network namespaces here: {err}")
    try:
        yield net
    finally:
        net.close()


def host_specs(net: Network, base: Path, episodes: int, run_id: str = "",
               security: dict[str, list[str]] | None = None) -> list[tuple]:
    """(host, out folder, launcher flags) for the env/topology host and the two agent hosts; ``security``: each
    host's security flags (default ``--insecure``: plain links, though not on loopback)."""
    a = net["a"]
    run_id = run_id or "hosts" + uuid.uuid4().hex[:8]
    common = ["--agents", str(N_AGENTS), "--episodes", str(episodes), "--run-id", run_id,
              "--seed", str(SEED), "--density", "0.67", "--rendezvous", a.endpoint(RENDEZVOUS_PORT),
              "--shared-memory", "false", *TIMEOUTS, *FAST]
    security = security or {label: ["--insecure"] for label in "abc"}
    # the env server listens on the rendezvous, the topology service on a free port of a's address (gossip tells
    # the agents where); without --listen it would listen on 127.0.0.1, which no other host can reach
    specs = [(a, base / "a", ["--role", "env,topology", "--listen", a.endpoint(0), *common, *security["a"]])]
    for label, ids in AGENTS_ON.items():
        host = net[label]
        others = [net[o].endpoint(AGENT_PORT_BASE + j) for o, js in AGENTS_ON.items() if o != label for j in js]
        specs.append((host, base / label, ["--role", "agents", "--agent-ids", ",".join(map(str, ids)),
                                           "--listen", host.endpoint(0), "--agent-port-base", str(AGENT_PORT_BASE),
                                           "--connect", *others, *common, *security[label]]))
    return specs


def logs(runs: list[HostRun]) -> str:
    return "\n\n".join(r.log() for r in runs)


def wait_all(runs: list[HostRun], timeout_s: float) -> dict[str, int]:
    """Exit status of every launcher; stops waiting as soon as one fails (the context then stops the others)."""
    deadline = time.monotonic() + timeout_s
    while True:
        codes = {r.host.label: r.proc.poll() for r in runs}
        if all(c is not None for c in codes.values()) or any(c not in (None, 0) for c in codes.values()):
            return codes
        assert time.monotonic() < deadline, f"the run did not finish within {timeout_s} s\n{logs(runs)}"
        time.sleep(0.1)


class RowClock:
    """When each row of a CSV file first appeared (complete lines only)."""

    def __init__(self, path: Path):
        self.path, self.seen = path, []

    def poll(self) -> int:
        if self.path.exists():
            with open(self.path) as fh:
                lines = fh.read().split("\n")[1:-1]   # the header; the last piece is "" or a partial line
            now = time.monotonic()
            self.seen += [now] * (len(lines) - len(self.seen))
        return len(self.seen)


def wait_rows(clocks: list[RowClock], n: int, runs: list[HostRun], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not all(c.poll() >= n for c in clocks):
        assert all(r.proc.poll() is None for r in runs), f"a launcher exited early\n{logs(runs)}"
        assert time.monotonic() < deadline, f"{n} rows did not appear within {timeout_s} s\n{logs(runs)}"
        time.sleep(0.05)


def agent_rows(base: Path) -> dict[int, list[dict]]:
    return {i: rows(base / label / f"agent_{i}.csv") for label, ids in AGENTS_ON.items() for i in ids}


def host_of(i: int) -> str:
    return next(label for label, ids in AGENTS_ON.items() if i in ids)


def expected_neighbours(round_k: int) -> list[set[int]]:
    adj = sample_graph(N_AGENTS, round_k, SEED, "random", 0.67)
    return [set(np.flatnonzero(adj[i]).tolist()) for i in range(N_AGENTS)]


def lost_links(per_agent: dict[int, list[dict]]) -> dict[int, int]:
    """Round -> link ends that round lost (a neighbour of G_k whose parameters were not used, topology misses too)."""
    lost: dict[int, int] = {}
    for i, agent in per_agent.items():
        for r in agent:
            k = int(r["episode"])
            n = len(expected_neighbours(k)[i] - id_list(r["received_from"]))
            if n:
                lost[k] = lost.get(k, 0) + n
    return lost


def check_folders(base: Path) -> None:
    """Each host ran only its roles, from its own folder, with the same run and shared memory off."""
    pids = {label: sorted(json.loads((base / label / "pids.json").read_text())) for label in "abc"}
    assert pids == {"a": ["env_server", "topology"], "b": ["agent_0", "agent_1"], "c": ["agent_2"]}, pids
    cfgs = {label: config(base / label) for label in "abc"}
    assert len({c["run"]["run_id"] for c in cfgs.values()}) == 1
    assert all(c["net"]["shared_memory"] is False for c in cfgs.values())
    assert all(c["net"]["agent_port_base"] == AGENT_PORT_BASE for c in (cfgs["b"], cfgs["c"]))
    assert not (base / "b" / "metrics.csv").exists() and not (base / "c" / "metrics.csv").exists()


@pytest.mark.timeout(300)
def test_three_hosts_train_and_every_agent_takes_part(hosts, tmp_path):
    episodes = 16
    started = time.monotonic()
    with launchers(host_specs(hosts, tmp_path, episodes)) as runs:
        codes = wait_all(runs, timeout_s=240)
        assert codes == {"a": 0, "b": 0, "c": 0}, logs(runs)
    wall = time.monotonic() - started
    check_folders(tmp_path)

    metrics = rows(tmp_path / "a" / "metrics.csv")
    assert [int(r["episode"]) for r in metrics] == list(range(episodes))
    assert all(int(r["agents_ready"]) == N_AGENTS and int(r["steps"]) == 25 for r in metrics)
    assert sum(int(r["missing_actions"]) for r in metrics) == 0

    per_agent = agent_rows(tmp_path)
    for i, agent in per_agent.items():
        assert [int(r["episode"]) for r in agent] == list(range(episodes)), i
        assert all(int(r["complete"]) == 1 for r in agent), i
        for r in agent:
            k = int(r["episode"])
            # a healthy network loses no link: every round-k neighbour's parameters were used, on both ends
            assert id_list(r["received_from"]) == expected_neighbours(k)[i], (i, k)
        assert any(host_of(j) != host_of(i) for r in agent for j in id_list(r["received_from"])), \
            f"agent {i} never got parameters from the other agent host"
    crossing = {i: sum(1 for r in a if any(host_of(j) != host_of(i) for j in id_list(r["received_from"])))
                for i, a in per_agent.items()}
    print(f"\nthree hosts: {episodes} episodes in {wall:.1f} s; rounds in which each agent got parameters from "
          f"the other agent host: {crossing}")


@pytest.mark.timeout(360)
def test_random_loss_on_one_host_still_finishes(hosts, tmp_path):
    episodes = 20
    hosts.drop_input("c", LOSS)
    started = time.monotonic()
    with launchers(host_specs(hosts, tmp_path, episodes)) as runs:
        codes = wait_all(runs, timeout_s=300)
        assert codes == {"a": 0, "b": 0, "c": 0}, logs(runs)
    wall = time.monotonic() - started
    dropped = hosts.input_drops("c")
    assert dropped > 0, "the loss rule dropped nothing"
    check_folders(tmp_path)

    metrics = rows(tmp_path / "a" / "metrics.csv")
    assert [int(r["episode"]) for r in metrics] == list(range(episodes))
    per_agent = agent_rows(tmp_path)
    # what the system promises under loss (docs/faults.md, "Membership"): an agent logs every episode but one whose start
    # it did not get (per-step messages are DROP under congestion, and a link can outlive its lease), and the env
    # server's row of such an episode shows it: actions missing, or fewer ready reports than agents. Once failed
    # here under load (agent 2 skipped episode 6 of 20); a quarter of the episodes is the bound for "bounded"
    for i, agent in per_agent.items():
        played = [int(r["episode"]) for r in agent]
        assert played == sorted(set(played)) and set(played) <= set(range(episodes)), i
        skipped = sorted(set(range(episodes)) - set(played))
        assert len(skipped) <= episodes // 4, (i, skipped)
        for e in skipped:
            assert int(metrics[e]["missing_actions"]) > 0 or int(metrics[e]["agents_ready"]) < N_AGENTS, (i, e)
    lost = lost_links(per_agent)
    incomplete = sum(1 for a in per_agent.values() for r in a if int(r["complete"]) == 0)
    print(f"\n{LOSS:.0%} loss into host c: {episodes} episodes in {wall:.1f} s, {dropped} packets dropped; "
          f"{len(lost)} of {episodes} rounds lost links ({sum(lost.values())} link ends: rounds {sorted(lost)}); "
          f"{sum(int(r['missing_actions']) for r in metrics)} missing actions, {incomplete} incomplete agent episodes, "
          f"slowest episode {max(float(r['episode_s']) for r in metrics):.2f} s")


@pytest.mark.timeout(420)
def test_partitioned_host_heals_and_its_agents_rejoin(hosts, tmp_path):
    # enough episodes that the run outlasts the partition and the rejoin while hosts a and b play on without c
    # at ~0.1 s an episode
    episodes = 300
    metrics_clock = RowClock(tmp_path / "a" / "metrics.csv")
    clock = {i: RowClock(tmp_path / host_of(i) / f"agent_{i}.csv") for i in range(N_AGENTS)}
    clocks = [metrics_clock, *clock.values()]
    started = time.monotonic()
    with launchers(host_specs(hosts, tmp_path, episodes)) as runs:
        wait_rows(clocks, 5, runs, timeout_s=180)
        cut = time.monotonic()
        hosts.partition("c")
        while time.monotonic() < cut + PARTITION_S:   # the partition's deliberate duration, rows timed meanwhile
            for c in clocks:
                c.poll()
            time.sleep(0.05)
        hosts.heal("c")
        healed = time.monotonic()
        deadline = healed + 300
        while any(r.proc.poll() is None for r in runs) and time.monotonic() < deadline:
            for c in clocks:
                c.poll()
            time.sleep(0.05)
        codes = wait_all(runs, timeout_s=max(1.0, deadline - time.monotonic()))
        for c in clocks:
            c.poll()
        assert codes == {"a": 0, "b": 0, "c": 0}, logs(runs)
    wall = time.monotonic() - started

    metrics = list(zip(rows(tmp_path / "a" / "metrics.csv"), metrics_clock.seen))
    assert [int(r["episode"]) for r, _ in metrics] == list(range(episodes)), "the env server lost or repeated episodes"
    per_agent = {i: list(zip(a, clock[i].seen)) for i, a in agent_rows(tmp_path).items()}
    for i, agent in per_agent.items():
        logged = [int(r["episode"]) for r, _ in agent]
        assert logged == sorted(set(logged)) and logged[-1] == episodes - 1, (i, logged)
    c_agents = [(r, t) for i in AGENTS_ON["c"] for r, t in per_agent[i]]
    b_agents = [(r, t) for i in AGENTS_ON["b"] for r, t in per_agent[i]]

    # the partition really cut c off, and the others went on without it: the env server logged episodes without
    # c's agent ready, and host b's agents never missed a step nor waited on c past the lease and an action timeout
    skipped = episodes - len(per_agent[2])
    assert any(int(r["agents_ready"]) < N_AGENTS for r, t in metrics if t > cut), "the env server never missed c"
    assert all(int(r["complete"]) == 1 for r, _ in b_agents), "host b's agents lost steps while c was cut off"
    b_slowest = max(float(r["act_s"]) for r, t in b_agents if t > cut)
    assert b_slowest < LEASE_S + 2 * ACTION_TIMEOUT_S, f"host b's agents stalled {b_slowest:.1f} s"
    # after the heal the env server sees every agent ready again, to the end of the run
    assert any(t > healed for _, t in metrics), "no episode was logged after the heal"
    assert all(int(r["agents_ready"]) == N_AGENTS for r, _ in metrics[-3:]), [r["agents_ready"] for r, _ in metrics]
    # c's agent plays whole episodes again, and parameters cross between b and c again, both ways. The episode c was
    # in when cut off ends only after its step and action timeouts (7 s), so its incomplete row can appear after the
    # heal (once seen in CI); only episodes the env server had not ended by the heal count, and the first of those may
    # lose a step while the routes come back
    ended_by_heal = sum(1 for _, t in metrics if t <= healed)
    c_after = [r for r, t in c_agents if t > healed and int(r["episode"]) >= ended_by_heal]
    assert c_after and all(int(r["complete"]) == 1 for r in c_after[1:]), [(r["episode"], r["complete"]) for r in c_after]
    assert any(id_list(r["received_from"]) & set(AGENTS_ON["b"]) for r in c_after), "c never got b's parameters again"
    assert any(id_list(r["received_from"]) & set(AGENTS_ON["c"]) for r, t in b_agents if t > healed), \
        "b never got c's parameters again"

    # figures: how long c was out, when it came back, and what the rest of the network saw meanwhile
    back = next(t for r, t in c_agents if t > cut and int(r["complete"]) == 1)
    all_ready = next((t for r, t in metrics if t > healed and int(r["agents_ready"]) == N_AGENTS), float("nan"))
    while_out = [int(r["agents_ready"]) for r, t in metrics if cut < t <= back]
    lost = lost_links({i: [r for r, _ in a] for i, a in per_agent.items()})
    print(f"\npartition of host c for {PARTITION_S:.0f} s after {sum(1 for _, t in metrics if t < cut)} episodes: "
          f"{episodes} episodes in {wall:.1f} s. c's agent logged its next whole episode {back - cut:.1f} s after the "
          f"cut ({back - healed:+.1f} s from the heal) and skipped {skipped} episodes; first env row with all "
          f"{N_AGENTS} ready {all_ready - healed:+.1f} s from the heal; {len(while_out)} env rows while c was out "
          f"(agents ready: {sorted(set(while_out))}); slowest episode of host b's agents meanwhile {b_slowest:.1f} s; "
          f"{len(lost)} rounds lost links")


@pytest.mark.timeout(300)
def test_three_hosts_secure_with_one_certificate_folder_each(hosts, tmp_path):
    """docs/multi-host.md's secure recipe: make_certs once, for every host's address and the run id; each host gets
    its own copy of the folder, wherever it lands, without the CA's key; then one flag on each host."""
    episodes = 8
    run_id = "secure" + uuid.uuid4().hex[:8]
    made = tmp_path / "made"
    subprocess.run([sys.executable, str(ROOT / "launch" / "make_certs.py"), "--out", str(made), "--agents",
                    str(N_AGENTS), "--run-id", run_id, *(f"--host={hosts[h].addr}" for h in "abc")],
                   check=True, capture_output=True, timeout=120)
    security = {}
    for label in "abc":
        copy = tmp_path / f"host_{label}" / "certs"
        shutil.copytree(made, copy)
        (copy / "ca.key").unlink()      # the CA key stays where the certificates were made
        security[label] = ["--secure", "--certs", str(copy)]
    with launchers(host_specs(hosts, tmp_path, episodes, run_id, security)) as runs:
        codes = wait_all(runs, timeout_s=240)
        assert codes == {"a": 0, "b": 0, "c": 0}, logs(runs)
    check_folders(tmp_path)
    for label in "abc":
        cfg = config(tmp_path / label)
        assert cfg["security"] == {"mode": "tls", "certs_dir": str(tmp_path / f"host_{label}" / "certs"), "ca_dir": ""}
        assert cfg["net"]["rendezvous"] == f"tls/{hosts['a'].addr}:{RENDEZVOUS_PORT}"
        assert all(e.startswith("tls/") for e in (*cfg["net"]["listen"], *cfg["net"]["connect"]))
        # nobody attacked: nothing was refused anywhere
        refused = json.loads((tmp_path / label / "refused.json").read_text())
        assert refused and all(n == 0 for c in refused.values() for n in c.values()), (label, refused)
    metrics = rows(tmp_path / "a" / "metrics.csv")
    assert [int(r["episode"]) for r in metrics] == list(range(episodes))
    assert all(int(r["agents_ready"]) == N_AGENTS for r in metrics)
    per_agent = agent_rows(tmp_path)
    for i, agent in per_agent.items():
        assert [int(r["episode"]) for r in agent] == list(range(episodes)), i
        assert any(host_of(j) != host_of(i) for r in agent for j in id_list(r["received_from"])), \
            f"agent {i} never got parameters from the other agent host"
