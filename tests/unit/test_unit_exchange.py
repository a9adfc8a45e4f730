"""One consensus round as an object (agent_node/exchange.py), without Zenoh: the checks on a neighbour's parameters,
the pushes and verdicts it sends, and the mix it makes, against numbers worked out by hand."""
import numpy as np
import pytest

from agent_node.exchange import ParameterExchange, check_params, poisoned
from agent_node.node import AgentNode
from swarm_proto.messages import Ack, Params, ProtocolError, Reject, RejectCounter, decode

SHAPES = {"actor": (4,), "critic_r": (3,)}


def params(round_k=5, actor=np.ones(4, np.float32), critic=np.ones(3, np.float32)):
    return Params(round=round_k, tensors={"actor": actor, "critic_r": critic})


def test_good_parameters_pass():
    assert set(check_params(params(), 5, SHAPES, 100.0)) == {"actor", "critic_r"}


@pytest.mark.parametrize("lam, ok", [(0.0, True), (1.65, True), (10.0, True), (10.00005, True), (10.01, False),
                                     (777.0, False), (-0.5, False)])
def test_a_neighbours_lambda_must_lie_in_the_projection_set(lam, ok):
    # λ_max = 10: Γ_λ projects onto [0, 10], so no honest agent serves λ outside it (issue 20: λ = 777 spread); a
    # float32 mix of values at λ_max can land a few ulps above it (100.0000076 seen at λ_max = 100): 1e-5 of slack
    shapes = {**SHAPES, "lambda": (1,)}
    p = Params(round=5, tensors={**params().tensors, "lambda": np.array([lam], np.float32)})
    if ok:
        assert check_params(p, 5, shapes, 100.0, lambda_max=10.0)["lambda"][0] == np.float32(lam)
    else:
        with pytest.raises(ProtocolError) as err:
            check_params(p, 5, shapes, 100.0, lambda_max=10.0)
        assert err.value.reason is Reject.RANGE


@pytest.mark.parametrize("bad, reason", [
    (params(round_k=4), Reject.STALE),
    (params(round_k=6), Reject.FIELD),
    (Params(round=5, tensors={"actor": np.ones(4, np.float32)}), Reject.FIELD),
    (params(actor=np.ones(5, np.float32)), Reject.SHAPE),
    (params(actor=np.ones(4, np.float64)), Reject.DTYPE),
    (params(actor=np.full(4, 60.0, np.float32)), Reject.NORM),     # ‖(60, 60, 60, 60)‖ = 120 > 100
])
def test_bad_parameters_are_rejected_with_a_reason(bad, reason):
    with pytest.raises(ProtocolError) as err:
        check_params(bad, 5, SHAPES, 100.0)
    assert err.value.reason is reason


@pytest.mark.parametrize("actor, critic, ok", [
    (np.full(4, 3.0, np.float32), np.ones(3, np.float32), True),     # ‖(2,2,2,2)‖ = 4 <= 2 · ‖(1,1,1,1)‖ = 4
    (np.full(4, 3.01, np.float32), np.ones(3, np.float32), False),   # 4.02 > 4
    (np.ones(4, np.float32), np.full(3, 3.01, np.float32), False),   # ‖(2.01,2.01,2.01)‖ = 2.01 √3 > 2 √3
    (np.ones(4, np.float32), np.full(3, 2.99, np.float32), True),    # 1.99 √3 <= 2 · ‖(1,1,1)‖ = 2 √3
])
def test_parameters_far_from_our_own_are_rejected(actor, critic, ok):
    # d = 2: each group must lie within 2 max(‖x_i‖, 1) of ours; our actor (1,1,1,1) has norm 2, critic (1,1,1) √3
    own = {"actor": np.ones(4, np.float32), "critic_r": np.ones(3, np.float32)}
    p = params(actor=actor, critic=critic)
    if ok:
        assert set(check_params(p, 5, SHAPES, 100.0, own=own, max_distance=2.0)) == {"actor", "critic_r"}
        assert set(check_params(p, 5, SHAPES, 100.0, own=own, max_distance=0.0)) == {"actor", "critic_r"}
    else:
        with pytest.raises(ProtocolError) as err:
            check_params(p, 5, SHAPES, 100.0, own=own, max_distance=2.0)
        assert err.value.reason is Reject.FAR
        check_params(p, 5, SHAPES, 100.0, own=own)      # off by default: accepted


def test_a_small_own_norm_still_leaves_room():
    # ‖x_i‖ = 0: the bound is d · 1, so a neighbour at distance 1.5 passes with d = 2 and fails with d = 1
    own = {"actor": np.zeros(4, np.float32), "critic_r": np.zeros(3, np.float32)}
    p = params(actor=np.full(4, 0.75, np.float32), critic=np.zeros(3, np.float32))
    check_params(p, 5, SHAPES, 100.0, own=own, max_distance=2.0)
    with pytest.raises(ProtocolError, match="far"):
        check_params(p, 5, SHAPES, 100.0, own=own, max_distance=1.0)


