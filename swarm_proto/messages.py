"""Every message of the system, its msgpack encoding and its validation.

A message travels as a msgpack map ``{"v": SCHEMA_VERSION, "type": <name>, "run": <run id>, "src": <sender>,
"body": {...}}``. numpy arrays travel as msgpack extension type 1 holding ``[dtype, shape, raw bytes]``
(little-endian, C order), never as lists of floats.

``decode`` checks, in this order, and raises :class:`ProtocolError` with a :class:`Reject` reason:
size cap, msgpack structure, schema version, message type, run id, sender, body fields (names and types),
array dtypes and shapes, finiteness of every float. Checks that need context the decoder does not have
(the expected step, round or obs shape) are made by the receiver with :func:`check_shape` and friends,
raising the same error type so every rejection is counted the same way.
"""
from __future__ import annotations

import enum
import logging
import math
import struct
import threading
from collections import Counter
from dataclasses import dataclass
from typing import Any, ClassVar

import msgpack
import numpy as np

SCHEMA_VERSION = 3   # 2: per-agent Step with the agent's reward and cost; no Reward message. 3: Step and Action frames
MAX_MESSAGE_BYTES = 64 * 1024 * 1024
ARRAY_EXT = 1
_DTYPES = {"<f4", "<f8", "<i4", "<i8", "|u1", "|b1"}
_NP_DTYPES = {name: np.dtype(name) for name in _DTYPES}

log = logging.getLogger(__name__)


class Reject(str, enum.Enum):
    """Why a received message was dropped. Every value is counted per process and shown in its metrics."""

    TOO_LARGE = "too_large"            # payload above the size cap
    DECODE = "decode"                  # not msgpack, or not an envelope map
    SCHEMA_VERSION = "schema_version"  # sent by another protocol version
    MSG_TYPE = "msg_type"              # unknown type, or not the type this key carries
    RUN_ID = "run_id"                  # belongs to another run
    SENDER = "sender"                  # sender missing, or not the one the key names
    FIELD = "field"                    # body field missing, unexpected, or of the wrong type
    DTYPE = "dtype"                    # array dtype not allowed, or not the expected one
    SHAPE = "shape"                    # array bytes do not match its shape, or shape not the expected one
    NON_FINITE = "non_finite"          # NaN or Inf in a float field or array
    STALE = "stale"                    # an old episode, step or round
    FUTURE = "future"                  # an episode, step or round this receiver cannot be at yet (or the run has not)
    RANGE = "range"                    # a value outside what it can be (λ outside [0, λ_max], an unknown stat, ...)
    DUPLICATE = "duplicate"            # already received for this step or round
    NOT_NEIGHBOUR = "not_neighbour"    # parameters pushed by an agent that is not a round-k neighbour
    NORM = "norm"                      # parameters with an absurd norm (treated as a failed link)
    FAR = "far"                        # parameters too far from the receiver's own (--max-param-distance)
    TIMEOUT = "timeout"                # an awaited message did not come in time (counted, not a decode error)


class ProtocolError(Exception):
    def __init__(self, reason: Reject, detail: str = ""):
        super().__init__(f"{reason.value}: {detail}" if detail else reason.value)
        self.reason = reason
        self.detail = detail


class RejectCounter:
    """Counts rejections per reason and logs the first few of each, so a flood cannot flood the log."""

    def __init__(self, where: str, log_first: int = 5):
        self.where = where
        self.counts: Counter[str] = Counter()
        self._log_first = log_first

    def add(self, err: ProtocolError, key: str = "") -> None:
        self.counts[err.reason.value] += 1
        if self.counts[err.reason.value] <= self._log_first:
            log.warning("%s rejected a message on %s: %s", self.where, key or "?", err)

    def total(self) -> int:
        return sum(self.counts.values())

    def as_dict(self) -> dict[str, int]:
        return {f"rejected_{r.value}": self.counts.get(r.value, 0) for r in Reject}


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


