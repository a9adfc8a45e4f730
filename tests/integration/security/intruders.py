"""Hostile Zenoh peers for the security test: who they connect to, what they send, and what they got back.

An :class:`Intruder` is a Zenoh session in the test process, with whatever credentials the test gives it (none,
a certificate from a rogue CA, or a stolen real one). It subscribes to keys, declares liveliness tokens, puts
and queries, and counts everything that comes back, so the test can assert what got through and what did not.
"""
from __future__ import annotations

import json
import os
import threading
import time
from collections import Counter
from pathlib import Path

import zenoh


def listening_ports(pids) -> list[int]:
    """The TCP ports the given processes listen on (from /proc: socket inodes of each pid matched against
    /proc/net/tcp{,6} rows in state LISTEN)."""
    inodes: set[str] = set()
    for pid in pids:
        fd_dir = Path(f"/proc/{pid}/fd")
        try:
            for fd in fd_dir.iterdir():
                try:
                    target = os.readlink(fd)
                except OSError:
                    continue
                if target.startswith("socket:["):
                    inodes.add(target[len("socket:["):-1])
        except OSError:
            continue
    ports: set[int] = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) > 9 and cols[3] == "0A" and cols[9] in inodes:   # 0A = TCP_LISTEN
                ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return sorted(ports)


def peer_config(connect: list[str], tls: dict | None = None, usrpwd: dict | None = None) -> zenoh.Config:
    """A plain peer that only connects (no ACL of its own: an attacker configures what it likes). A peer, not a
    client, so that a refused connection does not make ``zenoh.open`` fail."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 250, "period_max_ms": 1000,
                                                   "period_increase_factor": 2}))
    if tls:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    if usrpwd:
        conf.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    return conf


def tls_client(ca: Path, key: Path | None = None, cert: Path | None = None) -> dict:
    tls = {"root_ca_certificate": str(ca)}
    if key is not None:
        tls.update(enable_mtls=True, connect_private_key=str(key), connect_certificate=str(cert),
                   listen_private_key=str(key), listen_certificate=str(cert))
    return tls


class Intruder:
    """One hostile session. Callbacks only count (they must never block Zenoh's receive threads)."""

    def __init__(self, name: str, conf: zenoh.Config):
        self.name = name
        self.lock = threading.Lock()
        self.samples: Counter[str] = Counter()       # subscription key -> samples received
        self.ok_replies: Counter[str] = Counter()    # query selector -> ok replies
        self.err_replies: Counter[str] = Counter()
        self.puts = 0
        self.decls: list = []
        self.session = zenoh.open(conf)

    def peers(self) -> int:
        return len(list(self.session.info.peers_zid())) + len(list(self.session.info.routers_zid()))

    def subscribe(self, key: str) -> None:
        def cb(_sample, key=key):
            with self.lock:
                self.samples[key] += 1
        self.decls.append(self.session.declare_subscriber(key, cb))

    def token(self, key: str) -> None:
        self.decls.append(self.session.liveliness().declare_token(key))

    def put(self, key: str, payload: bytes) -> None:
        # to the others only: a forged step on agent 0's key must not count as one of agent 0's steps it received
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK,
                         allowed_destination=zenoh.Locality.REMOTE)
        self.puts += 1

    def matching(self, key: str, timeout_s: float = 5.0) -> bool:
        """Whether this session knows of a subscriber it would send ``key`` to (i.e. a put is not dropped
        locally for lack of a route); the status of a new publisher may take a moment to settle."""
        pub = self.session.declare_publisher(key)
        try:
            deadline = time.monotonic() + timeout_s
            while not pub.matching_status.matching:
                if time.monotonic() > deadline:
                    return False
                time.sleep(0.05)
            return True
        finally:
            pub.undeclare()

    def query(self, selector: str, timeout_s: float = 1.0) -> None:
        def on_reply(reply, selector=selector):
            with self.lock:
                (self.ok_replies if reply.ok is not None else self.err_replies)[selector] += 1
        self.session.get(selector, on_reply, timeout=timeout_s)

    def counts(self) -> dict:
        with self.lock:
            return {"samples": dict(self.samples), "ok_replies": dict(self.ok_replies),
                    "err_replies": dict(self.err_replies), "puts": self.puts}

    def close(self) -> None:
        for d in self.decls:
            try:
                d.undeclare()
            except Exception:   # noqa: BLE001 - closing must go on
                pass
        self.decls = []
        self.session.close()


def wait_until(cond, timeout_s: float, what: str, poll_s: float = 0.05) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)