class Wire:
    """What a round said: pushes (to, payload) and verdicts (to, round, got)."""

    def __init__(self):
        self.pushes, self.verdicts = [], []


def exchange(agent, neighbours, weights, self_weight, value, wire, symmetric=True, alive=None, dropped=()):
    own = {"actor": np.full(4, value, np.float32), "critic_r": np.full(3, -value, np.float32)}
    return ParameterExchange(
        round_k=5, agent=agent, run_id="r", neighbours=neighbours, weights=weights, self_weight=self_weight, own=own,
        shapes=SHAPES, max_norm=1e6, symmetric=symmetric, alive=set(range(3)) if alive is None else alive,
        rejects=RejectCounter("test"), send_params=lambda js, p: wire.pushes.extend((j, p) for j in js),
        send_verdict=lambda j, k, got: wire.verdicts.append((j, k, got)), dropped_in_transport=lambda j: j in dropped)


def test_a_path_of_three_mixes_with_metropolis_weights_by_hand():
    # path 0 - 1 - 2: degrees 1, 2, 1; w(0,1) = w(1,2) = 1/(1+max(d_i, d_j)) = 1/3; w(0,0) = 2/3, w(1,1) = 1/3
    wires = [Wire(), Wire(), Wire()]
    ex = [exchange(0, [1], {1: 1 / 3}, 2 / 3, 3.0, wires[0]),
          exchange(1, [0, 2], {0: 1 / 3, 2: 1 / 3}, 1 / 3, 6.0, wires[1]),
          exchange(2, [1], {1: 1 / 3}, 2 / 3, 9.0, wires[2])]
    for e in ex:
        e.start()
    assert [j for j, _ in wires[1].pushes] == [0, 2] and [j for j, _ in wires[0].pushes] == [1]
    for sender, wire in enumerate(wires):   # deliver every push, then every verdict
        for to, payload in wire.pushes:
            ex[to].offer(sender, decode(payload, Params, "r", sender))
    assert wires[0].verdicts == [(1, 5, True)] and sorted(wires[1].verdicts) == [(0, 5, True), (2, 5, True)]
    for sender, wire in enumerate(wires):
        for to, _, got in wire.verdicts:
            ex[to].on_verdict(sender, got)
    assert all(e.arrived() for e in ex)
    mixed = [e.finish()[0] for e in ex]
    # x0 = 2/3·3 + 1/3·6 = 4; x1 = (3 + 6 + 9)/3 = 6; x2 = 1/3·6 + 2/3·9 = 8; the network average 6 is kept
    np.testing.assert_allclose([m["actor"][0] for m in mixed], [4.0, 6.0, 8.0], rtol=1e-6)
    np.testing.assert_allclose([m["critic_r"][2] for m in mixed], [-4.0, -6.0, -8.0], rtol=1e-6)


def test_a_link_only_one_end_got_is_dropped_at_both_ends():
    wa, wb = Wire(), Wire()
    a = exchange(0, [1], {1: 0.5}, 0.5, 2.0, wa)
    b = exchange(1, [0], {0: 0.5}, 0.5, 4.0, wb, dropped={0})   # b loses a's parameters in transport
    a.start(), b.start()
    a.offer(1, decode(wb.pushes[0][1], Params, "r", 1))   # a got b's and says so
    b.offer(0, decode(wa.pushes[0][1], Params, "r", 0))   # b's copy is dropped: no verdict yet
    assert wa.verdicts == [(1, 5, True)] and wb.verdicts == []
    b.on_verdict(0, True)
    assert b.arrived()
    b.give_up()                                            # b tells a the link failed
    assert wb.verdicts == [(0, 5, False)]
    a.on_verdict(1, False)
    mixed_a, report_a = a.finish()
    mixed_b, report_b = b.finish()
    # both keep their own vectors: the failed link's weight went to self at both ends
    assert mixed_a["actor"][0] == 2.0 and mixed_b["actor"][0] == 4.0
    assert report_a.dropped_by_peer == 1 and report_a.self_weight == 1.0 and report_b.dropped_in_transport == 1
    assert report_a.missing == [1] and report_b.missing == [0]


def test_a_dead_neighbour_is_not_waited_for_and_gets_nothing():
    w = Wire()
    e = exchange(0, [1, 2], {1: 0.25, 2: 0.25}, 0.5, 1.0, w, alive={0, 1})
    e.start()
    assert [j for j, _ in w.pushes] == [1]
    assert e.pending == {1}
    e.gone(1)
    assert e.pending == set() and e.arrived()