# --- encoding ------------------------------------------------------------------------------------------------
def packed_array(obj: np.ndarray) -> msgpack.ExtType:
    """An array as it travels (extension type 1). A message field may hold one instead of the array, so that an array
    sent in many messages (the observation of a step, in each agent's Step) is packed once."""
    arr = obj if obj.flags.c_contiguous else obj.copy(order="C")  # (ascontiguousarray makes 0-d 1-d)
    dtype = arr.dtype.newbyteorder("<") if arr.dtype.byteorder == ">" else arr.dtype
    arr = arr.astype(dtype, copy=False)
    if arr.dtype.str not in _DTYPES:
        raise TypeError(f"dtype {arr.dtype} cannot be sent")
    return msgpack.ExtType(ARRAY_EXT, msgpack.packb([arr.dtype.str, list(arr.shape), arr.tobytes()]))


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return packed_array(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    raise TypeError(f"cannot encode {type(obj).__name__}")


_packers = threading.local()   # a Packer per thread: reusing one is ~2x faster than packb for small messages


def encode(msg: Any, run_id: str, src: str | int) -> bytes:
    """The message as it travels: a fixed-layout frame for a Step, an Action or a Params that one can hold (float32 arrays,
    a sender that is an agent index, "env" or "topology"), the msgpack envelope otherwise."""
    framed = _frame(msg, run_id, src)
    if framed is not None:
        return framed
    packer = getattr(_packers, "packer", None)
    if packer is None:
        packer = _packers.packer = msgpack.Packer(default=_pack_default, use_bin_type=True)
    body = {name: getattr(msg, name) for name in msg.FIELDS}
    return packer.pack({"v": SCHEMA_VERSION, "type": msg.TYPE, "run": run_id, "src": src, "body": body})


def _ext_hook(code: int, data: bytes) -> Any:
    if code != ARRAY_EXT:
        raise ProtocolError(Reject.DECODE, f"unknown extension type {code}")
    try:
        dtype, shape, raw = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # noqa: BLE001 - any msgpack failure is a decode reject
        raise ProtocolError(Reject.DECODE, f"bad array extension ({exc})") from None
    if not isinstance(dtype, str) or dtype not in _DTYPES:
        raise ProtocolError(Reject.DTYPE, f"array dtype {dtype!r} not allowed")
    if (not isinstance(shape, list) or len(shape) > 8
            or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s for s in shape)):
        raise ProtocolError(Reject.SHAPE, f"bad array shape {shape!r}")
    if not isinstance(raw, bytes):
        raise ProtocolError(Reject.DECODE, "array data is not bytes")
    dt = _NP_DTYPES[dtype]
    if math.prod(shape) * dt.itemsize != len(raw):
        raise ProtocolError(Reject.SHAPE, f"{len(raw)} bytes do not fill shape {shape} of {dtype}")
    return np.frombuffer(raw, dtype=dt).reshape(shape)


def _bad(name: str, what: str) -> ProtocolError:
    return ProtocolError(Reject.FIELD, f"field {name!r} {what}")


def _check_field(name: str, kind: str, value: Any) -> Any:
    bad = lambda what: _bad(name, what)   # noqa: E731 - only built on the way to an error
    if kind == INT:
        if not isinstance(value, int) or isinstance(value, bool):
            raise bad("is not an int")
    elif kind == FLOAT:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("is not a number")
        if not math.isfinite(value):
            raise ProtocolError(Reject.NON_FINITE, f"field {name!r} is {value}")
        value = float(value)
    elif kind == BOOL:
        if not isinstance(value, bool):
            raise bad("is not a bool")
    elif kind == STR:
        if not isinstance(value, str):
            raise bad("is not a string")
    elif kind in (ARRAY, OPT_ARRAY):
        if value is None and kind == OPT_ARRAY:
            return None
        if not isinstance(value, np.ndarray):
            raise bad("is not an array")
        check_finite(value, name)
    elif kind == ARRAY_DICT:
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise bad("is not a map of arrays")
        for k, arr in value.items():
            if not isinstance(arr, np.ndarray):
                raise bad(f"entry {k!r} is not an array")
            check_finite(arr, f"{name}.{k}")
    elif kind == FLOAT_DICT:
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise bad("is not a map of numbers")
        value = {k: _check_field(f"{name}.{k}", FLOAT, v) for k, v in value.items()}
    elif kind == INT_LIST:
        if not isinstance(value, list) or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            raise bad("is not a list of ints")
    return value


