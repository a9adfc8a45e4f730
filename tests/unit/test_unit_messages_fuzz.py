"""Fuzzing of ``decode``: arbitrary bytes, msgpack objects, envelopes, mutated valid payloads and frames with
arbitrary tails never raise anything but ProtocolError."""

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from message_samples import RUN, SAMPLES, envelope, pack
from swarm_proto import messages as m
from swarm_proto.messages import MESSAGE_TYPES, SCHEMA_VERSION, ProtocolError, decode, encode


# --- fuzzing -------------------------------------------------------------------------------------------------
FUZZ = settings(max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
TYPES = list(MESSAGE_TYPES.values())
SRCS = ["env", "topology", 0, 1]

leaves = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats(allow_nan=True)
          | st.text(max_size=8) | st.binary(max_size=16))
msgpack_objects = st.recursive(
    leaves, lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=4),
    max_leaves=20)
array_leaves = st.builds(
    lambda dt, n, seed: np.random.default_rng(seed).integers(0, 255, n * np.dtype(dt).itemsize, dtype=np.uint8)
    .view(dt), st.sampled_from(sorted(m._DTYPES)), st.integers(0, 4), st.integers(0, 2**16))
body_objects = st.recursive(
    leaves | array_leaves,
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=4),
    max_leaves=12)


def _decode_all(payload):
    for cls in TYPES:
        for src in SRCS:
            try:
                out = decode(payload, cls, RUN, src)
            except ProtocolError:
                continue
            assert isinstance(out, cls)


@FUZZ
@given(st.binary(max_size=200))
def test_fuzz_arbitrary_bytes(payload):
    _decode_all(payload)


@FUZZ
@given(msgpack_objects)
def test_fuzz_arbitrary_msgpack_objects(obj):
    _decode_all(msgpack.packb(obj, use_bin_type=True))


names = st.text(max_size=6)
float_arrays = st.builds(lambda vals, dt: np.array(vals, dt), st.lists(st.floats(width=32), max_size=4),
                         st.sampled_from(["<f4", "<f8"]))
arrays = array_leaves | float_arrays
KIND_VALUES = {
    m.INT: st.integers(-(2**63), 2**64 - 1), m.FLOAT: st.floats() | st.integers(-5, 5), m.BOOL: st.booleans(),
    m.STR: st.text(max_size=8), m.ARRAY: arrays, m.OPT_ARRAY: st.none() | arrays,
    m.ARRAY_DICT: st.dictionaries(names, arrays | leaves, max_size=3),
    m.FLOAT_DICT: st.dictionaries(names, st.floats() | leaves, max_size=3),
    m.INT_LIST: st.lists(st.integers(-3, 3) | leaves, max_size=4),
}


@FUZZ
@given(st.sampled_from(sorted(MESSAGE_TYPES)), st.data())
def test_fuzz_envelopes_with_arbitrary_bodies(name, data):
    cls = MESSAGE_TYPES[name]
    fields = sorted(cls.FIELDS)
    # mostly the right field names with values near the right kind, so every body check is exercised
    keys = data.draw(st.just(fields) | st.lists(st.sampled_from(fields) | st.text(max_size=4), max_size=len(fields) + 1))
    body = {k: data.draw(KIND_VALUES[cls.FIELDS[k]] if k in cls.FIELDS and data.draw(st.integers(0, 9))
                         else body_objects) for k in keys}
    _decode_all(pack(envelope(name, body, src=data.draw(st.sampled_from(SRCS)))))


@FUZZ
@given(st.sampled_from(sorted(SAMPLES)), st.data())
def test_fuzz_mutated_valid_payloads(name, data):
    msg, src = SAMPLES[name]
    payload = bytearray(encode(msg, RUN, src))
    kind = data.draw(st.sampled_from(["flip", "truncate", "insert", "set"]))
    pos = data.draw(st.integers(0, len(payload) - 1))
    if kind == "flip":
        payload[pos] ^= 1 << data.draw(st.integers(0, 7))
    elif kind == "truncate":
        del payload[pos:]
    elif kind == "insert":
        payload[pos:pos] = data.draw(st.binary(min_size=1, max_size=4))
    else:
        payload[pos] = data.draw(st.integers(0, 255))
    _decode_all(bytes(payload))


@FUZZ
@given(st.sampled_from([b"S", b"A", b"X"]), st.binary(max_size=120))
def test_fuzz_frames_with_arbitrary_tails(kind, tail):
    _decode_all(m.FRAME_MAGIC + kind + bytes([SCHEMA_VERSION]) + tail)
