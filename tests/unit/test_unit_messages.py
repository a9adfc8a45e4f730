"""Wire messages: round trips, every Reject reason from a crafted payload, and fuzzing of ``decode``."""

import logging

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm_proto import frames, schema
from swarm_proto import messages as m
from swarm_proto.messages import (MAX_MESSAGE_BYTES, MESSAGE_TYPES, SCHEMA_VERSION, Ack, Action, Control, Neighbours,
                                  Params, ProtocolError, Ready, Reject, RejectCounter, Stats, Step, Verdict, check_index,
                                  check_shape, decode, decode_any_sender, encode)

RUN = "run-1"


def _samples():
    rng = np.random.default_rng(0)
    return {
        "step": (Step(episode=3, t=7, obs=rng.normal(size=(3, 5)).astype(np.float32),
                      joint_action=rng.uniform(-1, 1, (3, 2)).astype(np.float32), reward=-1.25, cost=0.5, done=False,
                      terminated=False), "env"),
        "action": (Action(episode=3, t=7, action=np.array([0.5, -0.25], np.float32)), 2),
        "ready": (Ready(episode=4, stats={"loss_actor": 0.5, "qc_mean": -2.0},
                        digest=rng.normal(size=256).astype(np.float32)), 1),
        "ack": (Ack(episode=4, n_agents=3, obs_dim=5, act_dim=2, n_actions=0), "env"),
        "params": (Params(round=9, tensors={"actor": rng.normal(size=100).astype(np.float32),
                                            "lambda": np.array([1.5], np.float32)}), 0),
        "neighbours": (Neighbours(round=9, agent=1, neighbours=[0, 2], weights=np.array([1 / 3, 1 / 3]),
                                  self_weight=1 / 3), "topology"),
        "verdict": (Verdict(round=9, got=True), 2),
        "control": (Control(command="stop", episode=300), "env"),
        "stats": (Stats(episode=4, values={"lambda": 1.5, "return": -3.25}, neighbours=[0, 2], arrived=[2],
                        received_from=[2], sent_to=[0, 2], host="h1", pid=1234), 1),
    }


SAMPLES = _samples()


def _assert_same(a, b):
    assert type(a) is type(b)
    for name in type(a).FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray)
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
        elif isinstance(x, dict) and x and isinstance(next(iter(x.values())), np.ndarray):
            assert x.keys() == y.keys()
            for k in x:
                assert x[k].dtype == y[k].dtype and x[k].shape == y[k].shape and x[k].tobytes() == y[k].tobytes()
        else:
            assert x == y and type(x) is type(y)


def _envelope(msg_type="control", body=None, v=SCHEMA_VERSION, run=RUN, src="env"):
    body = {"command": "stop", "episode": 1} if body is None else body
    return {"v": v, "type": msg_type, "run": run, "src": src, "body": body}


def _pack(obj):
    return msgpack.packb(obj, default=m._pack_default, use_bin_type=True)


def _ext(dtype, shape, raw):
    return msgpack.ExtType(1, msgpack.packb([dtype, shape, raw], use_bin_type=True))


def _reason(payload, expect, src="env"):
    with pytest.raises(ProtocolError) as info:
        decode(payload, expect, RUN, src)
    return info.value.reason


# --- round trips -------------------------------------------------------------------------------------------
def test_message_types_registry():
    assert set(MESSAGE_TYPES) == {"step", "action", "ready", "ack", "params", "neighbours", "verdict", "control",
                                  "stats"}
    assert set(SAMPLES) == set(MESSAGE_TYPES)


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_round_trip_every_message_type(name):
    msg, src = SAMPLES[name]
    out = decode(encode(msg, RUN, src), MESSAGE_TYPES[name], RUN, src)
    _assert_same(msg, out)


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
    out = decode(_pack(_envelope("step", body)), Step, RUN, "env")
    assert out.reward == 3.0 and type(out.reward) is float and type(out.cost) is float


def test_decode_any_sender_returns_the_sender_unchecked():
    msg, src = SAMPLES["ready"]
    out, sender = decode_any_sender(encode(msg, RUN, src), Ready, RUN)
    assert sender == 1 and out.episode == 4