_ENVELOPE = frozenset(("v", "type", "run", "src", "body"))
_ENVELOPE_TYPES = (("v", (int,), Reject.SCHEMA_VERSION), ("type", (str,), Reject.MSG_TYPE),
                   ("run", (str,), Reject.RUN_ID), ("src", (int, str), Reject.SENDER))


def decode(payload: bytes, expect: type, run_id: str, src: str | int) -> Any:
    """Decode one message of type ``expect`` for run ``run_id``, sent by ``src``."""
    msg, sender = decode_any_sender(payload, expect, run_id)
    if sender != src or type(sender) is not type(src):
        raise ProtocolError(Reject.SENDER, f"sender {sender!r}, expected {src!r}")
    return msg


def decode_any_sender(payload: bytes, expect: type, run_id: str) -> tuple[Any, Any]:
    """Decode one message of type ``expect`` for run ``run_id``; returns it with its sender, unchecked."""
    if len(payload) > MAX_MESSAGE_BYTES:
        raise ProtocolError(Reject.TOO_LARGE, f"{len(payload)} bytes > cap {MAX_MESSAGE_BYTES}")
    if payload[:3] == FRAME_MAGIC:
        return _unframe(payload, expect, run_id)
    try:
        envelope = msgpack.unpackb(payload, raw=False, ext_hook=_ext_hook, strict_map_key=True)
    except ProtocolError:
        raise
    except Exception as exc:  # noqa: BLE001 - every msgpack failure becomes a decode reject
        raise ProtocolError(Reject.DECODE, f"not msgpack ({type(exc).__name__})") from None
    if type(envelope) is not dict or envelope.keys() != _ENVELOPE:
        raise ProtocolError(Reject.DECODE, "not a message envelope (exactly v, type, run, src and body)")
    for name, kinds, reason in _ENVELOPE_TYPES:
        if type(envelope[name]) not in kinds:  # exact types: no bools, no arrays, nothing that compares oddly
            raise ProtocolError(reason, f"envelope field {name!r} is a {type(envelope[name]).__name__}")
    if envelope["v"] != SCHEMA_VERSION:
        raise ProtocolError(Reject.SCHEMA_VERSION, f"version {envelope['v']!r}, expected {SCHEMA_VERSION}")
    if envelope["type"] != expect.TYPE:
        raise ProtocolError(Reject.MSG_TYPE, f"type {envelope['type']!r}, expected {expect.TYPE!r}")
    if envelope["run"] != run_id:
        raise ProtocolError(Reject.RUN_ID, f"run {envelope['run']!r}")
    body = envelope["body"]
    if type(body) is not dict or body.keys() != expect.FIELDS.keys():
        got = sorted(body) if isinstance(body, dict) else type(body).__name__
        raise ProtocolError(Reject.FIELD, f"body fields {got}, expected {sorted(expect.FIELDS)}")
    msg = expect(**{name: _check_field(name, kind, body[name]) for name, kind in expect.FIELDS.items()})
    return msg, envelope["src"]


