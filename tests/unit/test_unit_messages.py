"""Wire messages: round trips and every Reject reason from a crafted payload (the frames of Step, Action and
Params: test_unit_frames.py; fuzzing of ``decode``: test_unit_messages_fuzz.py)."""

import msgpack
import numpy as np
import pytest

from message_samples import RUN, SAMPLES, assert_same, envelope, ext_type, pack, reason
from swarm_proto import messages as m
from swarm_proto.messages import (MAX_MESSAGE_BYTES, MESSAGE_TYPES, SCHEMA_VERSION, Action, Control, Neighbours, Params,
                                  ProtocolError, Ready, Reject, Step, decode, decode_any_sender, encode)


# --- round trips -------------------------------------------------------------------------------------------
def test_message_types_registry():
    assert set(MESSAGE_TYPES) == {"step", "action", "ready", "ack", "params", "neighbours", "verdict", "control",
                                  "stats"}
    assert set(SAMPLES) == set(MESSAGE_TYPES)


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_round_trip_every_message_type(name):
    msg, src = SAMPLES[name]
    out = decode(encode(msg, RUN, src), MESSAGE_TYPES[name], RUN, src)
    assert_same(msg, out)


def test_round_trip_step_without_joint_action():
    msg = Step(episode=0, t=0, obs=np.zeros((2, 3), np.float32), joint_action=None, reward=0.0, cost=0.0, done=True,
               terminated=True)
    out = decode(encode(msg, RUN, "env"), Step, RUN, "env")
    assert out.joint_action is None and out.done is True and out.terminated is True


@pytest.mark.parametrize("dtype", ["<f4", "<f8", "<i4", "<i8", "|u1", "|b1"])
def test_every_allowed_dtype_round_trips_bytes_exactly(dtype):
    rng = np.random.default_rng(1)
    arr = (rng.normal(size=(2, 3, 4)) * 100).astype(dtype)
    out = decode(encode(Action(episode=0, t=0, action=arr), RUN, 0), Action, RUN, 0).action
    assert out.dtype.str == dtype and out.shape == (2, 3, 4) and out.tobytes() == arr.tobytes()


def test_empty_arrays_round_trip():
    for arr in (np.zeros((0, 3), np.float32), np.zeros(0, np.int64)):
        out = decode(encode(Action(episode=0, t=0, action=arr), RUN, 0), Action, RUN, 0).action
        assert out.shape == arr.shape and out.dtype == arr.dtype and out.tobytes() == arr.tobytes() == b""


def test_zero_dim_array_keeps_its_shape():
    arr = np.array(2.5, np.float32)
    out = decode(encode(Action(episode=0, t=0, action=arr), RUN, 0), Action, RUN, 0).action
    assert out.tobytes() == arr.tobytes()
    assert out.shape == ()


def test_big_endian_and_non_contiguous_arrays_arrive_little_endian_c_order():
    be = np.arange(6, dtype=">f4").reshape(2, 3)
    out = decode(encode(Action(episode=0, t=0, action=be), RUN, 0), Action, RUN, 0).action
    assert out.dtype.str == "<f4"
    np.testing.assert_array_equal(out, [[0, 1, 2], [3, 4, 5]])
    strided = np.arange(12, dtype=np.float32).reshape(3, 4)[:, ::2]
    out = decode(encode(Action(episode=0, t=0, action=strided), RUN, 0), Action, RUN, 0).action
    np.testing.assert_array_equal(out, [[0, 2], [4, 6], [8, 10]])


def test_disallowed_dtype_cannot_be_encoded():
    with pytest.raises(TypeError):
        encode(Action(episode=0, t=0, action=np.zeros(2, np.float16)), RUN, 0)


def test_arrays_travel_as_raw_bytes_in_extension_type_one():
    vec = np.linspace(-1, 1, 10_000, dtype=np.float32)
    payload = encode(Ready(episode=1, stats={}, digest=vec), RUN, 0)
    # raw: 10000 * 4 = 40000 bytes; as a msgpack float list it would be 10000 * 5 = 50000 bytes
    assert 40_000 < len(payload) < 40_000 + 200
    raw = msgpack.unpackb(payload, raw=False)
    ext = raw["body"]["digest"]
    assert isinstance(ext, msgpack.ExtType) and ext.code == 1
    dtype, shape, data = msgpack.unpackb(ext.data, raw=False)
    assert (dtype, shape, data) == ("<f4", [10_000], vec.tobytes())


def test_float_field_accepts_an_int_as_float():
    body = {"episode": 0, "t": 1, "obs": np.zeros((1, 2), np.float32), "joint_action": None, "reward": 3, "cost": 0,
            "done": False, "terminated": False}
    out = decode(pack(envelope("step", body)), Step, RUN, "env")
    assert out.reward == 3.0 and type(out.reward) is float and type(out.cost) is float


