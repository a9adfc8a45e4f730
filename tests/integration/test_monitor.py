"""The live monitor against a real run (real OS processes, real Zenoh on loopback, free ports): what it serves for
each episode is what metrics.csv and agent_<i>.csv say, it sees a SIGKILLed agent dead within a second, and bad
flags are one-line errors."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from launch.run_swarm import free_port
from monitor_helpers import (assert_rows_equal, by_episode, child_pid, env_points, get_json, read_events,
                             wait_state)
from swarm_helpers import FAST, LAUNCHER, ROOT, config, hostile_peer, launcher_log, rows, swarm, wait_rows
from swarm_proto import keys
from swarm_proto.messages import Stats, encode

N = 3
SHOWN = 6   # episodes the monitor must have served before the comparison
LISTS = ("neighbours", "received_from", "sent_to", "missing")


@pytest.mark.timeout(240)
def test_monitor_serves_the_csv_rows_and_shows_a_killed_agent_dead_within_a_second(tmp_path):
    out = tmp_path / "run"
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    # long enough that the run is still going when the agent is killed; the test stops it
    with swarm(out, "--agents", str(N), "--episodes", "400", *FAST, "--monitor", str(port),
               "--restart-backoff-s", "60", timeout_s=200) as proc:
        names = {"env_server", "topology", *(f"agent_{i}" for i in range(N))}
        # ... and every process's own report in (on a fast machine the agents' rows came before topology's pid)
        state = wait_state(base, lambda s: env_points(s) >= SHOWN and all(
            len(s["series"].get(f"agent_{i}", {}).get("episode", [])) >= SHOWN for i in range(N))
            and names <= {p["name"] for p in s.get("processes", []) if p.get("pid") is not None},
            proc, 150, f"{SHOWN} episodes on the monitor")
        assert f"monitor: {base}/" in launcher_log(out)
        assert state["run"]["n_agents"] == N and state["run"]["threshold"] == 2.0   # formation's b̄
        procs = {p["name"]: p for p in state["processes"]}
        pids = json.loads((out / "pids.json").read_text())
        for name in ("env_server", "topology", *(f"agent_{i}" for i in range(N))):
            assert procs[name]["alive"] is True and procs[name]["pid"] == pids[name], name
            assert procs[name]["host"] == socket.gethostname() and procs[name]["rss_mb"] > 10, name
        assert procs["agent_0"]["cpu_s"] > 0 and state["rejected"] == {}

        # every episode the monitor served equals the CSV row of that episode, and none is missing
        served = get_json(base, "/api/rows/env_server")
        assert [r["episode"] for r in served] == list(range(len(served))) and len(served) >= SHOWN
        assert_rows_equal(served, by_episode(out / "metrics.csv"))
        for i in range(N):
            served_i = get_json(base, f"/api/rows/agent_{i}")
            assert [r["episode"] for r in served_i] == list(range(len(served_i))) and len(served_i) >= SHOWN
            assert_rows_equal(served_i, by_episode(out / f"agent_{i}.csv"), lists=LISTS)

        # the curves are the same numbers
        env = state["series"]["env"]
        metrics = by_episode(out / "metrics.csv")
        assert env["team_return"] == [float(metrics[int(e)]["team_return"]) for e in env["episode"]]
        assert env["team_cost"] == [float(metrics[int(e)]["team_cost"]) for e in env["episode"]]

        # the event stream: everything first, then what is new
        (kind0, first), (kind1, second) = read_events(base, 2, timeout_s=30)
        assert (kind0, kind1) == ("state", "update")
        assert env_points(first) >= SHOWN
        assert len(first["graph"]["nodes"]) == N
        new = second["series"].get("env", {}).get("episode", [])
        assert all(e > first["series"]["env"]["episode"][-1] for e in new)

        # garbage on the monitor's keys: each put one counted rejection, and the monitor goes on
        rid = config(out)["run"]["run_id"]
        good = Stats(episode=0, values={}, neighbours=[], arrived=[], received_from=[], sent_to=[], host="h", pid=1)
        garbage = [(keys.monitor(rid, "env"), b"\x00garbage"), (keys.monitor(rid, "agent", 1), encode(good, rid, 2)),
                   (keys.monitor(rid, "agent", 7), encode(good, rid, 7)), (keys.monitor(rid, "env"), encode(good, "x", "env")),
                   (f"dpdac/{rid}/monitor/params/1", encode(good, rid, 1)), (keys.monitor(rid, "topology"), b"")]
        with hostile_peer(config(out)) as session:
            pub = session.declare_publisher(keys.monitor(rid, "env"))
            deadline = time.monotonic() + 30
            while not pub.matching_status.matching:
                assert time.monotonic() < deadline, "the monitor's subscriber never matched"
                time.sleep(0.05)
            pub.undeclare()
            for key, payload in garbage:
                session.put(key, payload)
            before = env_points(state)
            state = wait_state(base, lambda s: sum(s["rejected"].values()) >= len(garbage) and env_points(s) > before + 2,
                               proc, 30, "the garbage counted and the run shown going on")
        assert state["rejected"] == {"decode": 2, "sender": 2, "run_id": 1, "msg_type": 1}

        # a frozen monitor holds nobody up (DROP puts, no subscription to anything a process waits on): SIGSTOP it,
        # the run goes on; SIGCONT, and it shows the run again (frozen for a few episodes, less than a lease)
        monitor_pid = child_pid(proc.pid, "monitor")
        os.kill(monitor_pid, signal.SIGSTOP)
        try:
            logged = len(rows(out / "metrics.csv"))
            wait_rows(out / "metrics.csv", logged + 3, proc, timeout_s=30)
        finally:
            os.kill(monitor_pid, signal.SIGCONT)
        wait_state(base, lambda s: env_points(s) >= logged + 3, proc, 30, "the monitor showing the run again")

        # SIGKILL one agent: dead on the monitor within a second
        os.kill(pids["agent_2"], signal.SIGKILL)
        killed = time.monotonic()
        wait_state(base, lambda s: {p["name"]: p for p in s["processes"]}["agent_2"]["alive"] is False, proc, 1.0,
                   "agent_2 shown dead")
        took = time.monotonic() - killed
        assert took < 1.0
        # and its death is in the fault log: from liveliness, and from the launcher's faults.csv
        state = wait_state(base, lambda s: {"left", "crash_agent"} <= {f["kind"] for f in s["faults"]}, proc, 10,
                           "the death in the fault log")
        assert {f["target"] for f in state["faults"]} == {"agent_2"}
        assert {p["name"]: p for p in state["processes"]}["agent_0"]["alive"] is True


@pytest.mark.parametrize("port, message", [("70000", "must be a port number in [0, 65535]"),
                                           ("-1", "must be a port number in [0, 65535]"),
                                           ("web", "must be a port number in [0, 65535]")])
def test_bad_monitor_ports_are_one_line_errors(tmp_path, port, message):
    for cmd in ([str(LAUNCHER), "--out", str(tmp_path / "run"), "--monitor", port],
                ["-m", "monitor", "--run-id", "r1", "--connect", "tcp/127.0.0.1:7447", "--http-port", port]):
        res = subprocess.run([sys.executable, *cmd], cwd=str(ROOT), capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "run").exists()


def test_a_port_in_use_is_a_one_line_error(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = str(taken.getsockname()[1])
        res = subprocess.run([sys.executable, str(LAUNCHER), "--out", str(tmp_path / "run"), "--monitor", port],
                             cwd=str(ROOT), capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and f"cannot serve on 127.0.0.1:{port}" in res.stderr
        assert "Traceback" not in res.stderr and not (tmp_path / "run").exists()
        res = subprocess.run([sys.executable, "-m", "monitor", "--run-id", "r1", "--connect", "tcp/127.0.0.1:9",
                              "--http-port", port], cwd=str(ROOT), capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and "Traceback" not in res.stderr
        assert res.stderr.strip().splitlines()[-1].startswith(f"monitor: cannot serve on 127.0.0.1:{port}")


def _session(listen: str | None = None, connect: str | None = None):
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen or "tcp/127.0.0.1:0"]))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return zenoh.open(conf)


def test_stats_are_encoded_and_put_only_while_a_monitor_listens():
    import zenoh

    from swarm_proto.messages import decode
    from swarm_transport.stats import StatsPublisher
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    process, monitor = _session(listen=endpoint), None
    try:
        pub = StatsPublisher(process, keys.monitor("r1", "agent", 2), "r1", 2)
        for e in range(100):
            pub.put(e, {"lambda": 1.5, "neighbours": "0;1"})
        assert pub.sent == 0 and not pub.listening()   # nobody there: nothing encoded, nothing sent
        monitor = _session(connect=endpoint)
        sub = monitor.declare_subscriber(keys.monitor_all("r1"), zenoh.handlers.RingChannel(16))
        deadline = time.monotonic() + 20
        while not pub.listening():
            assert time.monotonic() < deadline, "the subscriber never matched"
            time.sleep(0.02)
        pub.put(100, {"lambda": 1.5, "text": "0;1", "nan": float("nan"), "flag": True},
                neighbours=[0, 1], arrived=[1], received_from=[1], sent_to=[0, 1])
        sample = sub.recv()
        msg = decode(sample.payload.to_bytes(), Stats, "r1", 2)
        assert str(sample.key_expr) == keys.monitor("r1", "agent", 2) and pub.sent == 1
        assert msg.episode == 100 and msg.values["lambda"] == 1.5 and msg.values["rss_mb"] > 10
        assert set(msg.values) == {"lambda", "cpu_s", "rss_mb"}   # text, NaN and bools stay home
        assert (msg.neighbours, msg.arrived, msg.pid) == ([0, 1], [1], os.getpid())
        sub.undeclare()
        pub.close()
    finally:
        if monitor is not None:
            monitor.close()
        process.close()
