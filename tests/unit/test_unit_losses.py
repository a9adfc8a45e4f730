"""Losses (13)-(16), the discounted threshold and the squashed log-probability against hand-worked numbers,
plus the sign of the dual and temperature steps inside one ``Learner.update``."""

import math

import numpy as np
import pytest
import torch
from scipy.stats import norm

from agent_node.config import LearnerConfig, discounted_threshold
from agent_node.learner import Learner
from agent_node.losses import actor_loss, critic_loss, critic_targets, dual_loss, temperature_loss
from agent_node.networks import squashed_log_prob


def t(values, **kw):
    return torch.tensor(values, dtype=torch.float32, **kw)


# --- (13) critic targets and loss ------------------------------------------------------------------------
def _targets(n_agents=3, qc_next=(1.0, 4.0, 10.0)):
    return critic_targets(
        reward_B=t([1.0, 0.5, -1.0]), cost_B=t([0.0, 2.0, 1.0]),
        terminated_B=torch.tensor([False, False, True]),
        q1_next_B=t([2.0, 1.0, 5.0]), q2_next_B=t([3.0, 0.5, 4.0]),
        qc_next_B=None if qc_next is None else t(list(qc_next)),
        logp_own_next_B=t([-1.0, 0.5, 2.0]), alpha=0.2, gamma=0.9, n_agents=n_agents)


def test_critic_targets_use_min_of_double_q_and_n_alpha_log_pi():
    y_r, y_c = _targets()
    # min(q1, q2) = [2, 0.5, 4]; N α log π = 3*0.2*[-1, 0.5, 2] = [-0.6, 0.3, 1.2]
    # soft = [2.6, 0.2, 2.8]; y_r = r + 0.9*soft, but the terminated third row keeps r alone
    #      = [1 + 2.34, 0.5 + 0.18, -1.0] = [3.34, 0.68, -1.0]
    np.testing.assert_allclose(y_r.numpy(), [3.34, 0.68, -1.0], rtol=1e-6)
    # y_c = c + 0.9 qc' = [0 + 0.9, 2 + 3.6, 1 (terminated)] = [0.9, 5.6, 1.0]
    np.testing.assert_allclose(y_c.numpy(), [0.9, 5.6, 1.0], rtol=1e-6)


def test_critic_targets_scale_entropy_term_with_the_number_of_agents():
    y_r, _ = _targets(n_agents=1)
    # N = 1: soft = [2 + 0.2, 0.5 - 0.1, .] -> y_r = [1 + 1.98, 0.5 + 0.36, -1] = [2.98, 0.86, -1]
    np.testing.assert_allclose(y_r.numpy(), [2.98, 0.86, -1.0], rtol=1e-6)


def test_critic_targets_without_cost_critic_give_no_cost_target():
    y_r, y_c = _targets(qc_next=None)
    assert y_c is None
    np.testing.assert_allclose(y_r.numpy(), [3.34, 0.68, -1.0], rtol=1e-6)


def test_critic_targets_terminated_row_ignores_next_values_entirely():
    base = critic_targets(t([2.0]), t([3.0]), torch.tensor([True]), t([100.0]), t([-50.0]), t([7.0]),
                          t([9.0]), 0.5, 0.99, 4)
    assert base[0].item() == pytest.approx(2.0)
    assert base[1].item() == pytest.approx(3.0)


def test_critic_loss_value_and_gradient_do_not_flow_into_target():
    q = t([1.0, 2.0, 3.0], requires_grad=True)
    y = t([0.0, 2.0, 5.0], requires_grad=True)
    loss = critic_loss(q, y)
    # (q - y) = [1, 0, -2] -> squares [1, 0, 4] -> mean 5/3
    assert loss.item() == pytest.approx(5.0 / 3.0)
    loss.backward()
    # d/dq mean((q-y)^2) = 2 (q - y) / 3 = [2/3, 0, -4/3]
    np.testing.assert_allclose(q.grad.numpy(), [2 / 3, 0.0, -4 / 3], rtol=1e-6)
    assert y.grad is None


