"""The messages of the system: one frozen dataclass per message type, its wire name (``TYPE``) and the kind of each
body field (``FIELDS``), which the decoder checks. Pure data: the codec is ``messages``, the fixed binary layout of
the per-step messages ``frames``."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

SCHEMA_VERSION = 3   # 2: per-agent Step with the agent's reward and cost; no Reward message. 3: Step and Action frames


# --- field kinds -------------------------------------------------------------------------------------------
INT, FLOAT, BOOL, STR, ARRAY, OPT_ARRAY, ARRAY_DICT, FLOAT_DICT, INT_LIST = (
    "int", "float", "bool", "str", "array", "opt_array", "array_dict", "float_dict", "int_list")


@dataclass(frozen=True)
class Step:
    """Env server -> agent i, every step, on agent i's own key: the global observation of step ``t`` of ``episode``
    (N×D), the joint action a_{t-1} that led to it (None at t = 0) and agent i's own ``reward`` and ``cost`` for
    that transition (0 at t = 0; no other agent's reward travels to i). ``done`` marks the last observation of the
    episode; ``terminated`` says whether it is a true terminal state (no bootstrap) rather than a time limit."""

    TYPE: ClassVar[str] = "step"
    FIELDS: ClassVar[dict] = {"episode": INT, "t": INT, "obs": ARRAY, "joint_action": OPT_ARRAY,
                              "reward": FLOAT, "cost": FLOAT, "done": BOOL, "terminated": BOOL}
    episode: int
    t: int
    obs: np.ndarray
    joint_action: np.ndarray | None
    reward: float
    cost: float
    done: bool
    terminated: bool


@dataclass(frozen=True)
class Action:
    """Agent i -> env server: its action for step ``t`` of ``episode``."""

    TYPE: ClassVar[str] = "action"
    FIELDS: ClassVar[dict] = {"episode": INT, "t": INT, "action": ARRAY}
    episode: int
    t: int
    action: np.ndarray


@dataclass(frozen=True)
class Ready:
    """Agent i -> env server (a put on env/ready/<i>; repeated while it waits, so a lost one costs nothing): ready to start ``episode``. ``stats`` are scalar
    training figures of the iteration just finished; ``digest`` a fixed linear sketch of the consensus
    parameters, from which a monitor estimates disagreement without ever holding parameters."""

    TYPE: ClassVar[str] = "ready"
    FIELDS: ClassVar[dict] = {"episode": INT, "stats": FLOAT_DICT, "digest": ARRAY}
    episode: int
    stats: dict
    digest: np.ndarray


@dataclass(frozen=True)
class Ack:
    """Env server -> agent: reply to a spec query, with the episode the server will start next and the spec of the served task (agents size their networks from it, so any ParallelEnv can be served).
    A spec reply also carries, in ``settings``, the env server's shared settings as JSON (config.json without
    the per-host ones): a joining agent whose own differ names them and stops."""

    TYPE: ClassVar[str] = "ack"
    FIELDS: ClassVar[dict] = {"episode": INT, "n_agents": INT, "obs_dim": INT, "act_dim": INT, "n_actions": INT,
                              "settings": STR}
    episode: int
    n_agents: int
    obs_dim: int
    act_dim: int
    n_actions: int = 0   # > 0: discrete actions, sent as a 1-element array holding the index
    settings: str = ""


@dataclass(frozen=True)
class Params:
    """Agent j -> its round-k neighbour i (pushed to i's key): the consensus parameters (ω^r, ω^c, θ, λ) as flat float32 vectors."""

    TYPE: ClassVar[str] = "params"
    FIELDS: ClassVar[dict] = {"round": INT, "tensors": ARRAY_DICT}
    round: int
    tensors: dict


@dataclass(frozen=True)
class Neighbours:
    """Topology service -> agent i: its neighbours in round k and the Metropolis weights (52)."""

    TYPE: ClassVar[str] = "neighbours"
    FIELDS: ClassVar[dict] = {"round": INT, "agent": INT, "neighbours": INT_LIST, "weights": ARRAY,
                              "self_weight": FLOAT}
    round: int
    agent: int
    neighbours: list
    weights: np.ndarray
    self_weight: float


@dataclass(frozen=True)
class Verdict:
    """Agent i -> its round-k neighbour j: whether i got j's round-k parameters. A link is used in the mix only
    if both ends got each other's, so both ends drop a failed link and the network average is preserved."""

    TYPE: ClassVar[str] = "verdict"
    FIELDS: ClassVar[dict] = {"round": INT, "got": BOOL}
    round: int
    got: bool


@dataclass(frozen=True)
class Control:
    """Env server -> every agent and the topology service: ``stop`` once the last episode's barrier has passed."""

    TYPE: ClassVar[str] = "control"
    FIELDS: ClassVar[dict] = {"command": STR, "episode": INT}
    command: str
    episode: int


@dataclass(frozen=True)
class Stats:
    """A process -> whoever listens on its monitor key (the live monitor, ``python -m monitor``), once per episode:
    figures it has already computed (an agent's CSV row, the env server's metrics row) and no parameters.
    ``values``: the numeric columns; ``neighbours``, ``arrived``, ``received_from``, ``sent_to``: an agent's round-k
    links (whose parameters arrived, and which of those it mixed after the verdicts; empty for the other roles);
    ``host`` and ``pid`` name the process. Put with DROP congestion control, and only while a subscriber matches."""

    TYPE: ClassVar[str] = "stats"
    FIELDS: ClassVar[dict] = {"episode": INT, "values": FLOAT_DICT, "neighbours": INT_LIST, "arrived": INT_LIST,
                              "received_from": INT_LIST, "sent_to": INT_LIST, "host": STR, "pid": INT}
    episode: int
    values: dict
    neighbours: list
    arrived: list
    received_from: list
    sent_to: list
    host: str
    pid: int


MESSAGE_TYPES = {cls.TYPE: cls for cls in (Step, Action, Ready, Ack, Params, Neighbours, Verdict, Control, Stats)}
