"""What the wire-message tests share: one valid sample of every message type and the raw-payload builders that
craft what ``encode`` would never write (tests/conftest.py puts this folder on sys.path)."""

import msgpack
import numpy as np
import pytest

from swarm_proto import messages as m
from swarm_proto.messages import (SCHEMA_VERSION, Ack, Action, Control, Neighbours, Params, ProtocolError, Ready,
                                  Stats, Step, Verdict, decode)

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


def assert_same(a, b):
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


def envelope(msg_type="control", body=None, v=SCHEMA_VERSION, run=RUN, src="env"):
    body = {"command": "stop", "episode": 1} if body is None else body
    return {"v": v, "type": msg_type, "run": run, "src": src, "body": body}


def pack(obj):
    return msgpack.packb(obj, default=m._pack_default, use_bin_type=True)


def ext_type(dtype, shape, raw):
    return msgpack.ExtType(1, msgpack.packb([dtype, shape, raw], use_bin_type=True))


def reason(payload, expect, src="env"):
    with pytest.raises(ProtocolError) as info:
        decode(payload, expect, RUN, src)
    return info.value.reason
