"""Transport settings and timeouts of every process (pure: no Zenoh here), and the deadline every wait runs on."""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field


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
    shared_memory: bool = field(default=True, metadata={
        "help": "push parameters through Zenoh shared memory between processes on one host (one copy into a shared "
                "buffer per round, then a reference per neighbour: the N = 10 round took 0.7x the time of plain "
                "TCP pushes, docs/performance.md); turn it off for network namespaces, which share /dev/shm"})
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
    poison_agents: tuple[int, ...] = field(default=(), metadata={
        "help": "red-team fault injection: these agents serve poisoned parameters to their neighbours in every round "
                "(λ = λ_max, every other group pushed --poison-scale times its own norm away in a random direction), "
                "while they act, learn and mix honestly themselves; to measure --robust-clip and --max-param-distance"})
    poison_scale: float = field(default=10.0, metadata={
        "help": "how far a poisoning agent pushes each served group: ||x' - x|| = scale * ||x||"})
    start_timeout_s: float = field(default=120.0, metadata={
        "help": "how long a node waits for its peers at start-up and between episodes before giving up"})

    def validate(self) -> None:
        lease_s = self.lease_ms / 1000.0
        if self.round_timeout_s >= lease_s or self.topology_timeout_s >= lease_s:
            raise ValueError(f"round_timeout_s ({self.round_timeout_s}) and topology_timeout_s "
                             f"({self.topology_timeout_s}) must be below the lease ({lease_s} s)")
        if any(i < 0 for i in self.poison_agents) or not 0 <= self.poison_scale < float("inf"):
            raise ValueError("poison_agents must be agent indices and 0 <= poison_scale < inf")
        for f in dataclasses.fields(self):
            if f.name.endswith("_timeout_s") and getattr(self, f.name) <= 0:
                raise ValueError(f"{f.name} must be > 0")


class Deadline:
    """A point in time ``seconds`` from now on the monotonic clock."""

    def __init__(self, seconds: float):
        self.end = time.monotonic() + seconds

    def left(self) -> float:
        return max(0.0, self.end - time.monotonic())

    def expired(self) -> bool:
        return time.monotonic() >= self.end