# --- (14) actor ------------------------------------------------------------------------------------------
def test_actor_loss_without_cost_term():
    loss = actor_loss(t([-2.0, 1.0]), t([3.0, -1.0]), None, alpha=0.5, lam=2.0)
    # α log π - Q^r = [0.5*-2 - 3, 0.5*1 + 1] = [-4, 1.5] -> mean -1.25 (λ unused without Q^c)
    assert loss.item() == pytest.approx(-1.25)


def test_actor_loss_with_cost_term():
    loss = actor_loss(t([-2.0, 1.0]), t([3.0, -1.0]), t([0.5, 2.0]), alpha=0.5, lam=2.0)
    # [-4, 1.5] + λ Q^c = [-4 + 1, 1.5 + 4] = [-3, 5.5] -> mean 1.25
    assert loss.item() == pytest.approx(1.25)


def test_actor_loss_gradient_pushes_q_r_up_and_q_c_down():
    q_r = t([3.0, -1.0], requires_grad=True)
    q_c = t([0.5, 2.0], requires_grad=True)
    actor_loss(t([-2.0, 1.0]), q_r, q_c, alpha=0.5, lam=2.0).backward()
    # d/dQ^r = -1/B = -0.5 ; d/dQ^c = λ/B = 1.0
    np.testing.assert_allclose(q_r.grad.numpy(), [-0.5, -0.5])
    np.testing.assert_allclose(q_c.grad.numpy(), [1.0, 1.0])


# --- (15) dual -------------------------------------------------------------------------------------------
def test_dual_loss_value_and_gradient_when_cost_below_threshold():
    lam = torch.tensor(1.5, requires_grad=True)
    qc = t([0.5, 1.0, 0.0], requires_grad=True)
    loss = dual_loss(lam, qc, threshold=2.0)
    # b - Q^c = [1.5, 1.0, 2.0], mean 1.5 -> J = 1.5 * 1.5 = 2.25 ; dJ/dλ = 1.5 > 0
    assert loss.item() == pytest.approx(2.25)
    loss.backward()
    assert lam.grad.item() == pytest.approx(1.5)
    assert qc.grad is None  # Q^c is read from the buffer critic, not trained by the dual loss
    opt = torch.optim.SGD([lam], lr=0.1)
    opt.step()
    assert lam.item() == pytest.approx(1.5 - 0.15)  # descending lowers λ


def test_dual_loss_gradient_when_cost_above_threshold_raises_lambda():
    lam = torch.tensor(0.5, requires_grad=True)
    loss = dual_loss(lam, t([3.0, 5.0]), threshold=1.0)
    # b - Q^c = [-2, -4], mean -3 -> J = -1.5 ; dJ/dλ = -3 < 0
    assert loss.item() == pytest.approx(-1.5)
    loss.backward()
    assert lam.grad.item() == pytest.approx(-3.0)
    torch.optim.SGD([lam], lr=0.1).step()
    assert lam.item() == pytest.approx(0.8)  # 0.5 + 0.1*3


def test_dual_loss_through_log_lambda_has_chain_rule_factor_lambda():
    log_lam = torch.tensor(math.log(2.0), requires_grad=True)
    dual_loss(log_lam.exp(), t([4.0, 2.0]), threshold=1.0).backward()
    # dJ/dlogλ = λ * mean(b - Q^c) = 2 * mean([-3, -1]) = -4
    assert log_lam.grad.item() == pytest.approx(-4.0)


# --- (16) temperature ------------------------------------------------------------------------------------
def test_temperature_loss_value_and_gradient_entropy_above_target():
    log_alpha = torch.tensor(math.log(2.0), requires_grad=True)
    logp = t([1.0, -1.0, 3.0], requires_grad=True)
    loss = temperature_loss(log_alpha, logp, target_entropy=-2.0)
    # log π + H0 = [-1, -3, 1], mean -1 -> J = -α * (-1) = 2 ; dJ/dlogα = -α * mean = 2 > 0
    assert loss.item() == pytest.approx(2.0)
    loss.backward()
    assert log_alpha.grad.item() == pytest.approx(2.0)
    assert logp.grad is None  # the policy is not trained through J(α)