# --- every reject reason -------------------------------------------------------------------------------------
def test_reject_decode_for_garbage_and_non_envelopes():
    assert _reason(b"\xc1\xc1\xc1", Control) == Reject.DECODE  # 0xc1 is never used by msgpack
    assert _reason(b"", Control) == Reject.DECODE
    assert _reason(b"not msgpack", Control) == Reject.DECODE  # one int then extra data
    assert _reason(_pack([1, 2, 3]), Control) == Reject.DECODE
    env = _envelope()
    del env["body"]
    assert _reason(_pack(env), Control) == Reject.DECODE
    assert _reason(_pack({**_envelope(), "extra": 1}), Control) == Reject.DECODE   # exactly the five keys
    assert _reason(_pack({1: 2}), Control) == Reject.DECODE  # non-string map key
    bad_utf8 = msgpack.packb({"v": 1}, use_bin_type=True).replace(b"\xa1v", b"\xa1\xff")
    assert _reason(bad_utf8, Control) == Reject.DECODE
    unknown_ext = _pack(_envelope(body={"command": msgpack.ExtType(7, b"x"), "episode": 1}))
    assert _reason(unknown_ext, Control) == Reject.DECODE


def test_reject_schema_version():
    assert _reason(_pack(_envelope(v=SCHEMA_VERSION + 1)), Control) == Reject.SCHEMA_VERSION
    assert _reason(_pack(_envelope(v="1")), Control) == Reject.SCHEMA_VERSION


def test_reject_msg_type():
    msg, src = SAMPLES["control"]
    assert _reason(encode(msg, RUN, src), Step) == Reject.MSG_TYPE
    assert _reason(_pack(_envelope(msg_type="bogus")), Control) == Reject.MSG_TYPE


def test_reject_run_id():
    msg, src = SAMPLES["control"]
    assert _reason(encode(msg, "other-run", src), Control) == Reject.RUN_ID


def test_reject_sender():
    msg, _ = SAMPLES["action"]
    payload = encode(msg, RUN, 2)
    assert _reason(payload, Action, src=3) == Reject.SENDER
    assert _reason(payload, Action, src="2") == Reject.SENDER  # same text, other type
    assert _reason(encode(msg, RUN, True), Action, src=1) == Reject.SENDER  # True == 1 but is no agent index


def test_reject_field_missing_extra_and_wrong_types():
    assert _reason(_pack(_envelope(body={"command": "stop"})), Control) == Reject.FIELD
    assert _reason(_pack(_envelope(body={"command": "stop", "episode": 1, "x": 0})), Control) == Reject.FIELD
    assert _reason(_pack(_envelope(body=[1, 2])), Control) == Reject.FIELD
    assert _reason(_pack(_envelope(body={"command": 5, "episode": 1})), Control) == Reject.FIELD
    assert _reason(_pack(_envelope(body={"command": "stop", "episode": True})), Control) == Reject.FIELD
    assert _reason(_pack(_envelope(body={"command": "stop", "episode": 1.0})), Control) == Reject.FIELD
    step = {"episode": 0, "t": 0, "obs": np.zeros(2, np.float32), "joint_action": None, "reward": 0.0, "cost": 0.0,
            "done": 1, "terminated": False}
    assert _reason(_pack(_envelope("step", step)), Step) == Reject.FIELD  # 1 is not a bool
    step.update(done=False, obs=None)
    assert _reason(_pack(_envelope("step", step)), Step) == Reject.FIELD  # obs is not optional
    step.update(obs=np.zeros(2, np.float32), done=False, reward=True)
    assert _reason(_pack(_envelope("step", step)), Step) == Reject.FIELD  # True is not a number
    nb = {"round": 0, "agent": 0, "neighbours": [1, True], "weights": np.zeros(2), "self_weight": 0.5}
    assert _reason(_pack(_envelope("neighbours", nb, src="topology")), Neighbours, "topology") == Reject.FIELD
    params = {"round": 0, "tensors": {"actor": [1.0, 2.0]}}
    assert _reason(_pack(_envelope("params", params, src=0)), Params, 0) == Reject.FIELD
    ready = {"episode": 0, "stats": {"x": "high"}, "digest": np.zeros(2, np.float32)}
    assert _reason(_pack(_envelope("ready", ready, src=0)), Ready, 0) == Reject.FIELD


def _action_with(ext):
    return _pack(_envelope("action", {"episode": 0, "t": 0, "action": ext}, src=0))


def test_reject_dtype():
    assert _reason(_action_with(_ext("<f2", [2], b"\x00" * 4)), Action, 0) == Reject.DTYPE
    assert _reason(_action_with(_ext(">f4", [1], b"\x00" * 4)), Action, 0) == Reject.DTYPE
    assert _reason(_action_with(_ext("O", [1], b"\x00" * 8)), Action, 0) == Reject.DTYPE
    assert _reason(_action_with(_ext(4, [1], b"\x00" * 4)), Action, 0) == Reject.DTYPE