# --- frames: the fixed layout of the two messages of every step ---------------------------------------------
# A Step, an Action or a Params is sent as a frame: a header, the run id, then fixed-size fields and raw float32 data, all
# little-endian. Decoding one is a few struct and frombuffer calls instead of a generic msgpack walk (~8x less
# CPU for a Step at N = 10); the receiver checks exactly what it checks for an envelope, with the same reasons.
# The msgpack envelope of the same message is still accepted (for arrays of other dtypes, and for clients that
# only speak msgpack): the first bytes tell the two apart, since an envelope starts with a msgpack map marker.
#
#   header   magic b"DPF" | kind u8 (b"S" Step, b"A" Action) | version u8 | run id length u8 | run id (UTF-8)
#   Step     src i32 | episode i64 | t i64 | flags u8 (1 done, 2 terminated, 4 joint action present)
#            | reward f64 | cost f64 | N u16 | D u16 | A u16 | obs N*D float32 | joint action N*A float32
#   Action   src i32 | episode i64 | t i64 | dim u16 | action dim float32
#   Params   src i32 | round i64 | groups u8 | per group: name length u8, name (UTF-8), count u32 | zero bytes up to
#            a multiple of 4 from the frame's start | each group's count float32, in the order listed
# src: an agent index >= 0, -1 the env server, -2 the topology service.
FRAME_MAGIC = b"DPF"
_FRAME_HEAD = struct.Struct("<3sBBB")
_STEP_FIXED = struct.Struct("<iqqBddHHH")
_ACTION_FIXED = struct.Struct("<iqqH")
_REWARD_AT = struct.calcsize("<iqqB")   # where reward and cost lie in a Step's fixed fields
_PARAMS_FIXED = struct.Struct("<iqB")
_STEP_KIND, _ACTION_KIND, _PARAMS_KIND = ord("S"), ord("A"), ord("P")
_KINDS = {}   # frame kind -> message type, filled in below
_DONE, _TERMINATED, _HAS_JOINT = 1, 2, 4
_SRC_CODE = {"env": -1, "topology": -2}
_SRC_NAME = {-1: "env", -2: "topology"}
_I64 = 2**63
_F4 = np.dtype("<f4")


def _frame_src(src: Any) -> int | None:
    if type(src) is int:
        return src if 0 <= src < 2**31 else None
    return _SRC_CODE.get(src) if type(src) is str else None


def _f4_matrix(arr: Any) -> bool:
    return isinstance(arr, np.ndarray) and arr.dtype == _F4 and arr.ndim == 2 and max(arr.shape) < 65536


def _frame_head(kind: int, run_id: str) -> bytes | None:
    rid = run_id.encode()
    return _FRAME_HEAD.pack(FRAME_MAGIC, kind, SCHEMA_VERSION, len(rid)) + rid if len(rid) < 256 else None


def _frame(msg: Any, run_id: str, src: Any) -> bytes | None:
    """The frame of a Step or an Action, or None where its values do not fit one (the envelope carries them)."""
    code = _frame_src(src)
    if code is None:
        return None
    if type(msg) is Params:
        return _params_frame(msg, run_id, code)
    if type(msg) not in (Step, Action) or not all(type(v) is int and -_I64 <= v < _I64 for v in (msg.episode, msg.t)):
        return None
    if type(msg) is Action:
        a = msg.action
        if not (isinstance(a, np.ndarray) and a.dtype == _F4 and a.ndim == 1 and a.size < 65536):
            return None
        head = _frame_head(_ACTION_KIND, run_id)
        return None if head is None else b"".join(
            (head, _ACTION_FIXED.pack(code, msg.episode, msg.t, a.size), a.tobytes()))
    return step_frames(msg.episode, msg.t, msg.obs, msg.joint_action, [msg.reward], [msg.cost], msg.done,
                       msg.terminated, run_id, src)[0] if _frameable_step(msg) else None


def _params_frame(msg: Params, run_id: str, code: int) -> bytes | None:
    tensors = msg.tensors
    if (type(msg.round) is not int or not -_I64 <= msg.round < _I64 or not isinstance(tensors, dict)
            or len(tensors) > 255):
        return None
    directory = []
    for name, arr in tensors.items():
        raw = name.encode() if type(name) is str else b""
        if (not raw or len(raw) > 255 or not isinstance(arr, np.ndarray) or arr.dtype != _F4 or arr.ndim != 1
                or arr.size >= 2**32):
            return None
        directory.append(bytes((len(raw),)) + raw + struct.pack("<I", arr.size))
    head = _frame_head(_PARAMS_KIND, run_id)
    if head is None:
        return None
    prefix = b"".join((head, _PARAMS_FIXED.pack(code, msg.round, len(tensors)), *directory))
    pad = b"\0" * (-len(prefix) % 4)
    return b"".join((prefix, pad, *(np.ascontiguousarray(a).data for a in tensors.values())))


def _frameable_step(msg: Step) -> bool:
    joint = msg.joint_action
    return (_f4_matrix(msg.obs) and (joint is None or (_f4_matrix(joint) and joint.shape[0] == msg.obs.shape[0]))
            and all(type(v) is bool for v in (msg.done, msg.terminated))
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (msg.reward, msg.cost)))


