"""Faults as data: one list of fault kinds shared by the launcher (which injects them) and the tests.

Graph- and transport-level link failures are rates applied every round by the topology service and the agents
(``--link-failure-rate``, ``--transport-loss``). Process faults are scheduled by episode and carried out by the
launcher: ``--fault kill_agent:agent=1,at=10,restart_after=2`` or ``--fault pause_agent:agent=2,at=5,for=4``.
``random_schedule`` draws a seeded schedule of process faults. The ``crash_*`` kinds are not injected: the
launcher's supervision records with them a child that died unplanned, and its restart (``--max-restarts``).
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class FaultKind(str, enum.Enum):
    LINK_FAILURE = "link_failure"        # topology drops each chosen link with a probability (graph level)
    TRANSPORT_LOSS = "transport_loss"    # an agent discards a neighbour's parameters with a probability
    KILL_AGENT = "kill_agent"            # SIGKILL an agent at an episode, restart it after a delay
    PAUSE_AGENT = "pause_agent"          # SIGSTOP an agent at an episode, SIGCONT after a duration
    KILL_ENV = "kill_env"                # SIGKILL the env server, restart it after a delay
    KILL_TOPOLOGY = "kill_topology"      # SIGKILL the topology service, restart it after a delay
    CRASH_AGENT = "crash_agent"          # an agent (or the central learner) died unplanned; recorded, never injected
    CRASH_ENV = "crash_env"              # the env server died unplanned
    CRASH_TOPOLOGY = "crash_topology"    # the topology service died unplanned


PROCESS_FAULTS = (FaultKind.KILL_AGENT, FaultKind.PAUSE_AGENT, FaultKind.KILL_ENV, FaultKind.KILL_TOPOLOGY)
RATE_FAULTS = (FaultKind.LINK_FAILURE, FaultKind.TRANSPORT_LOSS)


def crash_kind(process: str) -> FaultKind:
    """The kind that records an unplanned death of the launcher's child ``process`` (agent_3, env_server, ...)."""
    return {"env_server": FaultKind.CRASH_ENV, "topology": FaultKind.CRASH_TOPOLOGY}.get(process,
                                                                                          FaultKind.CRASH_AGENT)


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    at_episode: int = 0
    agent: int = -1           # the target of agent faults
    seconds: float = 1.0      # restart delay (kills) or pause length (pause)

    def target(self) -> str:
        if self.kind in (FaultKind.KILL_AGENT, FaultKind.PAUSE_AGENT):
            return f"agent_{self.agent}"
        return "env_server" if self.kind is FaultKind.KILL_ENV else "topology"


def parse_fault(text: str, n_agents: int) -> Fault:
    """``kind:key=value,...`` with keys agent, at, restart_after (kills) or for (pause)."""
    kind_text, _, rest = text.partition(":")
    try:
        kind = FaultKind(kind_text)
    except ValueError:
        raise ValueError(f"unknown fault {kind_text!r}; process faults: "
                         f"{', '.join(k.value for k in PROCESS_FAULTS)}") from None
    if kind not in PROCESS_FAULTS + RATE_FAULTS:
        raise ValueError(f"{kind.value} is recorded by the launcher when a process dies unplanned; it cannot be "
                         f"scheduled (use kill_agent, kill_env or kill_topology)")
    if kind not in PROCESS_FAULTS:
        raise ValueError(f"{kind.value} is a rate: use --{kind.value.replace('_', '-')}"
                         f"{'-rate' if kind is FaultKind.LINK_FAILURE else ''}")
    values: dict[str, str] = {}
    for part in filter(None, rest.split(",")):
        name, eq, value = part.partition("=")
        if not eq:
            raise ValueError(f"fault argument {part!r} is not name=value")
        values[name] = value
    allowed = {"at", "agent", "restart_after" if kind is not FaultKind.PAUSE_AGENT else "for"}
    if set(values) - allowed:
        raise ValueError(f"{kind.value} takes {', '.join(sorted(allowed))}, not {', '.join(sorted(set(values) - allowed))}")
    try:
        at = int(values.get("at", 0))
        agent = int(values.get("agent", -1))
        seconds = float(values.get("restart_after", values.get("for", 1.0)))
    except ValueError as err:
        raise ValueError(f"bad fault {text!r}: {err}") from None
    needs_agent = kind in (FaultKind.KILL_AGENT, FaultKind.PAUSE_AGENT)
    if needs_agent and not 0 <= agent < n_agents:
        raise ValueError(f"{kind.value} needs agent=<0..{n_agents - 1}>")
    if at < 0 or seconds < 0:
        raise ValueError(f"bad fault {text!r}: at and durations must be >= 0")
    return Fault(kind, at, agent if needs_agent else -1, seconds)


def random_schedule(count: int, episodes: int, n_agents: int, seed: int, seconds: float = 2.0) -> list[Fault]:
    """``count`` process faults at distinct random episodes in the middle 80% of the run."""
    rng = np.random.default_rng([seed, 4242])
    lo, hi = max(1, episodes // 10), max(2, episodes * 9 // 10)
    at = np.sort(rng.choice(np.arange(lo, hi), size=min(count, hi - lo), replace=False))
    kinds = rng.choice(len(PROCESS_FAULTS), size=len(at))
    return [Fault(PROCESS_FAULTS[k], int(e), int(rng.integers(n_agents)) if PROCESS_FAULTS[k] in
                  (FaultKind.KILL_AGENT, FaultKind.PAUSE_AGENT) else -1, seconds) for e, k in zip(at, kinds)]
