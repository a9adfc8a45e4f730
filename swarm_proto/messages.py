"""The codec of every message: ``encode`` and ``decode``, and the protocol's public names in one place (the message
types live in ``schema``, the fixed binary layout of the per-step messages in ``frames``, the refusal reasons and
shared checks in ``rejects``).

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

import math
import threading
from typing import Any

import msgpack
import numpy as np

from swarm_proto.frames import FRAME_MAGIC, frame, step_frames, unframe
from swarm_proto.rejects import ProtocolError, Reject, RejectCounter, check_finite, check_index, check_shape
from swarm_proto.schema import (ARRAY, ARRAY_DICT, BOOL, FLOAT, FLOAT_DICT, INT, INT_LIST, MESSAGE_TYPES, OPT_ARRAY,
                                SCHEMA_VERSION, STR, Ack, Action, Control, Neighbours, Params, Ready, Stats, Step,
                                Verdict)

MAX_MESSAGE_BYTES = 64 * 1024 * 1024
ARRAY_EXT = 1
_DTYPES = {"<f4", "<f8", "<i4", "<i8", "|u1", "|b1"}
_NP_DTYPES = {name: np.dtype(name) for name in _DTYPES}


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
    framed = frame(msg, run_id, src)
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
        return unframe(payload, expect, run_id)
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


__all__ = [
    "SCHEMA_VERSION", "MAX_MESSAGE_BYTES", "Reject", "ProtocolError", "RejectCounter", "Step",
    "Action", "Ready", "Ack", "Params", "Neighbours", "Verdict", "Control", "Stats", "MESSAGE_TYPES", "encode", "decode",
    "decode_any_sender", "packed_array", "step_frames", "FRAME_MAGIC",
    "check_finite", "check_shape", "check_index",
]
