"""An agent's checks on a neighbour's parameters: the wrong round, groups, shapes or an absurd norm are rejected
with a named reason (and so treated as a failed link). No session is opened: these are the node's pure checks."""
import numpy as np
import pytest

from agent_node.config import LearnerConfig
from agent_node.node import AgentNode
from swarm_proto.config import RunConfig
from swarm_proto.messages import Ack, Params, ProtocolError, Reject
from swarm_proto.session import NetConfig


@pytest.fixture
def node():
    n = AgentNode(RunConfig(n_agents=3), NetConfig(), LearnerConfig(max_param_norm=100.0).resolved("formation"), 0)
    n.shapes = {"vectors": {"actor": (4,), "critic_r": (3,)}}
    return n


def params(round_k=5, actor=np.ones(4, np.float32), critic=np.ones(3, np.float32)):
    return Params(round=round_k, tensors={"actor": actor, "critic_r": critic})


def test_good_parameters_pass(node):
    assert set(node._check_params(params(), 5)) == {"actor", "critic_r"}


@pytest.mark.parametrize("bad, reason", [
    (params(round_k=4), Reject.STALE),
    (params(round_k=6), Reject.FIELD),
    (Params(round=5, tensors={"actor": np.ones(4, np.float32)}), Reject.FIELD),
    (params(actor=np.ones(5, np.float32)), Reject.SHAPE),
    (params(actor=np.ones(4, np.float64)), Reject.DTYPE),
    (params(actor=np.full(4, 60.0, np.float32)), Reject.NORM),     # ‖(60, 60, 60, 60)‖ = 120 > 100
])
def test_bad_parameters_are_rejected_with_a_reason(node, bad, reason):
    with pytest.raises(ProtocolError) as err:
        node._check_params(bad, 5)
    assert err.value.reason is reason


@pytest.mark.parametrize("settings", ["not json", "[1, 2]", '{"run": 3}'])
def test_a_spec_reply_with_unreadable_settings_is_rejected(settings):
    with pytest.raises(ProtocolError) as err:
        AgentNode.read_spec(Ack(episode=0, n_agents=3, obs_dim=4, act_dim=2, settings=settings))
    assert err.value.reason is Reject.FIELD


def test_a_spec_reply_with_settings_or_none_is_read():
    for settings in ("", '{"run": {"n_agents": 3}}'):
        ack = Ack(episode=0, n_agents=3, obs_dim=4, act_dim=2, settings=settings)
        assert AgentNode.read_spec(ack) is ack