def test_decode_any_sender_returns_the_sender_unchecked():
    msg, src = SAMPLES["ready"]
    out, sender = decode_any_sender(encode(msg, RUN, src), Ready, RUN)
    assert sender == 1 and out.episode == 4


# --- every reject reason -------------------------------------------------------------------------------------
def test_reject_decode_for_garbage_and_non_envelopes():
    assert reason(b"\xc1\xc1\xc1", Control) == Reject.DECODE  # 0xc1 is never used by msgpack
    assert reason(b"", Control) == Reject.DECODE
    assert reason(b"not msgpack", Control) == Reject.DECODE  # one int then extra data
    assert reason(pack([1, 2, 3]), Control) == Reject.DECODE
    env = envelope()
    del env["body"]
    assert reason(pack(env), Control) == Reject.DECODE
    assert reason(pack({**envelope(), "extra": 1}), Control) == Reject.DECODE   # exactly the five keys
    assert reason(pack({1: 2}), Control) == Reject.DECODE  # non-string map key
    bad_utf8 = msgpack.packb({"v": 1}, use_bin_type=True).replace(b"\xa1v", b"\xa1\xff")
    assert reason(bad_utf8, Control) == Reject.DECODE
    unknown_ext = pack(envelope(body={"command": msgpack.ExtType(7, b"x"), "episode": 1}))
    assert reason(unknown_ext, Control) == Reject.DECODE


def test_reject_schema_version():
    assert reason(pack(envelope(v=SCHEMA_VERSION + 1)), Control) == Reject.SCHEMA_VERSION
    assert reason(pack(envelope(v="1")), Control) == Reject.SCHEMA_VERSION


def test_reject_msg_type():
    msg, src = SAMPLES["control"]
    assert reason(encode(msg, RUN, src), Step) == Reject.MSG_TYPE
    assert reason(pack(envelope(msg_type="bogus")), Control) == Reject.MSG_TYPE


def test_reject_run_id():
    msg, src = SAMPLES["control"]
    assert reason(encode(msg, "other-run", src), Control) == Reject.RUN_ID


def test_reject_sender():
    msg, _ = SAMPLES["action"]
    payload = encode(msg, RUN, 2)
    assert reason(payload, Action, src=3) == Reject.SENDER
    assert reason(payload, Action, src="2") == Reject.SENDER  # same text, other type
    assert reason(encode(msg, RUN, True), Action, src=1) == Reject.SENDER  # True == 1 but is no agent index


def test_reject_field_missing_extra_and_wrong_types():
    assert reason(pack(envelope(body={"command": "stop"})), Control) == Reject.FIELD
    assert reason(pack(envelope(body={"command": "stop", "episode": 1, "x": 0})), Control) == Reject.FIELD
    assert reason(pack(envelope(body=[1, 2])), Control) == Reject.FIELD
    assert reason(pack(envelope(body={"command": 5, "episode": 1})), Control) == Reject.FIELD
    assert reason(pack(envelope(body={"command": "stop", "episode": True})), Control) == Reject.FIELD
    assert reason(pack(envelope(body={"command": "stop", "episode": 1.0})), Control) == Reject.FIELD
    step = {"episode": 0, "t": 0, "obs": np.zeros(2, np.float32), "joint_action": None, "reward": 0.0, "cost": 0.0,
            "done": 1, "terminated": False}
    assert reason(pack(envelope("step", step)), Step) == Reject.FIELD  # 1 is not a bool
    step.update(done=False, obs=None)
    assert reason(pack(envelope("step", step)), Step) == Reject.FIELD  # obs is not optional
    step.update(obs=np.zeros(2, np.float32), done=False, reward=True)
    assert reason(pack(envelope("step", step)), Step) == Reject.FIELD  # True is not a number
    nb = {"round": 0, "agent": 0, "neighbours": [1, True], "weights": np.zeros(2), "self_weight": 0.5}
    assert reason(pack(envelope("neighbours", nb, src="topology")), Neighbours, "topology") == Reject.FIELD
    params = {"round": 0, "tensors": {"actor": [1.0, 2.0]}}
    assert reason(pack(envelope("params", params, src=0)), Params, 0) == Reject.FIELD
    ready = {"episode": 0, "stats": {"x": "high"}, "digest": np.zeros(2, np.float32)}
    assert reason(pack(envelope("ready", ready, src=0)), Ready, 0) == Reject.FIELD


def _action_with(ext):
    return pack(envelope("action", {"episode": 0, "t": 0, "action": ext}, src=0))