def test_reject_shape():
    # 3 float32 need 12 bytes, 8 given
    assert _reason(_action_with(_ext("<f4", [3], b"\x00" * 8)), Action, 0) == Reject.SHAPE
    assert _reason(_action_with(_ext("<f4", [-1], b"")), Action, 0) == Reject.SHAPE
    assert _reason(_action_with(_ext("<f4", "3", b"\x00" * 12)), Action, 0) == Reject.SHAPE
    assert _reason(_action_with(_ext("<f4", [1] * 9, b"\x00" * 4)), Action, 0) == Reject.SHAPE
    assert _reason(_action_with(_ext("<f4", [True], b"\x00" * 4)), Action, 0) == Reject.SHAPE
    # a well-formed extension still decodes
    out = decode(_action_with(_ext("<f4", [2], np.array([1, 2], np.float32).tobytes())), Action, RUN, 0)
    np.testing.assert_array_equal(out.action, [1.0, 2.0])


def test_reject_non_finite_arrays_and_floats():
    nan_obs = Step(episode=0, t=0, obs=np.array([[0.0, np.nan]], np.float32), joint_action=None, reward=0.0, cost=0.0,
                   done=False, terminated=False)
    assert _reason(encode(nan_obs, RUN, "env"), Step) == Reject.NON_FINITE
    inf_action = Step(episode=0, t=1, obs=np.zeros((1, 2), np.float32),
                      joint_action=np.array([[np.inf, 0.0]], np.float32), reward=0.0, cost=0.0, done=False,
                      terminated=False)
    assert _reason(encode(inf_action, RUN, "env"), Step) == Reject.NON_FINITE
    obs = np.zeros((1, 2), np.float32)
    assert _reason(encode(Step(0, 1, obs, None, float("nan"), 0.0, False, False), RUN, "env"), Step) \
        == Reject.NON_FINITE
    assert _reason(encode(Step(0, 1, obs, None, 0.0, float("-inf"), False, False), RUN, "env"), Step) \
        == Reject.NON_FINITE
    # the one-pass check finds one NaN or Inf among many values, in float32 and float64 alike
    for dtype in (np.float32, np.float64):
        big = np.ones(100_000, dtype)
        big[77_777] = np.inf
        with pytest.raises(ProtocolError):
            m.check_finite(big)
    m.check_finite(np.full(1000, 1e300, np.float64))   # a float64 sum that overflows, yet every value is finite
    ready = Ready(episode=0, stats={"loss": float("nan")}, digest=np.zeros(2, np.float32))
    assert _reason(encode(ready, RUN, 0), Ready, 0) == Reject.NON_FINITE
    params = Params(round=0, tensors={"actor": np.array([1.0, np.nan], np.float32)})
    assert _reason(encode(params, RUN, 0), Params, 0) == Reject.NON_FINITE
    nb = Neighbours(round=0, agent=0, neighbours=[1], weights=np.array([0.5]), self_weight=float("inf"))
    assert _reason(encode(nb, RUN, "topology"), Neighbours, "topology") == Reject.NON_FINITE


def test_reject_too_large(monkeypatch):
    assert MAX_MESSAGE_BYTES == 64 * 1024 * 1024
    msg = Params(round=0, tensors={"actor": np.zeros(100, np.float32)})  # > 400 bytes encoded
    payload = encode(msg, RUN, 0)
    monkeypatch.setattr(m, "MAX_MESSAGE_BYTES", 300)
    assert len(payload) > 300
    assert _reason(payload, Params, 0) == Reject.TOO_LARGE
    assert _reason(b"\xc1" * 301, Params, 0) == Reject.TOO_LARGE  # the cap is checked before parsing
    assert decode(encode(SAMPLES["control"][0], RUN, "env"), Control, RUN, "env").command == "stop"


def test_int_array_may_hold_any_value_without_non_finite_reject():
    out = decode(encode(Action(episode=0, t=0, action=np.array([2**40, -5], np.int64)), RUN, 0), Action, RUN, 0)
    np.testing.assert_array_equal(out.action, [2**40, -5])


