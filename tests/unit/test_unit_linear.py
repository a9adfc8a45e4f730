"""The theoretical DPDAC learner (6)-(8): features, softmax actor and its score, TD, dual step and projection,
consensus vectors, checkpoints, the unconstrained and centralized variants. Hand numbers throughout."""

import math

import numpy as np
import pytest

from agent_node.linear import (Adam, CentralizedLinearDPDAC, LinearConfig, LinearDPDAC, joint_features,
                               softmax_rows)
from swarm_tasks.toy import local_states, toy_observations


def _learner(n=2, agent=0, seed=0, **kw):
    obs_dim = n + 1
    return LinearDPDAC(agent=agent, n_agents=n, obs_dim=obs_dim, n_actions=2, cfg=LinearConfig(**kw), seed=seed)


def _obs(n=2):
    return toy_observations(local_states(n))  # N = 2: s = (1, -1); o_1 = (1, 1, -1), o_2 = (-1, 1, -1)


def test_feature_vector_by_hand_n2():
    obs = _obs(2)
    np.testing.assert_allclose(obs, [[1, 1, -1], [-1, 1, -1]], atol=1e-12)
    # φ(s, a) = concat[s_1, one-hot(a_1), s_2, one-hot(a_2)]
    np.testing.assert_allclose(joint_features(obs, [1, 0], 2), [1, 0, 1, -1, 1, 0], atol=1e-12)
    np.testing.assert_allclose(joint_features(obs, [0, 1], 2), [1, 1, 0, -1, 0, 1], atol=1e-12)
    lr = _learner()
    np.testing.assert_allclose(lr.features(obs, np.array([1, 1])), [1, 0, 1, -1, 0, 1], atol=1e-12)
    assert lr.n_features == 6


def test_softmax_probabilities_by_hand():
    lr = _learner()
    # θ = (W, c), W (2 x 3), c (2,): logits = W o + c
    w = np.array([[0.5, -1.0, 0.0], [1.0, 2.0, 0.5]])
    c = np.array([0.1, -0.3])
    lr.theta = np.concatenate([w.ravel(), c])
    o = np.array([1.0, 1.0, -1.0])
    logits = np.array([0.5 - 1.0 + 0.1, 1.0 + 2.0 - 0.5 - 0.3])  # [-0.4, 2.2]
    expected = np.exp(logits) / np.exp(logits).sum()
    np.testing.assert_allclose(lr.probs(o), expected, rtol=1e-12)
    np.testing.assert_allclose(softmax_rows(np.array([[1000.0, 1000.0]])), [[0.5, 0.5]])  # stable
    # zero parameters: the uniform policy; stacks of observations work too
    lr.theta[:] = 0
    np.testing.assert_allclose(lr.probs(_obs(2)), 0.5)


@pytest.mark.parametrize("action", [0, 1])
def test_actor_score_against_finite_differences(action):
    rng = np.random.default_rng(3)
    lr = _learner(n=4)
    lr.theta = rng.normal(size=lr.n_actor)
    o = _obs(4)[2]
    analytic = lr.grad_log_prob(o, action)
    numeric = np.zeros_like(analytic)
    h = 1e-6
    for k in range(len(numeric)):
        for sgn in (1, -1):
            lr.theta[k] += sgn * h
            numeric[k] += sgn * lr.log_prob(o, action) / (2 * h)
            lr.theta[k] -= sgn * h
    np.testing.assert_allclose(analytic, numeric, atol=1e-7)


def test_centralized_score_is_the_shared_policy_score():
    """Centralized: Σ_j ∇ log π_θ(a_j|o_j), checked by finite differences of Σ_j log π_θ(a_j|o_j)."""
    rng = np.random.default_rng(4)
    c = CentralizedLinearDPDAC(n_agents=4, obs_dim=5, n_actions=2, cfg=LinearConfig(), seed=0)
    c.theta = rng.normal(size=c.n_actor)
    obs, a = _obs(4), np.array([1, 0, 0, 1])
    analytic = c._actor_score(obs, a)
    numeric = np.zeros_like(analytic)
    for k in range(len(numeric)):
        for sgn in (1, -1):
            c.theta[k] += sgn * 1e-6
            numeric[k] += sgn * np.sum(c.log_prob(obs, a)) / 2e-6
            c.theta[k] -= sgn * 1e-6
    np.testing.assert_allclose(analytic, numeric, atol=1e-7)
    # the decentralized agent's (7) score is N ψ_i of its own action only
    d = _learner(n=4, agent=2)
    d.theta = c.theta.copy()
    np.testing.assert_allclose(d._actor_score(obs, a), 4 * d.grad_log_prob(obs[2], a[2]))


