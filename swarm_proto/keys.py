"""Every Zenoh key expression of the system, built and parsed in one place.

Grammar (``<run>`` is the run id, ``<i>``/``<j>`` agent indices, ``<k>`` a consensus round)::

    dpdac/<run>/agent/<i>/step                env server -> i     Step: global obs of step t, joint action a_{t-1}, and
                                              agent i's own (r_i, c_i): the one message agent i gets per step
    dpdac/<run>/agent/<i>/params/<j>          agent j -> i        Params of round k, pushed to round-k neighbours only
    dpdac/<run>/agent/<i>/verdict/<j>         agent j -> i        Verdict: did j get i's round-k parameters
    dpdac/<run>/agent/<i>/control             env server -> i     Control: "stop" at the end of the run (one put on
                                              agent/*/control reaches every agent)
    dpdac/<run>/agent/<i>/wake                agent i -> itself   doorbell of its mailbox (payload ignored)
    dpdac/<run>/env/action/<i>                agent i -> env      Action: a_i of step t
    dpdac/<run>/env/ready/<i>                 agent i -> env      Ready(e): ready to start episode e
    dpdac/<run>/env/wake                      env -> itself       doorbell of its mailbox
    dpdac/<run>/env/spec                      agent -> env        queryable; answered with Ack: the task's spec
    dpdac/<run>/topology/round/<k>/agent/<i>  queryable           Neighbours of i in round k and Metropolis weights (52)
    dpdac/<run>/topology/control              env -> topology     Control: "stop"
    dpdac/<run>/alive/<role>[/<i>]            liveliness tokens   role in {env, topology, agent}
    dpdac/<run>/monitor/<role>[/<i>]          process -> monitor  Stats: the figures of the episode just logged (env,
                                              agent i) or the topology service's counters; no parameters

Everything addressed to a process lies under one key expression of its own (``agent_inbox``, ``env_inbox``), so
it receives all of it through one subscriber (``swarm_transport.Mailbox``).

The sender of every message that names one is the last chunk of its key (actions, ready reports, parameter
queries, verdicts), so an access-control list can tie it to the sender's certificate, and receivers check that
the key's index and the message's sender agree. No other module writes a key string; they call the functions
below.
"""
from __future__ import annotations

import re

PREFIX = "dpdac"
_RUN_ID = re.compile(r"[A-Za-z0-9_\-.]{1,64}")
_INDEX = re.compile(r"0|[1-9][0-9]{0,8}")  # canonical decimal, ASCII only


def check_run_id(run_id: str) -> str:
    """Run ids become key chunks: no '/', '*', '$', '?', '#' or spaces."""
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id):
        raise ValueError(f"invalid run id {run_id!r}: use 1-64 of [A-Za-z0-9_-.]")
    return run_id


def _base(run_id: str) -> str:
    return f"{PREFIX}/{run_id}"


def run_all(run_id: str) -> str:
    """Every key of the run."""
    return f"{_base(run_id)}/**"


def head(run_id: str, part: str) -> str:
    """``dpdac/<run>/<part>/``: what every key of one part of the run (env, agent, alive, ...) starts with, for a
    receiver that sorts its samples by the chunks after it."""
    return f"{_base(run_id)}/{part}/"


def env_inbox(run_id: str) -> str:
    """Everything the env server receives as samples: actions, ready reports, its doorbell."""
    return f"{_base(run_id)}/env/**"


def env_wake(run_id: str) -> str:
    return f"{_base(run_id)}/env/wake"


def env_spec(run_id: str) -> str:
    return f"{_base(run_id)}/env/spec"


def env_ready(run_id: str, agent: int | str) -> str:
    return f"{_base(run_id)}/env/ready/{agent}"


def env_action(run_id: str, agent: int | str) -> str:
    return f"{_base(run_id)}/env/action/{agent}"


def agent_inbox(run_id: str, agent: int | str) -> str:
    """Everything agent ``agent`` receives as samples ("*": every agent's, the central learner's inbox)."""
    return f"{_base(run_id)}/agent/{agent}/**"


def agent_wake(run_id: str, name: int | str) -> str:
    """``name``: the agent index, or "central" (inside ``agent_inbox(run, "*")``)."""
    return f"{_base(run_id)}/agent/{name}/wake"


def agent_step(run_id: str, agent: int | str) -> str:
    return f"{_base(run_id)}/agent/{agent}/step"