def test_temperature_loss_gradient_when_log_pi_plus_h0_positive_raises_alpha():
    log_alpha = torch.tensor(0.0, requires_grad=True)
    loss = temperature_loss(log_alpha, t([3.0, 2.5]), target_entropy=-2.0)
    # log π + H0 = [1, 0.5] > 0 (entropy -log π = -2.75 below H0 = -2), mean 0.75, α = 1
    # J = -0.75 ; dJ/dlogα = -0.75 < 0, so a descent step raises α
    assert loss.item() == pytest.approx(-0.75)
    loss.backward()
    assert log_alpha.grad.item() == pytest.approx(-0.75)
    torch.optim.SGD([log_alpha], lr=1.0).step()
    assert log_alpha.item() == pytest.approx(0.75)


# --- threshold and squashed Gaussian ---------------------------------------------------------------------
def test_discounted_threshold_table2_formation():
    # 0.95^2 = 0.9025, ^4 = 0.81450625, ^8 = 0.66342043, ^16 = 0.44012667, ^24 = 0.29198904, ^25 = 0.27738959
    # (1 - 0.27738959) * 2 / (0.05 * 25) = 1.44522082 / 1.25 = 1.1561767
    assert discounted_threshold(2.0, 0.95, 25) == pytest.approx(1.1561767, abs=1e-6)


def test_discounted_threshold_edge_values():
    assert discounted_threshold(0.0, 0.95, 25) == 0.0
    # L = 1: (1 - γ) b̄ / (1 - γ) = b̄
    assert discounted_threshold(3.0, 0.9, 1) == pytest.approx(3.0)
    # L = 2, γ = 0.5: (1 - 0.25) * 4 / (0.5 * 2) = 3
    assert discounted_threshold(4.0, 0.5, 2) == pytest.approx(3.0)


def test_squashed_log_prob_one_point_two_dims():
    u, mean, log_std = t([[0.5, -1.0]]), t([[0.2, 0.0]]), t([[math.log(0.5), 0.0]])
    got = squashed_log_prob(u, mean, log_std)
    # dim 0: N(0.5; 0.2, 0.5): -0.5*(0.6)^2 - ln 0.5 - 0.5 ln 2π = -0.18 + 0.693147 - 0.918939 = -0.405792
    #        ln(1 - tanh(0.5)^2) = ln(1 - 0.4621172^2) = ln 0.7864477 = -0.2402210 -> -0.165571
    # dim 1: N(-1; 0, 1) = -0.5 - 0.918939 = -1.418939 ; ln(1 - tanh(1)^2) = ln 0.4199743 = -0.8675613
    #        -> -0.551378 ; total -0.716949
    assert got.shape == (1,)
    assert got.item() == pytest.approx(-0.716949, abs=1e-5)
    by_scipy = (norm.logpdf(0.5, 0.2, 0.5) - math.log(1 - math.tanh(0.5) ** 2)
                + norm.logpdf(-1.0, 0.0, 1.0) - math.log(1 - math.tanh(-1.0) ** 2))
    assert got.item() == pytest.approx(by_scipy, abs=1e-5)


def test_squashed_log_prob_is_finite_where_tanh_saturates():
    got = squashed_log_prob(t([[20.0]]), t([[20.0]]), t([[0.0]]))
    # ln(1 - tanh(20)^2) = ln(4 e^-40 / (1 + e^-40)^2) ≈ ln 4 - 40 = -38.613706 ; gauss = -0.918939
    assert torch.isfinite(got).all()
    assert got.item() == pytest.approx(-0.918939 + 38.613706, abs=1e-3)


def test_squashed_density_integrates_to_one_over_the_action_interval():
    a = torch.linspace(-0.999999, 0.999999, 200001, dtype=torch.float64)
    u = torch.atanh(a).unsqueeze(-1)
    dens = squashed_log_prob(u, torch.full_like(u, 0.3), torch.full_like(u, math.log(0.7))).exp()
    assert torch.trapezoid(dens, a).item() == pytest.approx(1.0, abs=1e-3)


# --- one Learner.update: sign of the dual and temperature steps -------------------------------------------
def _learner(**kw):
    cfg = LearnerConfig(hidden=16, batch_size=8, buffer_size=8, lr_q=0.05, lr_lambda=0.01, **kw).resolved("formation")
    return Learner(agent=0, n_agents=2, obs_dim=3, act_dim=2, cfg=cfg, episode_length=25, seed=0)