def test_adam_by_hand():
    opt = Adam(2, 0.9, 0.999, 1e-8)
    g1 = np.array([2.0, -0.5])
    # step 1: m̂ = g, v̂ = g², increment = lr g / |g|
    np.testing.assert_allclose(opt.step(g1, 0.1), [0.1, -0.1], rtol=1e-6)
    g2 = np.array([1.0, 0.5])
    m = 0.9 * 0.1 * g1 + 0.1 * g2
    v = 0.999 * 0.001 * g1 ** 2 + 0.001 * g2 ** 2
    expected = 0.1 * (m / (1 - 0.81)) / (np.sqrt(v / (1 - 0.999 ** 2)) + 1e-8)
    np.testing.assert_allclose(opt.step(g2, 0.1), expected, rtol=1e-9)


def test_td_update_terminal_hand_example():
    """(6) at a terminal step: δ^r = r − Q^r(s, a); Adam's first step is lr · sign(δ φ) per coordinate."""
    lr = _learner(lr_critic=0.05, cost_threshold=1.0)
    obs, a = _obs(2), np.array([1, 0])
    info = lr.update(obs, a, 2.0, 1.0, obs, True)
    assert info["td_r"] == pytest.approx(2.0) and info["td_c"] == pytest.approx(1.0)
    phi = np.array([1, 0, 1, -1, 1, 0], dtype=float)
    np.testing.assert_allclose(lr.omega_r, 0.05 * np.sign(2.0 * phi), rtol=1e-6)
    np.testing.assert_allclose(lr.omega_c, 0.05 * np.sign(1.0 * phi), rtol=1e-6)
    # the next TD error uses the updated critic: Q^r(s, a) = φ·ω = 0.05 (1 + 1 + 1 + 1) = 0.2
    info = lr.update(obs, a, 2.0, 1.0, obs, True)
    assert info["q_r"] == pytest.approx(0.2, rel=1e-6) and info["td_r"] == pytest.approx(1.8, rel=1e-6)


def test_td_error_non_terminal_hand_example():
    """δ^r = r + γ(Q^r(s', a') − N α log π_θi(a'_i|o'_i)) − Q^r(s, a), δ^c = c + γ Q^c(s', a') − Q^c(s, a).

    ω gives the same weight to both actions of each agent and θ = 0 (uniform policy), so Q(s', a') and
    log π(a'_i|o'_i) = log 1/2 do not depend on the sampled a'."""
    lr = _learner(gamma=0.9, alpha=0.01)
    lr.omega_r = np.array([1.0, 0.5, 0.5, 2.0, -1.0, -1.0])
    lr.omega_c = np.array([0.0, 3.0, 3.0, 1.0, 0.0, 0.0])
    obs, a = _obs(2), np.array([0, 1])
    q_r = 1.0 * 1 + 0.5 + 2.0 * -1 - 1.0      # s_1 w + w^{a_1} + s_2 w + w^{a_2} = -1.5
    q_c = 0.0 + 3.0 + -1.0 + 0.0              # = 2.0
    next_obs = obs                            # Q(s', a') = Q(s, ·) for every a'
    info = lr.update(obs, a, 1.0, 0.5, next_obs, False)
    expected_r = 1.0 + 0.9 * (q_r - 2 * 0.01 * math.log(0.5)) - q_r
    expected_c = 0.5 + 0.9 * q_c - q_c
    assert info["q_r"] == pytest.approx(q_r) and info["q_c"] == pytest.approx(q_c)
    assert info["td_r"] == pytest.approx(expected_r) and info["td_c"] == pytest.approx(expected_c)