@pytest.mark.parametrize("field", ["v", "type", "run", "src"])
def test_array_in_envelope_header_is_a_protocol_error(field):
    env = _envelope()
    env[field] = np.array([1, 2], np.int64)
    with pytest.raises(ProtocolError):
        decode(_pack(env), Control, RUN, "env")


# --- receiver-side checks ------------------------------------------------------------------------------------
# --- frames: the fixed layout of Step and Action ---------------------------------------------------------

def _step(**kw):
    base = dict(episode=3, t=7, obs=np.arange(6, dtype=np.float32).reshape(3, 2),
                joint_action=np.full((3, 2), 0.5, np.float32), reward=-1.25, cost=0.5, done=True, terminated=False)
    return Step(**{**base, **kw})


def test_step_and_action_travel_as_frames_of_the_documented_layout():
    run = "r1"
    step = encode(_step(), run, "env")
    # header 3 + 1 + 1 + 1, run id 2, fixed fields 4 + 8 + 8 + 1 + 8 + 8 + 2 + 2 + 2 = 43, obs 3*2*4 = 24, joint 24
    assert len(step) == 6 + 2 + 43 + 24 + 24
    assert step[:8] == b"DPF" + bytes([ord("S"), SCHEMA_VERSION, 2]) + b"r1"
    src, episode, t, flags, reward, cost, n, d, a = frames._STEP_FIXED.unpack_from(step, 8)
    assert (src, episode, t, flags, reward, cost, n, d, a) == (-1, 3, 7, 1 | 4, -1.25, 0.5, 3, 2, 2)
    assert step[51:75] == np.arange(6, dtype="<f4").tobytes()
    action = encode(Action(episode=2**40, t=24, action=np.array([0.5, -1.0], np.float32)), run, 4)
    assert len(action) == 6 + 2 + 22 + 8
    assert action[:8] == b"DPFA" + bytes([SCHEMA_VERSION, 2]) + b"r1"
    assert frames._ACTION_FIXED.unpack_from(action, 8) == (4, 2**40, 24, 2)
    assert action[30:] == np.array([0.5, -1.0], "<f4").tobytes()


def test_a_step_without_joint_action_and_the_topology_sender_round_trip_as_frames():
    msg = _step(joint_action=None, done=False, terminated=False, reward=3)
    payload = encode(msg, RUN, "topology")
    assert payload[:3] == m.FRAME_MAGIC
    out, sender = decode_any_sender(payload, Step, RUN)
    assert sender == "topology" and out.joint_action is None and out.reward == 3.0 and type(out.reward) is float
    assert out.obs.tobytes() == msg.obs.tobytes() and (out.done, out.terminated) == (False, False)


def test_what_a_frame_cannot_hold_travels_as_an_envelope():
    # another dtype, a sender that is not an index or a role, an episode beyond int64: the envelope, not a frame
    for msg, src in [(Action(0, 0, np.zeros(2, np.float64)), 1), (Action(0, 0, np.zeros(2, np.float32)), True),
                     (Action(2**64 - 1, 0, np.zeros(2, np.float32)), 1), (_step(obs=np.zeros(3, np.float32)), "env")]:
        payload = encode(msg, RUN, src)
        assert payload[:3] != m.FRAME_MAGIC and msgpack.unpackb(payload, raw=False, ext_hook=m._ext_hook)["body"]


def test_an_envelope_of_a_step_is_still_decoded():
    msg = _step()
    body = {name: getattr(msg, name) for name in Step.FIELDS}
    _assert_same(decode(_pack(_envelope("step", body)), Step, RUN, "env"), msg)


def test_step_frames_differ_only_in_each_agents_reward_and_cost():
    obs, joint = np.ones((3, 2), np.float32), np.zeros((3, 2), np.float32)
    frames = m.step_frames(5, 1, obs, joint, [1.0, 2.0, -3.5], [0.0, 1.0, 0.25], False, False, RUN)
    assert len(frames) == 3
    for i, (r, c) in enumerate([(1.0, 0.0), (2.0, 1.0), (-3.5, 0.25)]):
        assert frames[i] == encode(Step(5, 1, obs, joint, r, c, False, False), RUN, "env")
        out = decode(frames[i], Step, RUN, "env")
        assert (out.reward, out.cost) == (r, c)


def _frame_with(payload: bytes, at: int, value: bytes) -> bytes:
    return payload[:at] + value + payload[at + len(value):]


