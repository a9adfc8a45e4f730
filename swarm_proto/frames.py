"""The fixed layout of the messages of every step (Step, Action) and of a consensus round (Params).

A Step, an Action or a Params is sent as a frame: a header, the run id, then fixed-size fields and raw float32 data, all
little-endian. Decoding one is a few struct and frombuffer calls instead of a generic msgpack walk (~8x less
CPU for a Step at N = 10); the receiver checks exactly what it checks for an envelope, with the same reasons.
The msgpack envelope of the same message is still accepted (for arrays of other dtypes, and for clients that
only speak msgpack): the first bytes tell the two apart, since an envelope starts with a msgpack map marker.

  header   magic b"DPF" | kind u8 (b"S" Step, b"A" Action) | version u8 | run id length u8 | run id (UTF-8)
  Step     src i32 | episode i64 | t i64 | flags u8 (1 done, 2 terminated, 4 joint action present)
           | reward f64 | cost f64 | N u16 | D u16 | A u16 | obs N*D float32 | joint action N*A float32
  Action   src i32 | episode i64 | t i64 | dim u16 | action dim float32
  Params   src i32 | round i64 | groups u8 | per group: name length u8, name (UTF-8), count u32 | zero bytes up to
           a multiple of 4 from the frame's start | each group's count float32, in the order listed
src: an agent index >= 0, -1 the env server, -2 the topology service.
"""
from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np

from swarm_proto.rejects import ProtocolError, Reject, check_finite
from swarm_proto.schema import SCHEMA_VERSION, Action, Params, Step

FRAME_MAGIC = b"DPF"
_FRAME_HEAD = struct.Struct("<3sBBB")
_STEP_FIXED = struct.Struct("<iqqBddHHH")
_ACTION_FIXED = struct.Struct("<iqqH")
_REWARD_AT = struct.calcsize("<iqqB")   # where reward and cost lie in a Step's fixed fields
_PARAMS_FIXED = struct.Struct("<iqB")
_STEP_KIND, _ACTION_KIND, _PARAMS_KIND = ord("S"), ord("A"), ord("P")
_KINDS = {_STEP_KIND: Step, _ACTION_KIND: Action, _PARAMS_KIND: Params}   # frame kind -> message type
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


def frame(msg: Any, run_id: str, src: Any) -> bytes | None:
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



def unframe(payload: bytes, expect: type, run_id: str) -> tuple[Any, Any]:
    """Decode a frame (a payload that starts with FRAME_MAGIC) of type ``expect`` for run ``run_id``; returns the
    message and its sender, unchecked, as ``messages.decode_any_sender`` does for an envelope."""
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