def test_actor_step_follows_7():
    """η_i = Q^r − α Σ_j log π_θi(a_j|o_j) − λ_i Q^c; the step is Adam's on N η_i ψ_i (first: lr · sign)."""
    lr = _learner(n=2, agent=1, lr_actor=0.02, alpha=0.01, lambda_init=0.5)
    lr.omega_r = np.array([0.0, 0.0, 1.0, 0.0, 0.0, -1.0])
    lr.omega_c = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 1.0])
    obs, a = _obs(2), np.array([1, 1])
    q_r, q_c = 1.0 - 1.0, 1.0 + 1.0
    eta = q_r - 0.01 * 2 * math.log(0.5) - 0.5 * q_c
    direction = 2 * eta * lr.grad_log_prob(obs[1], 1)
    theta0 = lr.theta.copy()
    info = lr.update(obs, a, 0.0, 0.0, obs, True)
    assert info["eta"] == pytest.approx(eta)
    np.testing.assert_allclose(lr.theta - theta0, 0.02 * np.sign(direction), rtol=1e-6, atol=1e-12)


def test_dual_step_is_8_and_projected_into_range():
    """λ̃ = Γ[λ − β_λ (b − Ê Q^c(s̃, ã))], Γ onto [0, λ_max]; Q^c here is the constant 3."""
    obs = _obs(2)
    lr = _learner(lr_lambda=0.1, lambda_init=1.0, lambda_max=2.0, cost_threshold=2.5)
    lr.omega_c = np.array([0.0, 1.5, 1.5, 0.0, 1.5, 1.5])  # Q^c(s, a) = 3 for every a
    info = lr.update(obs, np.array([0, 0]), 0.0, 3.0, obs, True)
    assert info["mc_cost"] == pytest.approx(3.0)
    assert lr.lam == pytest.approx(1.0 - 0.1 * (2.5 - 3.0))  # 1.05
    big = _learner(lr_lambda=10.0, lambda_init=1.0, lambda_max=2.0, cost_threshold=0.0)
    big.omega_c = lr.omega_c.copy()
    big.update(obs, np.array([0, 0]), 0.0, 3.0, obs, True)
    assert big.lam == 2.0  # 1 + 10 * 3 projected down to λ_max
    small = _learner(lr_lambda=10.0, lambda_init=1.0, lambda_max=2.0, cost_threshold=10.0)
    small.omega_c = lr.omega_c.copy()
    small.update(obs, np.array([0, 0]), 0.0, 3.0, obs, True)
    assert small.lam == 0.0  # 1 − 10 * 7 projected up to 0
    small.load_consensus_vectors({**small.consensus_vectors(), "lambda": np.array([5.0], np.float32)})
    assert small.lam == 2.0
    assert small._project(-1e-9) == 0.0 and small._project(1.3) == 1.3


def test_dual_monte_carlo_estimate_matches_the_exact_expectation():
    rng = np.random.default_rng(7)
    lr = _learner(n=4)
    lr.theta = rng.normal(size=lr.n_actor)
    lr.omega_c = rng.normal(size=lr.n_features)
    obs = _obs(4)
    lr._note_rho(obs)
    w = lr.omega_c.reshape(4, 3)
    p = lr.probs(obs)
    exact = float(np.sum(obs[:, 0] * w[:, 0]) + np.sum(p * w[:, 1:]))
    assert lr.dual_estimate(200_000) == pytest.approx(exact, abs=0.02)


def test_rho_samples_are_episode_starts():
    lr = _learner(n=2)
    s0, s1 = _obs(2), _obs(2) * 0.5
    lr.update(s0, np.array([0, 0]), 0.0, 0.0, s1, False)   # first call: an episode start
    lr.update(s1, np.array([0, 0]), 0.0, 0.0, s0, True)    # continues the episode: not ρ
    lr.update(s0, np.array([0, 0]), 0.0, 0.0, s1, False)   # after terminated: an episode start
    lr.update(s0, np.array([0, 0]), 0.0, 0.0, s1, False)   # obs != previous next obs: a reset (truncation)
    assert lr._rho_count == 3
    np.testing.assert_allclose(lr.rho[:3], [s0, s0, s0])