def step_frames(episode: int, t: int, obs: np.ndarray, joint: np.ndarray | None, rewards, costs, done: bool,
                terminated: bool, run_id: str, src: str | int = "env") -> list[bytes]:
    """The frames of one step's Steps, one per reward/cost pair: everything but the reward and the cost is laid
    out once (what the env server sends its N agents each step). ``obs`` (N, D) and ``joint`` (N, A) float32."""
    obs = np.ascontiguousarray(obs, _F4)
    n, d = obs.shape
    flags = (_DONE if done else 0) | (_TERMINATED if terminated else 0)
    tail = [obs.tobytes()]
    a = 0
    if joint is not None:
        joint = np.ascontiguousarray(joint, _F4)
        a = joint.shape[1]
        flags |= _HAS_JOINT
        tail.append(joint.tobytes())
    head = _frame_head(_STEP_KIND, run_id)
    frame = bytearray(b"".join((head, _STEP_FIXED.pack(_frame_src(src), episode, t, flags, 0.0, 0.0, n, d, a), *tail)))
    at = len(head) + _REWARD_AT
    out = []
    for r, c in zip(rewards, costs):
        struct.pack_into("<dd", frame, at, r, c)
        out.append(bytes(frame))
    return out


_KINDS.update({_STEP_KIND: Step, _ACTION_KIND: Action, _PARAMS_KIND: Params})


def _unframe(payload: bytes, expect: type, run_id: str) -> tuple[Any, Any]:
    size = len(payload)
    if size < _FRAME_HEAD.size:
        raise ProtocolError(Reject.DECODE, "frame shorter than its header")
    _, kind, version, rid_len = _FRAME_HEAD.unpack_from(payload)
    if version != SCHEMA_VERSION:
        raise ProtocolError(Reject.SCHEMA_VERSION, f"version {version}, expected {SCHEMA_VERSION}")
    typ = _KINDS.get(kind)
    if typ is None:
        raise ProtocolError(Reject.MSG_TYPE, f"unknown frame kind {kind}")
    if typ is not expect:
        raise ProtocolError(Reject.MSG_TYPE, f"type {typ.TYPE!r}, expected {expect.TYPE!r}")
    at = _FRAME_HEAD.size + rid_len
    fixed = _STEP_FIXED if typ is Step else _ACTION_FIXED if typ is Action else _PARAMS_FIXED
    if size < at + fixed.size:
        raise ProtocolError(Reject.FIELD, f"{typ.TYPE} frame of {size} bytes is shorter than its fields")
    try:
        rid = payload[_FRAME_HEAD.size:at].decode()
    except UnicodeDecodeError:
        raise ProtocolError(Reject.RUN_ID, "run id is not UTF-8") from None
    if rid != run_id:
        raise ProtocolError(Reject.RUN_ID, f"run {rid!r}")
    if typ is Step:
        src, episode, t, flags, reward, cost, n, d, a = fixed.unpack_from(payload, at)
        if flags & ~(_DONE | _TERMINATED | _HAS_JOINT):
            raise ProtocolError(Reject.FIELD, f"unknown flags {flags:#x}")
        if not (math.isfinite(reward) and math.isfinite(cost)):
            raise ProtocolError(Reject.NON_FINITE, f"reward {reward} or cost {cost}")
        at += fixed.size
        joint_n = n * a if flags & _HAS_JOINT else 0
        if size != at + 4 * (n * d + joint_n):
            raise ProtocolError(Reject.SHAPE, f"{size - at} bytes of arrays, shapes ({n}, {d}) and ({n}, {a})")
        obs = _f4_view(payload, at, n, d)
        joint = _f4_view(payload, at + 4 * n * d, n, a) if flags & _HAS_JOINT else None
        check_finite(obs, "obs")
        if joint is not None:
            check_finite(joint, "joint_action")
        msg = Step(episode, t, obs, joint, reward, cost, bool(flags & _DONE), bool(flags & _TERMINATED))
    elif typ is Params:
        src, msg = _unframe_params(payload, at)
    else:
        src, episode, t, dim = fixed.unpack_from(payload, at)
        at += fixed.size
        if size != at + 4 * dim:
            raise ProtocolError(Reject.SHAPE, f"{size - at} bytes do not fill an action of {dim} float32")
        action = _f4_view(payload, at, dim, None)
        check_finite(action, "action")
        msg = Action(episode, t, action)
    if src < 0 and src not in _SRC_NAME:
        raise ProtocolError(Reject.SENDER, f"sender code {src}")
    return msg, _SRC_NAME.get(src, src)


