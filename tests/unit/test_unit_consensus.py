"""One consensus step (Algorithm 1, lines 20-31), failed links, convergence and the parameter sketch."""

import numpy as np
import pytest

from swarm_consensus.sketch import Sketch
from swarm_consensus.mixing import disagreement, mix
from swarm_consensus.graph import metropolis_weights, neighbours_of


def _path3_weights():
    # path 0-1-2, degrees [1, 2, 1]: links 1/3, w00 = w22 = 2/3, w11 = 1/3
    return np.array([[2 / 3, 1 / 3, 0], [1 / 3, 1 / 3, 1 / 3], [0, 1 / 3, 2 / 3]])


def test_mix_hand_numbers():
    own = {"a": np.array([2.0, 0.0]), "b": np.array([1.0])}
    received = {1: {"a": np.array([4.0, 8.0]), "b": np.array([3.0])},
                2: {"a": np.array([-2.0, 2.0]), "b": np.array([0.0])}}
    out, w_self = mix(own, received, {1: 0.25, 2: 0.5}, 0.25)
    # a: 0.25*[2, 0] + 0.25*[4, 8] + 0.5*[-2, 2] = [0.5 + 1 - 1, 0 + 2 + 1] = [0.5, 3]
    # b: 0.25*1 + 0.25*3 + 0.5*0 = 1
    np.testing.assert_allclose(out["a"], [0.5, 3.0])
    np.testing.assert_allclose(out["b"], [1.0])
    assert w_self == 0.25


def test_one_consensus_step_of_all_agents_equals_w_times_x():
    w = _path3_weights()
    x = [3.0, 0.0, 6.0]
    adj = w > 0
    np.fill_diagonal(adj, False)
    new = []
    for i in range(3):
        nbrs, nw, sw = neighbours_of(adj, w, i)
        out, _ = mix({"x": np.array([x[i]])}, {j: {"x": np.array([x[j]])} for j in nbrs},
                     dict(zip(nbrs, nw)), sw)
        new.append(out["x"][0])
    # x0 = 2/3*3 + 1/3*0 = 2 ; x1 = (3 + 0 + 6)/3 = 3 ; x2 = 1/3*0 + 2/3*6 = 4
    np.testing.assert_allclose(new, [2.0, 3.0, 4.0])
    assert np.mean(new) == pytest.approx(3.0)  # (3 + 0 + 6)/3 preserved


def test_missing_neighbour_weight_goes_to_self():
    # agent 1 of the path, neighbour 2 failed: w_self = 1/3 + 1/3 = 2/3 ; x1 = 2/3*0 + 1/3*3 = 1
    out, w_self = mix({"x": np.array([0.0])}, {0: {"x": np.array([3.0])}}, {0: 1 / 3, 2: 1 / 3}, 1 / 3)
    assert w_self == pytest.approx(2 / 3)
    np.testing.assert_allclose(out["x"], [1.0])
    assert w_self + 1 / 3 == pytest.approx(1.0)  # row still stochastic over self + received


def test_all_neighbours_missing_keeps_own_vector():
    own = {"x": np.array([1.5, -2.0], np.float32)}
    out, w_self = mix(own, {}, {1: 0.2, 2: 0.3}, 0.5)
    assert w_self == pytest.approx(1.0)
    np.testing.assert_array_equal(out["x"], own["x"])


def test_mix_keeps_dtype():
    out, _ = mix({"x": np.array([1.0], np.float32)}, {1: {"x": np.array([2.0], np.float32)}}, {1: 0.5}, 0.5)
    assert out["x"].dtype == np.float32
    assert out["x"][0] == 1.5