def _batch(cost: float, B: int = 8):
    rng = np.random.default_rng(1)
    return {"obs": rng.normal(size=(B, 2, 3)).astype(np.float32),
            "act": rng.uniform(-1, 1, (B, 2, 2)).astype(np.float32),
            "next_obs": rng.normal(size=(B, 2, 3)).astype(np.float32),
            "reward": np.zeros(B, np.float32), "cost": np.full(B, cost, np.float32),
            "terminated": np.zeros(B, bool)}


def test_learner_first_update_moves_log_lambda_and_log_alpha_by_one_adam_step():
    learner = _learner()
    assert learner.lam == pytest.approx(math.exp(0.5))  # Table 2: log λ0 = 0.5
    assert learner.threshold == pytest.approx(1.1561767, abs=1e-6)
    stats = learner.update(_batch(cost=0.0))
    # Q^c of a fresh critic is far below b ≈ 1.156, so dJ/dlogλ > 0; Adam's first step is exactly lr * sign
    assert stats["qc_mean"] < learner.threshold
    assert learner.lam == pytest.approx(math.exp(0.5 - 0.01), rel=1e-5)
    # dJ/dlogα = α (entropy - H0): log α moves by l_α = 4e-4 against that sign (α0 = 1)
    direction = -1.0 if stats["entropy"] > -2.0 else 1.0
    assert learner.alpha == pytest.approx(math.exp(direction * 4e-4), rel=1e-6)
    assert learner.updates == 1


def test_learner_lambda_rises_while_cost_critic_exceeds_threshold():
    learner = _learner()
    batch = _batch(cost=10.0)
    for _ in range(10):  # let Q^c learn y^c = 10 + γ Q̄^c, well above b ≈ 1.156
        learner.update(batch)
    lam_before = learner.lam
    qc = [learner.update(batch)["qc_mean"] for _ in range(20)]
    assert min(qc) > 5 * learner.threshold
    assert learner.lam > lam_before * 1.05


def test_learner_lambda_falls_with_zero_costs():
    learner = _learner()
    lam0 = learner.lam
    qc = [learner.update(_batch(cost=0.0))["qc_mean"] for _ in range(20)]
    assert max(qc) < learner.threshold
    # 20 Adam steps of ~0.01 each on log λ in the same direction: λ ≈ exp(0.5 - 0.2) = 1.35
    assert learner.lam < lam0 * math.exp(-0.15)


def test_projected_dual_step_is_algorithm_1_line_14_on_lambda_itself():
    learner = _learner(lambda_update="projected")   # l_λ = 0.01, b = 1.1561767 (formation, b̄ = 2)
    assert learner.lambda_opt is None
    lam0 = math.exp(0.5)                            # 1.6487213
    # mean Q̂_c = (3 + 5) / 2 = 4: λ + 0.01 (4 - 1.1561767) = 1.6487213 + 0.0284382 = 1.6771595
    loss = learner.dual_step(torch.tensor([[3.0], [5.0]]))
    assert learner.lam == pytest.approx(1.6771595, abs=1e-6)
    assert loss == pytest.approx(lam0 * (1.1561767 - 4.0), abs=1e-5)   # J_D (15) before the step
    # a violation 10x as large moves λ 10x as far (Adam on log λ would move it by the same factor either way)
    learner.dual_step(torch.tensor([[29.59]]))      # 0.01 (29.59 - 1.1561767) = 0.2843382
    assert learner.lam == pytest.approx(1.6771595 + 0.2843382, abs=1e-5)
    # projection onto [0, λ_max]: a step below 0 stops at 0, and λ comes back from 0 by the plain step
    learner.dual_step(torch.tensor([[-1000.0]]))
    assert learner.lam == 0.0
    learner.dual_step(torch.tensor([[2.1561767]]))  # 0 + 0.01 * 1
    assert learner.lam == pytest.approx(0.01, abs=1e-7)
    learner.dual_step(torch.tensor([[1e6]]))
    assert learner.lam == pytest.approx(learner.cfg.lambda_max)
    # λ = 0 travels to the neighbours as 0, and a checkpoint of it loads back
    learner.dual_step(torch.tensor([[-1e6]]))
    assert learner.consensus_vectors()["lambda"].tolist() == [0.0]
    again = _learner(lambda_update="projected")
    again.load_state_dict(learner.state_dict())
    assert again.lam == 0.0


