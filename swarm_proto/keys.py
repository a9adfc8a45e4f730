"""Every Zenoh key expression of the system, built and parsed in one place.

Grammar (``<run>`` is the run id, ``<i>``/``<j>`` agent indices, ``<k>`` a consensus round)::

    dpdac/<run>/env/step                      env server -> all   Step: global obs of step t, joint action a_{t-1}
    dpdac/<run>/env/control                   env server -> all   Control: "stop" at the end of the run
    dpdac/<run>/env/spec                      agent -> env        queryable; answered with Ack: the task's spec
    dpdac/<run>/env/ready/<i>                 agent i -> env      queryable; Ready(e) answered with Ack
    dpdac/<run>/agent/<i>/reward              env server -> i     Reward: (r_i, c_i) of step t, agent i only
    dpdac/<run>/agent/<i>/action              agent i -> env      Action: a_i of step t
    dpdac/<run>/agent/<i>/params/<j>          queryable of i      Params of round k for j, answered only if j is
                                              a round-k neighbour; selector parameter round=<k>
    dpdac/<run>/agent/<i>/verdict/<j>         agent j -> i        Verdict: did j get i's round-k parameters
    dpdac/<run>/topology/round/<k>/agent/<i>  queryable           Neighbours of i in round k and Metropolis weights (52)
    dpdac/<run>/alive/<role>[/<i>]            liveliness tokens   role in {env, topology, agent}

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


def env_step(run_id: str) -> str:
    return f"{_base(run_id)}/env/step"


def env_control(run_id: str) -> str:
    return f"{_base(run_id)}/env/control"


def env_spec(run_id: str) -> str:
    return f"{_base(run_id)}/env/spec"


def env_ready(run_id: str, agent: int | str) -> str:
    """``agent`` "*" gives the queryable's key."""
    return f"{_base(run_id)}/env/ready/{agent}"


def agent_reward(run_id: str, agent: int) -> str:
    return f"{_base(run_id)}/agent/{agent}/reward"


def agent_action(run_id: str, agent: int) -> str:
    return f"{_base(run_id)}/agent/{agent}/action"


def all_agent_actions(run_id: str) -> str:
    return f"{_base(run_id)}/agent/*/action"


def agent_params(run_id: str, owner: int | str, requester: int | str) -> str:
    """``requester`` "*" gives the owner's queryable key."""
    return f"{_base(run_id)}/agent/{owner}/params/{requester}"


def agent_verdict(run_id: str, to: int | str, sender: int | str) -> str:
    """``sender`` "*" gives the receiver's subscription key."""
    return f"{_base(run_id)}/agent/{to}/verdict/{sender}"


def params_selector(run_id: str, owner: int, round_k: int, requester: int) -> str:
    return f"{agent_params(run_id, owner, requester)}?round={round_k}"


def topology_round(run_id: str, round_k: int, agent: int) -> str:
    return f"{_base(run_id)}/topology/round/{round_k}/agent/{agent}"


def topology_all(run_id: str) -> str:
    return f"{_base(run_id)}/topology/round/*/agent/*"


def alive(run_id: str, role: str, index: int | None = None) -> str:
    key = f"{_base(run_id)}/alive/{role}"
    return key if index is None else f"{key}/{index}"


def alive_agents(run_id: str) -> str:
    return f"{_base(run_id)}/alive/agent/*"


def parse_agent_key(run_id: str, key: str, leaf: str) -> int:
    """The agent index in ``dpdac/<run>/agent/<i>/<leaf>``; ValueError if the key has another shape."""
    head = f"{_base(run_id)}/agent/"
    if not key.startswith(head) or not key.endswith("/" + leaf):
        raise ValueError(f"not an agent {leaf} key: {key!r}")
    index = key[len(head):-len(leaf) - 1]
    if not _INDEX.fullmatch(index):
        raise ValueError(f"bad agent index in key {key!r}")
    return int(index)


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


def parse_ready_key(run_id: str, key: str) -> int:
    head = f"{_base(run_id)}/env/ready/"
    if not key.startswith(head) or not _INDEX.fullmatch(key[len(head):]):
        raise ValueError(f"not a ready key: {key!r}")
    return int(key[len(head):])


def parse_selector_params(text: str) -> dict[str, str]:
    """``round=3;from=2`` (or with '&') -> {'round': '3', 'from': '2'}."""
    out: dict[str, str] = {}
    for part in re.split(r"[;&]", text):
        if part:
            name, _, value = part.partition("=")
            out[name] = value
    return out
