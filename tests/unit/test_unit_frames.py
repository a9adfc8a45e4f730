"""Wire frames: the fixed layouts of Step, Action and Params, every frame check with its Reject reason, and the
receiver-side checks (shapes, indices, the reject counter)."""

import logging

import msgpack
import numpy as np
import pytest

from message_samples import RUN, assert_same, envelope, pack, reason
from swarm_proto import messages as m
from swarm_proto.messages import (SCHEMA_VERSION, Action, Params, ProtocolError, Reject, RejectCounter, Step,
                                  check_index, check_shape, decode, decode_any_sender, encode)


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
    src, episode, t, flags, reward, cost, n, d, a = m._STEP_FIXED.unpack_from(step, 8)
    assert (src, episode, t, flags, reward, cost, n, d, a) == (-1, 3, 7, 1 | 4, -1.25, 0.5, 3, 2, 2)
    assert step[51:75] == np.arange(6, dtype="<f4").tobytes()
    action = encode(Action(episode=2**40, t=24, action=np.array([0.5, -1.0], np.float32)), run, 4)
    assert len(action) == 6 + 2 + 22 + 8
    assert action[:8] == b"DPFA" + bytes([SCHEMA_VERSION, 2]) + b"r1"
    assert m._ACTION_FIXED.unpack_from(action, 8) == (4, 2**40, 24, 2)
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
    assert_same(decode(pack(envelope("step", body)), Step, RUN, "env"), msg)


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
    assert reason(step[:5], Step) == Reject.DECODE          # shorter than the header
    assert reason(_frame_with(step, 4, bytes([SCHEMA_VERSION + 1])), Step) == Reject.SCHEMA_VERSION
    assert reason(_frame_with(step, 3, b"Z"), Step) == Reject.MSG_TYPE              # unknown kind
    assert reason(step, Action, 0) == Reject.MSG_TYPE                             # a Step on an action key
    assert reason(action, Step) == Reject.MSG_TYPE
    assert reason(encode(_step(), "run-2", "env"), Step) == Reject.RUN_ID
    assert reason(_frame_with(step, 6, b"\xff"), Step) == Reject.RUN_ID              # not UTF-8
    assert reason(step[:head + 10], Step) == Reject.FIELD                         # shorter than its fields
    assert reason(_frame_with(step, head + 20, b"\x08"), Step) == Reject.FIELD       # an unknown flag
    assert reason(_frame_with(step, head + 21, np.array([np.nan]).tobytes()), Step) == Reject.NON_FINITE
    assert reason(_frame_with(step, head + 29, np.array([np.inf]).tobytes()), Step) == Reject.NON_FINITE
    assert reason(step[:-4], Step) == Reject.SHAPE                                # arrays one float short
    assert reason(step + b"\0" * 4, Step) == Reject.SHAPE                         # one float too many
    assert reason(_frame_with(step, head + 39, b"\x03\x00"), Step) == Reject.SHAPE  # D = 3 for 2 columns
    assert reason(_frame_with(step, len(step) - 4, np.array([np.nan], "<f4").tobytes()), Step) == Reject.NON_FINITE
    assert reason(_frame_with(step, head, np.array([-3], "<i4").tobytes()), Step) == Reject.SENDER  # no such role
    assert reason(step, Step, src="topology") == Reject.SENDER
    assert reason(action, Action, src=1) == Reject.SENDER
    assert reason(action[:-1], Action, src=2) == Reject.SHAPE
    assert reason(_frame_with(action, len(action) - 4, np.array([np.inf], "<f4").tobytes()), Action, 2) \
        == Reject.NON_FINITE


# --- receiver-side checks ------------------------------------------------------------------------------------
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


def test_params_travel_as_a_frame_with_a_directory_and_aligned_raw_float32():
    actor, lam = np.linspace(-1, 1, 5, dtype=np.float32), np.array([1.5], np.float32)
    payload = encode(Params(round=9, tensors={"actor": actor, "lambda": lam}), "r1", 3)
    # header 6 + run id 2, src/round/groups 4 + 8 + 1, directory (1 + 5 + 4) + (1 + 6 + 4) = 21: 42 bytes, padded to
    # 44; then 5 + 1 float32
    assert payload[:8] == b"DPFP" + bytes([SCHEMA_VERSION, 2]) + b"r1"
    assert m._PARAMS_FIXED.unpack_from(payload, 8) == (3, 9, 2)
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
    assert reason(good[:directory + 3], Params, 1) == Reject.FIELD                       # ends inside the directory
    assert reason(_frame_with(good, head + 12, b"\x09"), Params, 1) == Reject.FIELD      # 9 groups listed, 2 there
    assert reason(_frame_with(good, directory + 1, b"\xff"), Params, 1) == Reject.FIELD  # a name not UTF-8
    assert reason(_frame_with(good, directory + 7, b"a"), Params, 1) == Reject.FIELD     # "a" twice
    assert reason(good[:-4], Params, 1) == Reject.SHAPE                                  # one float short
    assert reason(_frame_with(good, directory + 2, (4).to_bytes(4, "little")), Params, 1) == Reject.SHAPE
    assert reason(_frame_with(good, len(good) - 8, np.array([np.nan], "<f4").tobytes()), Params, 1) \
        == Reject.NON_FINITE
    assert reason(good, Params, 2) == Reject.SENDER
    assert reason(good, Step) == Reject.MSG_TYPE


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