def _ring_with_chord(n):
    adj = np.zeros((n, n), bool)
    for i in range(n):
        adj[i, (i + 1) % n] = adj[(i + 1) % n, i] = True
    adj[0, n // 2] = adj[n // 2, 0] = True
    return adj


def test_repeated_mixing_preserves_average_and_shrinks_disagreement():
    rng = np.random.default_rng(0)
    n = 6
    adj = _ring_with_chord(n)
    w = metropolis_weights(adj)
    x = rng.normal(size=(n, 4))
    avg = x.mean(axis=0)
    history = [disagreement(x)]
    for _ in range(40):
        new = np.empty_like(x)
        for i in range(n):
            nbrs, nw, sw = neighbours_of(adj, w, i)
            out, _ = mix({"x": x[i]}, {j: {"x": x[j]} for j in nbrs}, dict(zip(nbrs, nw)), sw)
            new[i] = out["x"]
        x = new
        np.testing.assert_allclose(x.mean(axis=0), avg, atol=1e-12)
        history.append(disagreement(x))
    assert all(b <= a + 1e-12 for a, b in zip(history, history[1:]))
    assert history[5] < history[0]
    assert history[-1] < 0.01 * history[0]


def test_disagreement_hand_numbers():
    # rows [0,0], [2,0], [1,3]: mean [1,1]; deviations [-1,-1], [1,-1], [0,2] -> norms √2, √2, 2 -> max 2
    assert disagreement(np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]])) == pytest.approx(2.0)
    assert disagreement(np.ones((4, 3))) == 0.0
    assert disagreement(np.zeros((0, 3))) == 0.0


def test_sketch_hand_numbers():
    sk = Sketch(3, 2)
    np.testing.assert_array_equal(sk.bucket, [0, 1, 0])     # h(p) = p mod 2
    sk.sign = np.array([1.0, -1.0, -1.0], np.float32)
    # d0 = +1*1 + (-1)*3 = -2 ; d1 = -1*2 = -2
    np.testing.assert_array_equal(sk(np.array([1.0, 2.0, 3.0])), [-2.0, -2.0])
    sk = Sketch(5, 2)
    sk.sign = np.array([1.0, 1.0, -1.0, 1.0, -1.0], np.float32)
    # buckets 0 1 0 1 0: d0 = 1 - 3 - 5 = -7 ; d1 = 2 + 4 = 6
    np.testing.assert_array_equal(sk(np.array([1.0, 2.0, 3.0, 4.0, 5.0])), [-7.0, 6.0])
    np.testing.assert_array_equal(Sketch(1, 4)(np.array([2.0])), [2.0 * Sketch(1, 4).sign[0], 0, 0, 0])


def test_sketch_is_the_same_for_every_agent_and_linear():
    rng = np.random.default_rng(1)
    s1, s2 = Sketch(1000, 256), Sketch(1000, 256)
    np.testing.assert_array_equal(s1.bucket, s2.bucket)
    np.testing.assert_array_equal(s1.sign, s2.sign)
    x, y = rng.normal(size=1000), rng.normal(size=1000)
    lhs = s1(2.0 * x - 3.0 * y)
    rhs = 2.0 * s1(x) - 3.0 * s1(y)
    assert lhs.shape == (256,) and lhs.dtype == np.float32
    np.testing.assert_allclose(lhs, rhs, rtol=1e-4, atol=1e-4)


def test_sketch_disagreement_estimate_within_factor_two():
    rng = np.random.default_rng(2)
    xs = rng.normal(size=(5, 2000)) + rng.normal(size=2000)  # shared part plus per-agent spread
    sk = Sketch(2000, 256)
    exact = disagreement(xs)
    est = disagreement(np.stack([sk(x) for x in xs]))
    assert exact > 0
    assert 0.5 * exact <= est <= 2.0 * exact


def test_self_centred_clipping_bounds_an_outliers_pull():
    own = {"x": np.array([0.0, 0.0], np.float32)}
    received = {1: {"x": np.array([3.0, 4.0], np.float32)},      # ‖diff‖ = 5 -> clipped to 1: (0.6, 0.8)
                2: {"x": np.array([0.1, 0.0], np.float32)}}      # small difference kept as it is
    mixed, w_self = mix(own, received, {1: 0.25, 2: 0.25}, 0.5, clip=1.0)
    # x_i + 0.25 (0.6, 0.8) + 0.25 (0.1, 0) = (0.175, 0.2)
    np.testing.assert_allclose(mixed["x"], [0.175, 0.2], rtol=1e-6)
    assert w_self == 0.5
    plain, _ = mix(own, received, {1: 0.25, 2: 0.25}, 0.5, clip=100.0)   # no difference reaches the bound
    # = plain average: 0.25 (3, 4) + 0.25 (0.1, 0) = (0.775, 1.0)
    np.testing.assert_allclose(plain["x"], [0.775, 1.0], rtol=1e-6)
