"""The one place that opens Zenoh sessions, and the inbox every process reads its messages from.

How the processes meet: the env server listens on a known endpoint (``NetConfig.rendezvous``); the topology
service and the agents connect to it and also listen on a port of their own, so gossip scouting gives
every pair of agents a direct link. Multicast scouting is off unless asked for; every node sets the same
explicit lease, because a frozen peer is only noticed after about one lease, and all our timeouts are
chosen below it. A user's own Zenoh config file (``zenoh_config``) takes precedence: any key it sets to a
value other than Zenoh's default is kept as the user wrote it.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import queue
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

log = logging.getLogger(__name__)


@dataclass
class NetConfig:
    """Transport settings and every timeout of the system, in seconds (lease in milliseconds, as Zenoh)."""

    rendezvous: str = field(default="tcp/127.0.0.1:7447",
                            metadata={"help": "endpoint the env server listens on; others connect to it"})
    listen: tuple[str, ...] = field(default=(), metadata={
        "help": "endpoints the topology service and agents listen on (default <rendezvous protocol>/127.0.0.1:0);"
                " the env server listens on the rendezvous only"})
    connect: tuple[str, ...] = field(default=(), metadata={
        "help": "extra endpoints to connect to (e.g. other agents on other hosts, for reconnection)"})
    lease_ms: int = field(default=4000, metadata={"help": "Zenoh link lease; a frozen peer is noticed after ~1 lease"})
    multicast: bool = field(default=False, metadata={"help": "enable multicast scouting"})
    shared_memory: bool = field(default=False, metadata={
        "help": "Zenoh shared memory between processes on one host (off by default: the training iteration was no "
                "faster with it here, and every peer's 16 MiB pool counts in each agent's RSS; never across "
                "network namespaces)"})
    zenoh_config: str = field(default="", metadata={
        "help": "a Zenoh JSON5 config file whose settings win; '{name}' in the path becomes the process's name "
                "(env_server, topology, agent_3, central), e.g. for per-agent certificates"})
    agent_port_base: int = field(default=0, metadata={
        "help": "agents listen on port base+i (instead of a free port), so peers on other hosts can list them "
                "in --connect for reconnection"})
    action_timeout_s: float = field(default=2.0, metadata={"help": "env server wait for the actions of a step"})
    step_timeout_s: float = field(default=5.0, metadata={"help": "agent wait for the next step within an episode"})
    barrier_timeout_s: float = field(default=30.0, metadata={
        "help": "env server wait for all live agents to be ready for the next episode"})
    round_timeout_s: float = field(default=3.0, metadata={"help": "agent wait for its neighbours' parameters"})
    topology_timeout_s: float = field(default=2.0, metadata={"help": "agent wait for its round-k neighbours"})
    verdict_grace_s: float = field(default=0.5, metadata={
        "help": "after the round timeout, how long an agent still waits for a neighbour's verdict on their link"})
    symmetric_links: bool = field(default=True, metadata={
        "help": "use a link only if both ends got each other's parameters (keeps the network average)"})
    transport_loss: float = field(default=0.0, metadata={
        "help": "fault injection: an agent discards each neighbour's parameters with this probability"})
    start_timeout_s: float = field(default=120.0, metadata={
        "help": "how long a node waits for its peers at start-up and between episodes before giving up"})

    def validate(self) -> None:
        lease_s = self.lease_ms / 1000.0
        if self.round_timeout_s >= lease_s or self.topology_timeout_s >= lease_s:
            raise ValueError(f"round_timeout_s ({self.round_timeout_s}) and topology_timeout_s "
                             f"({self.topology_timeout_s}) must be below the lease ({lease_s} s)")
        for f in dataclasses.fields(self):
            if f.name.endswith("_timeout_s") and getattr(self, f.name) <= 0:
                raise ValueError(f"{f.name} must be > 0")


def _with_port(endpoint: str, port: int) -> str:
    """``tcp/10.0.0.2:0`` -> ``tcp/10.0.0.2:<port>`` (endpoint metadata after '#' is kept)."""
    locator, hash_, meta = endpoint.partition("#")
    head, _, _ = locator.rpartition(":")
    return f"{head}:{port}{hash_}{meta}"


def zenoh_config(net: NetConfig, *, is_rendezvous: bool, name: str = "", agent: int | None = None) -> zenoh.Config:
    ours: dict[str, Any] = {
        "mode": "peer",
        "scouting/multicast/enabled": net.multicast,
        "scouting/gossip/enabled": True,
        "transport/link/tx/lease": net.lease_ms,
        "transport/shared_memory/enabled": net.shared_memory,
        "connect/retry": {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2},
        # a put or reply that blocks on a frozen peer closes that link after this long (Zenoh's default is 5 s
        # per message), so no sender waits on a paused neighbour much past the round timeout
        "transport/link/tx/queue/congestion_control/block/wait_before_close":
            int(1e6 * min(net.round_timeout_s, net.lease_ms / 1000.0)),
    }
    if is_rendezvous:
        ours["listen/endpoints"] = [net.rendezvous]   # --listen is for the other roles on this host
        ours["connect/endpoints"] = list(net.connect)
    else:
        listen = list(net.listen) or [f"{net.rendezvous.split('/')[0]}/127.0.0.1:0"]   # same protocol (tcp, tls)
        if agent is not None and net.agent_port_base:
            listen = [_with_port(e, net.agent_port_base + agent) for e in listen]
        ours["listen/endpoints"] = listen
        ours["connect/endpoints"] = [net.rendezvous, *net.connect]
    if net.zenoh_config:
        conf = zenoh.Config.from_file(net.zenoh_config.replace("{name}", name))
        default = zenoh.Config()
        for key, value in ours.items():
            if conf.get_json(key) == default.get_json(key):
                conf.insert_json5(key, json.dumps(value))
            else:
                log.info("zenoh config file sets %s; keeping it", key)
        return conf
    conf = zenoh.Config()
    for key, value in ours.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(net: NetConfig, *, name: str, is_rendezvous: bool = False, agent: int | None = None) -> zenoh.Session:
    return zenoh.open(zenoh_config(net, is_rendezvous=is_rendezvous, name=name, agent=agent))


class Inbox:
    """A thread-safe queue fed by Zenoh callbacks. Callbacks only enqueue (a slow callback stalls the whole
    peer link); the process's main thread reads with a timeout and does the work."""

    def __init__(self) -> None:
        self._q: queue.Queue = queue.Queue()

    def push(self, tag: str):
        """A plain function that enqueues ``(tag, item)``."""
        def _cb(item: Any) -> None:
            self._q.put((tag, item))
        return _cb

    def callback(self, tag: str) -> zenoh.handlers.Callback:
        """A Zenoh handler that enqueues ``(tag, item)``, run directly on the Zenoh thread that received the
        sample (``indirect=False``: no hand-over to a separate Python thread, which cost a thread wake-up per
        message; safe because the callback only enqueues)."""
        return zenoh.handlers.Callback(self.push(tag), indirect=False)

    def get(self, timeout_s: float) -> tuple[str, Any] | None:
        try:
            return self._q.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            return None


class Deadline:
    def __init__(self, seconds: float):
        self.end = time.monotonic() + seconds

    def left(self) -> float:
        return max(0.0, self.end - time.monotonic())

    def expired(self) -> bool:
        return time.monotonic() >= self.end


BLOCK = zenoh.CongestionControl.BLOCK
DROP = zenoh.CongestionControl.DROP


def exit_process(status: int) -> None:
    """End a process main quickly once its sessions are closed and its files written: run the atexit handlers,
    flush, shut logging down, and ``os._exit``. Interpreter finalization of torch and Zenoh costs ~0.5 s of CPU
    per process, which at N = 10 on two cores delays the swarm's exit by seconds."""
    import atexit
    import logging
    import os
    import sys
    atexit._run_exitfuncs()   # what the process registered to run at exit (e.g. bench/probe.py's dump) still runs
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    logging.shutdown()
    os._exit(status)