def test_reject_dtype():
    assert reason(_action_with(ext_type("<f2", [2], b"\x00" * 4)), Action, 0) == Reject.DTYPE
    assert reason(_action_with(ext_type(">f4", [1], b"\x00" * 4)), Action, 0) == Reject.DTYPE
    assert reason(_action_with(ext_type("O", [1], b"\x00" * 8)), Action, 0) == Reject.DTYPE
    assert reason(_action_with(ext_type(4, [1], b"\x00" * 4)), Action, 0) == Reject.DTYPE


def test_reject_shape():
    # 3 float32 need 12 bytes, 8 given
    assert reason(_action_with(ext_type("<f4", [3], b"\x00" * 8)), Action, 0) == Reject.SHAPE
    assert reason(_action_with(ext_type("<f4", [-1], b"")), Action, 0) == Reject.SHAPE
    assert reason(_action_with(ext_type("<f4", "3", b"\x00" * 12)), Action, 0) == Reject.SHAPE
    assert reason(_action_with(ext_type("<f4", [1] * 9, b"\x00" * 4)), Action, 0) == Reject.SHAPE
    assert reason(_action_with(ext_type("<f4", [True], b"\x00" * 4)), Action, 0) == Reject.SHAPE
    # a well-formed extension still decodes
    out = decode(_action_with(ext_type("<f4", [2], np.array([1, 2], np.float32).tobytes())), Action, RUN, 0)
    np.testing.assert_array_equal(out.action, [1.0, 2.0])


def test_reject_non_finite_arrays_and_floats():
    nan_obs = Step(episode=0, t=0, obs=np.array([[0.0, np.nan]], np.float32), joint_action=None, reward=0.0, cost=0.0,
                   done=False, terminated=False)
    assert reason(encode(nan_obs, RUN, "env"), Step) == Reject.NON_FINITE
    inf_action = Step(episode=0, t=1, obs=np.zeros((1, 2), np.float32),
                      joint_action=np.array([[np.inf, 0.0]], np.float32), reward=0.0, cost=0.0, done=False,
                      terminated=False)
    assert reason(encode(inf_action, RUN, "env"), Step) == Reject.NON_FINITE
    obs = np.zeros((1, 2), np.float32)
    assert reason(encode(Step(0, 1, obs, None, float("nan"), 0.0, False, False), RUN, "env"), Step) \
        == Reject.NON_FINITE
    assert reason(encode(Step(0, 1, obs, None, 0.0, float("-inf"), False, False), RUN, "env"), Step) \
        == Reject.NON_FINITE
    # the one-pass check finds one NaN or Inf among many values, in float32 and float64 alike
    for dtype in (np.float32, np.float64):
        big = np.ones(100_000, dtype)
        big[77_777] = np.inf
        with pytest.raises(ProtocolError):
            m.check_finite(big)
    m.check_finite(np.full(1000, 1e300, np.float64))   # a float64 sum that overflows, yet every value is finite
    ready = Ready(episode=0, stats={"loss": float("nan")}, digest=np.zeros(2, np.float32))
    assert reason(encode(ready, RUN, 0), Ready, 0) == Reject.NON_FINITE
    params = Params(round=0, tensors={"actor": np.array([1.0, np.nan], np.float32)})
    assert reason(encode(params, RUN, 0), Params, 0) == Reject.NON_FINITE
    nb = Neighbours(round=0, agent=0, neighbours=[1], weights=np.array([0.5]), self_weight=float("inf"))
    assert reason(encode(nb, RUN, "topology"), Neighbours, "topology") == Reject.NON_FINITE


def test_reject_too_large(monkeypatch):
    assert MAX_MESSAGE_BYTES == 64 * 1024 * 1024
    msg = Params(round=0, tensors={"actor": np.zeros(100, np.float32)})  # > 400 bytes encoded
    payload = encode(msg, RUN, 0)
    monkeypatch.setattr(m, "MAX_MESSAGE_BYTES", 300)
    assert len(payload) > 300
    assert reason(payload, Params, 0) == Reject.TOO_LARGE
    assert reason(b"\xc1" * 301, Params, 0) == Reject.TOO_LARGE  # the cap is checked before parsing
    assert decode(encode(SAMPLES["control"][0], RUN, "env"), Control, RUN, "env").command == "stop"


def test_int_array_may_hold_any_value_without_non_finite_reject():
    out = decode(encode(Action(episode=0, t=0, action=np.array([2**40, -5], np.int64)), RUN, 0), Action, RUN, 0)
    np.testing.assert_array_equal(out.action, [2**40, -5])


@pytest.mark.parametrize("field", ["v", "type", "run", "src"])
def test_array_in_envelope_header_is_a_protocol_error(field):
    env = envelope()
    env[field] = np.array([1, 2], np.int64)
    with pytest.raises(ProtocolError):
        decode(pack(env), Control, RUN, "env")