def test_every_frame_check_rejects_with_its_reason():
    step, action = encode(_step(), RUN, "env"), encode(Action(1, 2, np.zeros(2, np.float32)), RUN, 2)
    head = 6 + len(RUN)                                      # where the fixed fields begin
    assert _reason(step[:5], Step) == Reject.DECODE          # shorter than the header
    assert _reason(_frame_with(step, 4, bytes([SCHEMA_VERSION + 1])), Step) == Reject.SCHEMA_VERSION
    assert _reason(_frame_with(step, 3, b"Z"), Step) == Reject.MSG_TYPE              # unknown kind
    assert _reason(step, Action, 0) == Reject.MSG_TYPE                             # a Step on an action key
    assert _reason(action, Step) == Reject.MSG_TYPE
    assert _reason(encode(_step(), "run-2", "env"), Step) == Reject.RUN_ID
    assert _reason(_frame_with(step, 6, b"\xff"), Step) == Reject.RUN_ID              # not UTF-8
    assert _reason(step[:head + 10], Step) == Reject.FIELD                         # shorter than its fields
    assert _reason(_frame_with(step, head + 20, b"\x08"), Step) == Reject.FIELD       # an unknown flag
    assert _reason(_frame_with(step, head + 21, np.array([np.nan]).tobytes()), Step) == Reject.NON_FINITE
    assert _reason(_frame_with(step, head + 29, np.array([np.inf]).tobytes()), Step) == Reject.NON_FINITE
    assert _reason(step[:-4], Step) == Reject.SHAPE                                # arrays one float short
    assert _reason(step + b"\0" * 4, Step) == Reject.SHAPE                         # one float too many
    assert _reason(_frame_with(step, head + 39, b"\x03\x00"), Step) == Reject.SHAPE  # D = 3 for 2 columns
    assert _reason(_frame_with(step, len(step) - 4, np.array([np.nan], "<f4").tobytes()), Step) == Reject.NON_FINITE
    assert _reason(_frame_with(step, head, np.array([-3], "<i4").tobytes()), Step) == Reject.SENDER  # no such role
    assert _reason(step, Step, src="topology") == Reject.SENDER
    assert _reason(action, Action, src=1) == Reject.SENDER
    assert _reason(action[:-1], Action, src=2) == Reject.SHAPE
    assert _reason(_frame_with(action, len(action) - 4, np.array([np.inf], "<f4").tobytes()), Action, 2) \
        == Reject.NON_FINITE


def test_check_shape():
    check_shape(np.zeros((3, 2), np.float32), (3, 2))
    with pytest.raises(ProtocolError) as info:
        check_shape(np.zeros((3, 2), np.float64), (3, 2))
    assert info.value.reason == Reject.DTYPE
    with pytest.raises(ProtocolError) as info:
        check_shape(np.zeros((2, 3), np.float32), (3, 2), name="obs")
    assert info.value.reason == Reject.SHAPE and "obs" in str(info.value)
    check_shape(np.zeros(4, np.int64), [4], dtype="<i8")


def test_check_index():
    check_index(0, 3, "agent")
    check_index(2, 3, "agent")
    for bad in (-1, 3, 100):
        with pytest.raises(ProtocolError) as info:
            check_index(bad, 3, "agent")
        assert info.value.reason == Reject.FIELD and "agent" in str(info.value)


def test_protocol_error_message():
    err = ProtocolError(Reject.SHAPE, "too short")
    assert str(err) == "shape: too short" and err.detail == "too short"
    assert str(ProtocolError(Reject.STALE)) == "stale"


def test_reject_counter_counts_and_logs_only_the_first_few(caplog):
    counter = RejectCounter("agent 0", log_first=2)
    with caplog.at_level(logging.WARNING, logger="swarm_proto.messages"):
        for _ in range(4):
            counter.add(ProtocolError(Reject.DECODE, "x"), key="k")
        counter.add(ProtocolError(Reject.SHAPE))
    assert counter.total() == 5
    assert counter.counts["decode"] == 4 and counter.counts["shape"] == 1
    d = counter.as_dict()
    assert len(d) == len(Reject) == 18
    assert d["rejected_decode"] == 4 and d["rejected_shape"] == 1 and d["rejected_timeout"] == 0
    assert sum(d.values()) == 5
    # 2 of the 4 decode rejects plus the single shape reject were logged
    assert len([r for r in caplog.records if "rejected a message" in r.getMessage()]) == 3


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
    schema.INT: st.integers(-(2**63), 2**64 - 1), schema.FLOAT: st.floats() | st.integers(-5, 5),
    schema.BOOL: st.booleans(),
    schema.STR: st.text(max_size=8), schema.ARRAY: arrays, schema.OPT_ARRAY: st.none() | arrays,
    schema.ARRAY_DICT: st.dictionaries(names, arrays | leaves, max_size=3),
    schema.FLOAT_DICT: st.dictionaries(names, st.floats() | leaves, max_size=3),
    schema.INT_LIST: st.lists(st.integers(-3, 3) | leaves, max_size=4),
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
    _decode_all(_pack(_envelope(name, body, src=data.draw(st.sampled_from(SRCS)))))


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