def test_consensus_vectors_round_trip():
    rng = np.random.default_rng(1)
    a, b = _learner(n=4, agent=0, seed=1), _learner(n=4, agent=3, seed=2)
    a.omega_r, a.omega_c, a.theta = (rng.normal(size=n) for n in (a.n_features, a.n_features, a.n_actor))
    a._lam = 0.75
    vecs = a.consensus_vectors()
    assert set(vecs) == {"critic_r", "critic_c", "actor", "lambda"}
    assert all(v.dtype == np.float32 and v.ndim == 1 for v in vecs.values())
    # critics: N (1 + 2) = 12; actor: 2 (obs_dim + 1) = 12; λ: 1
    assert [vecs[k].size for k in ("critic_r", "critic_c", "actor", "lambda")] == [12, 12, 12, 1]
    b.load_consensus_vectors(vecs)
    for k, v in b.consensus_vectors().items():
        np.testing.assert_array_equal(v, vecs[k])
    assert b.lam == pytest.approx(0.75)
    with pytest.raises(ValueError):
        b.load_consensus_vectors({k: v for k, v in vecs.items() if k != "lambda"})
    with pytest.raises(ValueError):
        b.load_consensus_vectors({**vecs, "actor": np.zeros(3, np.float32)})


def test_unsafe_has_no_cost_critic_and_ignores_cost():
    lr = _learner(n=2, safe=False)
    assert lr.omega_c is None and lr.opt_c is None and lr.lam == 0.0 and lr.alpha == 0.01
    assert set(lr.consensus_vectors()) == {"critic_r", "actor"}
    other = _learner(n=2, safe=False)
    obs = _obs(2)
    for cost in (0.0, 100.0):
        learner = lr if cost == 0.0 else other
        info = learner.update(obs, np.array([1, 0]), 1.0, cost, obs, True)
        assert info["q_c"] == 0.0 and info["mc_cost"] == 0.0 and info["lambda"] == 0.0
    np.testing.assert_array_equal(lr.theta, other.theta)  # the cost never enters
    with pytest.raises(ValueError):
        lr.load_consensus_vectors(_learner(n=2).consensus_vectors())


def test_state_dict_round_trip_continues_identically():
    obs = _obs(4)
    a = _learner(n=4, agent=1, seed=5)
    for _ in range(20):
        a.update(obs, np.array([a.act(o) for o in obs]), 1.0, 2.0, obs, True)
    b = _learner(n=4, agent=1, seed=99)
    b.load_state_dict(a.state_dict())
    for _ in range(5):
        acts_a = np.array([a.act(o) for o in obs])
        acts_b = np.array([b.act(o) for o in obs])
        np.testing.assert_array_equal(acts_a, acts_b)
        a.update(obs, acts_a, 1.0, 2.0, obs, True)
        b.update(obs, acts_b, 1.0, 2.0, obs, True)
    for k, v in a.consensus_vectors().items():
        np.testing.assert_array_equal(b.consensus_vectors()[k], v)
    d = a.state_dict()
    plain = (int, float, bool, str, type(None), np.ndarray, dict, list)
    assert all(isinstance(v, plain) for v in d.values())
    with pytest.raises(ValueError):
        _learner(n=2).load_state_dict(d)


def test_act_and_centralized_act_all():
    lr = _learner(n=4)
    lr.theta = np.zeros(lr.n_actor)
    lr.theta[-1] = 50.0  # bias of action 1: always 1
    obs = _obs(4)
    assert {lr.act(o) for o in obs} == {1} and lr.act(obs[0], deterministic=True) == 1
    c = CentralizedLinearDPDAC(n_agents=4, obs_dim=5, n_actions=2, cfg=LinearConfig(), seed=0)
    acts = np.stack([c.act_all(obs) for _ in range(2000)])
    assert acts.shape == (2000, 4) and set(np.unique(acts)) == {0, 1}
    assert abs(acts.mean() - 0.5) < 0.03  # θ = 0: uniform
    np.testing.assert_array_equal(c.act_all(obs, deterministic=True), np.zeros(4))
    assert c.centralized and set(c.consensus_vectors()) == {"critic_r", "critic_c", "actor", "lambda"}


def test_invalid_configs():
    with pytest.raises(ValueError):
        _learner(lambda_max=0.0)
    with pytest.raises(ValueError):
        _learner(lambda_init=3.0, lambda_max=2.0)
    with pytest.raises(ValueError):
        _learner(lambda_optimizer="rmsprop")
    with pytest.raises(ValueError):
        LinearDPDAC(agent=2, n_agents=2, obs_dim=3, n_actions=2, cfg=LinearConfig(), seed=0)