def _unframe_params(payload: bytes, at: int) -> tuple[int, Params]:
    size = len(payload)
    src, round_k, groups = _PARAMS_FIXED.unpack_from(payload, at)
    at += _PARAMS_FIXED.size
    layout = []
    for _ in range(groups):
        if at >= size:
            raise ProtocolError(Reject.FIELD, "params frame ends inside its directory")
        name_len = payload[at]
        if at + 1 + name_len + 4 > size:
            raise ProtocolError(Reject.FIELD, "params frame ends inside its directory")
        try:
            name = payload[at + 1:at + 1 + name_len].decode()
        except UnicodeDecodeError:
            raise ProtocolError(Reject.FIELD, "a parameter group's name is not UTF-8") from None
        (count,) = struct.unpack_from("<I", payload, at + 1 + name_len)
        layout.append((name, count))
        at += 1 + name_len + 4
    if len({name for name, _ in layout}) != len(layout):
        raise ProtocolError(Reject.FIELD, "a parameter group is named twice")
    at += -at % 4
    if size != at + 4 * sum(count for _, count in layout):
        raise ProtocolError(Reject.SHAPE, f"{size - at} bytes do not fill the groups {layout}")
    tensors = {}
    for name, count in layout:
        tensors[name] = arr = _f4_view(payload, at, count, None)
        check_finite(arr, f"tensors.{name}")
        at += 4 * count
    return src, Params(round_k, tensors)


def _f4_view(payload: bytes, at: int, rows: int, cols: int | None) -> np.ndarray:
    count = rows * (1 if cols is None else cols)
    arr = np.frombuffer(payload, _F4, count, at) if count else np.zeros(0, _F4)
    return arr if cols is None else arr.reshape(rows, cols)


def check_finite(arr: np.ndarray, name: str = "array") -> None:
    # NaN or Inf anywhere makes the sum of squares NaN or Inf: one BLAS pass over a large array, no temporary; only
    # an array whose sum of squares overflows (values beyond ~1e19 in float32) is checked element by element
    if arr.dtype.kind != "f" or not arr.size:
        return
    if arr.size <= 256:   # (a numpy call costs ~5 µs however small the array; an action or an observation is summed in Python)
        total = sum(arr.ravel().tolist())
    else:
        flat = arr.reshape(-1)
        with np.errstate(over="ignore", invalid="ignore"):
            total = float(np.dot(flat, flat))
    if not math.isfinite(total) and not np.isfinite(arr).all():
        raise ProtocolError(Reject.NON_FINITE, f"{name} holds NaN or Inf")


def check_shape(arr: np.ndarray, shape: tuple, name: str = "array", dtype: str = "<f4") -> None:
    if arr.dtype.str != dtype:
        raise ProtocolError(Reject.DTYPE, f"{name} is {arr.dtype.str}, expected {dtype}")
    if tuple(arr.shape) != tuple(shape):
        raise ProtocolError(Reject.SHAPE, f"{name} has shape {tuple(arr.shape)}, expected {tuple(shape)}")


def check_index(value: int, upper: int, name: str) -> None:
    if not 0 <= value < upper:
        raise ProtocolError(Reject.FIELD, f"{name} {value} outside [0, {upper})")


__all__ = [
    "SCHEMA_VERSION", "MAX_MESSAGE_BYTES", "Reject", "ProtocolError", "RejectCounter", "Step",
    "Action", "Ready", "Ack", "Params", "Neighbours", "Verdict", "Control", "Stats", "MESSAGE_TYPES", "encode", "decode",
    "decode_any_sender", "packed_array", "step_frames", "FRAME_MAGIC",
    "check_finite", "check_shape", "check_index",
]