def test_start_state_dual_step_compares_b_with_the_cost_critic_at_the_episodes_first_transitions():
    learner = _learner(lambda_update="projected", dual_states="start")   # l_λ = 0.01, b = 1.1561767
    batch = _batch(cost=3.0)
    rng = np.random.default_rng(2)
    batch["start_obs"] = rng.normal(size=(8, 2, 3)).astype(np.float32)
    batch["start_act"] = rng.uniform(-1, 1, (8, 2, 2)).astype(np.float32)
    lam0 = learner.lam
    stats = learner.update(batch)
    # the dual step comes after the critic step and only moves λ, so the stepped critic gives what it compared
    with torch.no_grad():
        at_start = learner.qc(torch.as_tensor(batch["start_obs"]), torch.as_tensor(batch["start_act"])).mean().item()
        on_batch = learner.qc(torch.as_tensor(batch["obs"]), torch.as_tensor(batch["act"])).mean().item()
    assert stats["qc_mean"] == pytest.approx(at_start, abs=1e-6)
    assert abs(at_start - on_batch) > 1e-3                  # not the buffer mean of (15) under another name
    assert learner.lam == pytest.approx(lam0 + 0.01 * (at_start - 1.1561767), abs=1e-6)
    assert stats["loss_dual"] == pytest.approx(lam0 * (1.1561767 - at_start), abs=1e-5)
    # the default compares b with the batch's own transitions, and needs no start states: the same learner (same
    # seed, same batch, so the same stepped critic) then reports the batch mean
    del batch["start_obs"], batch["start_act"]
    assert _learner(lambda_update="projected").update(batch)["qc_mean"] == pytest.approx(on_batch, abs=1e-6)


def test_dual_states_must_be_buffer_or_start():
    with pytest.raises(ValueError, match="dual_states must be buffer or start, not 'initial'"):
        LearnerConfig(dual_states="initial").validate()


def test_adam_dual_step_moves_log_lambda_by_l_lambda_whatever_the_violation():
    small, large = _learner(), _learner()
    small.dual_step(torch.tensor([[2.0]]))          # Q̂_c - b = 0.84
    large.dual_step(torch.tensor([[200.0]]))        # Q̂_c - b = 199
    # Adam's first step is lr * sign: log λ = 0.5 + 0.01 for both
    assert small.lam == pytest.approx(math.exp(0.51), rel=1e-6)
    assert large.lam == pytest.approx(math.exp(0.51), rel=1e-6)


def test_learner_without_safety_has_no_dual_variable():
    learner = _learner(algo="dac-er")  # --algo sets the switches: DAC-ER has no cost critic and no λ
    stats = learner.update(_batch(cost=10.0))
    assert learner.lam == 0.0
    assert "loss_dual" not in stats and "loss_critic_c" not in stats
    assert set(learner.consensus_vectors()) == {"critic_r", "critic_r_target", "actor"}
    assert set(_learner(algo="dac-er", mix_targets=False).consensus_vectors()) == {"critic_r", "actor"}


def test_consensus_vectors_carry_the_target_critics_and_loading_moves_them():
    learner = _learner()
    vectors = learner.consensus_vectors()
    assert set(vectors) == {"critic_r", "critic_c", "actor", "lambda", "critic_r_target", "critic_c_target"}
    np.testing.assert_array_equal(vectors["critic_r_target"], vectors["critic_r"])   # targets start as copies
    learner.update(_batch(cost=1.0))
    after = learner.consensus_vectors()
    # one soft update: ω̄ <- τ ω + (1 - τ) ω̄, so the target moved τ of the way to the updated critic
    tau = learner.cfg.tau
    np.testing.assert_allclose(after["critic_r_target"], tau * after["critic_r"] + (1 - tau) * vectors["critic_r"],
                               atol=1e-6)
    mixed = {k: v * 0.5 for k, v in after.items()}
    learner.load_consensus_vectors(mixed)
    got = learner.consensus_vectors()
    for k in ("critic_r_target", "critic_c_target"):
        np.testing.assert_allclose(got[k], mixed[k], atol=1e-7)