def agent_control(run_id: str, agent: int | str) -> str:
    """``agent`` "*": one put reaches every agent."""
    return f"{_base(run_id)}/agent/{agent}/control"


def agent_params(run_id: str, to: int | str, sender: int | str) -> str:
    """Where ``sender`` pushes its round-k parameters for its neighbour ``to``."""
    return f"{_base(run_id)}/agent/{to}/params/{sender}"


def agent_verdict(run_id: str, to: int | str, sender: int | str) -> str:
    return f"{_base(run_id)}/agent/{to}/verdict/{sender}"


def topology_control(run_id: str) -> str:
    return f"{_base(run_id)}/topology/control"


def topology_round(run_id: str, round_k: int, agent: int) -> str:
    return f"{_base(run_id)}/topology/round/{round_k}/agent/{agent}"


def topology_all(run_id: str) -> str:
    return f"{_base(run_id)}/topology/round/*/agent/*"


def alive(run_id: str, role: str, index: int | None = None) -> str:
    key = f"{_base(run_id)}/alive/{role}"
    return key if index is None else f"{key}/{index}"


def alive_all(run_id: str) -> str:
    return f"{_base(run_id)}/alive/**"


def alive_agents(run_id: str) -> str:
    return f"{_base(run_id)}/alive/agent/*"


def monitor(run_id: str, role: str, index: int | None = None) -> str:
    """Where a process puts its statistics for the live monitor: role env, topology or agent (with its index)."""
    key = f"{_base(run_id)}/monitor/{role}"
    return key if index is None else f"{key}/{index}"


def monitor_all(run_id: str) -> str:
    """What the monitor subscribes to (and nothing else of the run but liveliness)."""
    return f"{_base(run_id)}/monitor/**"


def parse_monitor_key(run_id: str, key: str) -> tuple[str, int | None]:
    """(role, index) of a monitor key: ("env", None), ("topology", None) or ("agent", i); ValueError otherwise."""
    m = re.fullmatch(re.escape(_base(run_id)) + rf"/monitor/(?:(env|topology)|agent/({_INDEX.pattern}))", key)
    if not m:
        raise ValueError(f"not a monitor key: {key!r}")
    return ("agent", int(m.group(2))) if m.group(2) is not None else (m.group(1), None)


def parse_agent_key(run_id: str, key: str, leaf: str) -> int:
    """The agent index in ``dpdac/<run>/agent/<i>/<leaf>``; ValueError if the key has another shape."""
    head = f"{_base(run_id)}/agent/"
    if not key.startswith(head) or not key.endswith("/" + leaf):
        raise ValueError(f"not an agent {leaf} key: {key!r}")
    index = key[len(head):-len(leaf) - 1]
    if not _INDEX.fullmatch(index):
        raise ValueError(f"bad agent index in key {key!r}")
    return int(index)


def parse_env_key(run_id: str, key: str, leaf: str) -> int:
    """The sender index in ``dpdac/<run>/env/<leaf>/<i>`` (leaf: action or ready); ValueError otherwise."""
    head = f"{_base(run_id)}/env/{leaf}/"
    if not key.startswith(head) or not _INDEX.fullmatch(key[len(head):]):
        raise ValueError(f"not an env {leaf} key: {key!r}")
    return int(key[len(head):])


def parse_alive_agent(run_id: str, key: str) -> int:
    head = f"{_base(run_id)}/alive/agent/"
    if not key.startswith(head) or not _INDEX.fullmatch(key[len(head):]):
        raise ValueError(f"not an agent liveliness key: {key!r}")
    return int(key[len(head):])


def parse_topology_key(run_id: str, key: str) -> tuple[int, int]:
    """(round, agent) of a topology query key."""
    m = re.fullmatch(re.escape(_base(run_id)) + rf"/topology/round/({_INDEX.pattern})/agent/({_INDEX.pattern})", key)
    if not m:
        raise ValueError(f"not a topology key: {key!r}")
    return int(m.group(1)), int(m.group(2))


def parse_pair_key(run_id: str, key: str, leaf: str) -> tuple[int, int]:
    """(i, j) of ``dpdac/<run>/agent/<i>/<leaf>/<j>`` (leaf: params or verdict)."""
    m = re.fullmatch(re.escape(_base(run_id)) + rf"/agent/({_INDEX.pattern})/{leaf}/({_INDEX.pattern})", key)
    if not m:
        raise ValueError(f"not an agent {leaf} key: {key!r}")
    return int(m.group(1)), int(m.group(2))