def test_a_neighbour_that_dies_after_its_push_is_not_waited_for_its_verdict():
    # agent 1 pushed its round-5 parameters and was killed before saying whether it got ours: its verdict will
    # never come, so the round ends when its liveliness goes, not after round timeout + verdict grace
    wa, wb = Wire(), Wire()
    alive = {0, 1}
    a = exchange(0, [1], {1: 0.5}, 0.5, 2.0, wa, alive=alive)
    b = exchange(1, [0], {0: 0.5}, 0.5, 4.0, wb)
    a.start(), b.start()
    a.offer(1, decode(wb.pushes[0][1], Params, "r", 1))
    assert wa.verdicts == [(1, 5, True)] and not a.arrived()   # alive: its verdict is still to come
    alive.discard(1)   # what AgentLink does when the token goes, before it calls gone()
    a.gone(1)
    assert a.arrived() and a.verdicts_in()
    mixed, report = a.finish()
    # unconfirmed, the link is dropped as for any peer that never said: the dead agent mixes nothing either
    assert mixed["actor"][0] == 2.0 and report.self_weight == 1.0
    assert report.dropped_by_peer == 1 and report.arrived == [1] and report.missing == [1]


def test_pushes_from_outsiders_and_repeats_are_rejected():
    w = Wire()
    e = exchange(0, [1], {1: 0.5}, 0.5, 1.0, w)
    with pytest.raises(ProtocolError) as err:
        e.offer(2, params())
    assert err.value.reason is Reject.NOT_NEIGHBOUR
    e.offer(1, params())
    with pytest.raises(ProtocolError) as err:
        e.offer(1, params())
    assert err.value.reason is Reject.DUPLICATE
    with pytest.raises(ProtocolError) as err:
        e.on_verdict(2, True)
    assert err.value.reason is Reject.NOT_NEIGHBOUR


@pytest.mark.parametrize("settings", ["not json", "[1, 2]", '{"run": 3}'])
def test_a_spec_reply_with_unreadable_settings_is_rejected(settings):
    with pytest.raises(ProtocolError) as err:
        AgentNode.read_spec(Ack(episode=0, n_agents=3, obs_dim=4, act_dim=2, settings=settings))
    assert err.value.reason is Reject.FIELD


def test_a_spec_reply_with_settings_or_none_is_read():
    for settings in ("", '{"run": {"n_agents": 3}}'):
        ack = Ack(episode=0, n_agents=3, obs_dim=4, act_dim=2, settings=settings)
        assert AgentNode.read_spec(ack) is ack


def test_the_dual_step_stops_at_lambda_max():
    import math

    import torch

    from agent_node.config import LearnerConfig
    from agent_node.learner import Learner
    torch.set_num_threads(1)
    cfg = LearnerConfig(hidden=8, batch_size=4, lambda_max=2.0, lr_lambda=10.0, cost_threshold=-100.0).resolved("formation")
    lr = Learner(agent=0, n_agents=2, obs_dim=3, act_dim=2, cfg=cfg, episode_length=25, seed=0)
    with torch.no_grad():
        lr.log_lambda.fill_(math.log(1.99))
    rng = np.random.default_rng(0)
    batch = {"obs": rng.random((4, 2, 3), dtype=np.float32), "act": rng.random((4, 2, 2), dtype=np.float32),
             "next_obs": rng.random((4, 2, 3), dtype=np.float32), "reward": np.zeros(4, np.float32),
             "cost": np.full(4, 100.0, np.float32), "terminated": np.zeros(4, bool)}
    for _ in range(5):   # cost far above b̄ = -100 and a large dual step push λ up; Γ_λ holds it at λ_max = 2
        lr.update(batch)
    assert lr.lam == pytest.approx(2.0, rel=1e-6)


def test_a_poisoning_agent_serves_lambda_max_and_groups_moved_by_scale_times_their_norm():
    own = {"actor": np.array([3.0, 4.0], np.float32), "critic_r": np.zeros(3, np.float32),
           "lambda": np.array([1.65], np.float32)}
    served = poisoned(own, lambda_max=100.0, scale=10.0, rng=np.random.default_rng(0))
    assert served["lambda"].tolist() == [100.0]                       # the edge of [0, λ_max]: passes `range`
    assert np.linalg.norm(served["actor"] - own["actor"]) == pytest.approx(50.0, rel=1e-5)   # 10 · ‖(3, 4)‖
    assert np.linalg.norm(served["critic_r"]) == pytest.approx(10.0, rel=1e-5)               # 10 · max(0, 1)
    assert all(served[k].dtype == np.float32 for k in own)
    assert own["actor"].tolist() == [3.0, 4.0]                        # its own vectors are left alone
    # every default check passes (λ_max 100, norm cap 1e4); --max-param-distance 5 catches both moved groups
    shapes = {k: v.shape for k, v in own.items()}
    check_params(Params(round=5, tensors=served), 5, shapes, 1e4, lambda_max=100.0)
    with pytest.raises(ProtocolError, match="far"):
        check_params(Params(round=5, tensors=served), 5, shapes, 1e4, lambda_max=100.0, own=own, max_distance=5.0)