# --- acting: the numpy forward pass is the torch actor's, and follows every change of θ --------------------
def _torch_mean_action(learner, obs):
    with torch.no_grad():
        return learner.actor.deterministic(torch.as_tensor(obs).unsqueeze(0)).squeeze(0).numpy()


def test_numpy_policy_matches_torch_actor_and_follows_updates_consensus_and_checkpoints():
    learner, other = _learner(), _learner()
    obs = np.array([0.3, -1.2, 0.7], np.float32)
    np.testing.assert_allclose(learner.act(obs, deterministic=True), _torch_mean_action(learner, obs), atol=1e-6)
    before = learner.act(obs, deterministic=True)
    learner.update(_batch(cost=1.0))                                   # an optimizer step moves θ in place
    after = learner.act(obs, deterministic=True)
    assert np.abs(after - before).max() > 1e-6
    np.testing.assert_allclose(after, _torch_mean_action(learner, obs), atol=1e-6)
    theta = other.consensus_vectors()["actor"] * 0.5                    # a consensus step loads a new θ
    vectors = {**learner.consensus_vectors(), "actor": theta}
    learner.load_consensus_vectors(vectors)
    np.testing.assert_allclose(learner.consensus_vectors()["actor"], theta)
    np.testing.assert_allclose(learner.act(obs, deterministic=True), _torch_mean_action(learner, obs), atol=1e-6)
    learner.load_state_dict(other.state_dict())                         # a checkpoint load replaces θ
    np.testing.assert_allclose(learner.act(obs, deterministic=True), other.act(obs, deterministic=True), atol=1e-6)
    critic = learner.consensus_vectors()["critic_r"].copy()
    with pytest.raises(ValueError, match="actor: vector of 2 values"):
        learner.load_consensus_vectors({**vectors, "critic_r": critic + 1, "actor": np.zeros(2, np.float32)})
    np.testing.assert_array_equal(learner.consensus_vectors()["critic_r"], critic)   # nothing half-written


def test_consensus_vectors_follow_the_parameters_when_their_storage_moves():
    # the learner keeps numpy views of its parameters for the round; a parameter given new storage (``.data``
    # assigned) must be read and written there, never through a view of the storage it left
    learner = _learner()
    vectors = learner.consensus_vectors()
    weight = learner.actor.mean.weight
    weight.data = weight.data.clone() + 1.0                              # new storage, new values
    moved = learner.consensus_vectors()["actor"]
    assert np.abs(moved - vectors["actor"]).max() >= 1.0 - 1e-6       # read from the new storage
    theta = np.linspace(-1.0, 1.0, moved.size).astype(np.float32)
    learner.load_consensus_vectors({**vectors, "actor": theta})
    np.testing.assert_array_equal(torch.cat([p.detach().reshape(-1) for p in learner.actor.parameters()]).numpy(),
                                  theta)                               # written into the live parameters
    obs = np.array([0.3, -1.2, 0.7], np.float32)
    np.testing.assert_allclose(learner.act(obs, deterministic=True), _torch_mean_action(learner, obs), atol=1e-6)


def test_numpy_policy_samples_the_squashed_gaussian_of_the_torch_actor():
    learner = _learner()
    obs = np.array([0.3, -1.2, 0.7], np.float32)
    with torch.no_grad():
        mean, log_std = learner.actor(torch.as_tensor(obs).unsqueeze(0))
    u = np.arctanh(np.clip(np.stack([learner.act(obs) for _ in range(4000)]), -0.999999, 0.999999))
    assert np.all(np.abs(u) > 0) and u.shape == (4000, 2)
    # the pre-tanh sample is N(mean, std): its moments within 5 standard errors of 4000 draws
    std = log_std.exp().squeeze(0).numpy()
    np.testing.assert_allclose(u.mean(0), mean.squeeze(0).numpy(), atol=5 * std.max() / np.sqrt(4000))
    np.testing.assert_allclose(u.std(0), std, rtol=0.08)