def test_params_travel_as_a_frame_with_a_directory_and_aligned_raw_float32():
    actor, lam = np.linspace(-1, 1, 5, dtype=np.float32), np.array([1.5], np.float32)
    payload = encode(Params(round=9, tensors={"actor": actor, "lambda": lam}), "r1", 3)
    # header 6 + run id 2, src/round/groups 4 + 8 + 1, directory (1 + 5 + 4) + (1 + 6 + 4) = 21: 42 bytes, padded to
    # 44; then 5 + 1 float32
    assert payload[:8] == b"DPFP" + bytes([SCHEMA_VERSION, 2]) + b"r1"
    assert frames._PARAMS_FIXED.unpack_from(payload, 8) == (3, 9, 2)
    assert payload[21:31] == b"\x05actor" + (5).to_bytes(4, "little")
    assert payload[31:42] == b"\x06lambda" + (1).to_bytes(4, "little")
    assert payload[42:44] == b"\0\0" and len(payload) == 44 + 24
    assert payload[44:] == actor.tobytes() + lam.tobytes()
    out = decode(payload, Params, "r1", 3)
    assert out.round == 9 and list(out.tensors) == ["actor", "lambda"]
    assert out.tensors["actor"].tobytes() == actor.tobytes() and out.tensors["lambda"].tobytes() == lam.tobytes()
    # another dtype, or an array of more than one axis: the envelope
    for tensors in ({"actor": actor.astype(np.float64)}, {"actor": actor.reshape(5, 1)}, {"": actor}):
        assert encode(Params(round=9, tensors=tensors), RUN, 3)[:3] != m.FRAME_MAGIC


def test_every_params_frame_check_rejects_with_its_reason():
    good = encode(Params(round=2, tensors={"a": np.ones(3, np.float32), "b": np.ones(1, np.float32)}), RUN, 1)
    head = 6 + len(RUN)
    directory = head + 13           # after src, round and the group count
    assert decode(good, Params, RUN, 1).tensors["a"].tolist() == [1.0, 1.0, 1.0]
    assert _reason(good[:directory + 3], Params, 1) == Reject.FIELD                       # ends inside the directory
    assert _reason(_frame_with(good, head + 12, b"\x09"), Params, 1) == Reject.FIELD      # 9 groups listed, 2 there
    assert _reason(_frame_with(good, directory + 1, b"\xff"), Params, 1) == Reject.FIELD  # a name not UTF-8
    assert _reason(_frame_with(good, directory + 7, b"a"), Params, 1) == Reject.FIELD     # "a" twice
    assert _reason(good[:-4], Params, 1) == Reject.SHAPE                                  # one float short
    assert _reason(_frame_with(good, directory + 2, (4).to_bytes(4, "little")), Params, 1) == Reject.SHAPE
    assert _reason(_frame_with(good, len(good) - 8, np.array([np.nan], "<f4").tobytes()), Params, 1) \
        == Reject.NON_FINITE
    assert _reason(good, Params, 2) == Reject.SENDER
    assert _reason(good, Step) == Reject.MSG_TYPE


def test_check_finite_finds_nan_and_inf_in_large_arrays_and_passes_huge_finite_values():
    big = np.ones(10_000, np.float32)
    m.check_finite(big)
    big[1234] = 3e38            # finite, though its square overflows float32
    m.check_finite(big)
    for bad in (np.nan, np.inf, -np.inf):
        arr = big.copy()
        arr[9999] = bad
        with pytest.raises(ProtocolError) as info:
            m.check_finite(arr)
        assert info.value.reason == Reject.NON_FINITE


@FUZZ
@given(st.sampled_from([b"S", b"A", b"X"]), st.binary(max_size=120))
def test_fuzz_frames_with_arbitrary_tails(kind, tail):
    _decode_all(m.FRAME_MAGIC + kind + bytes([SCHEMA_VERSION]) + tail)
