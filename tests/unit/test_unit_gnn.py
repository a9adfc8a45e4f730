"""GNNCritic: permutation invariance (and that the check can tell the MLP critic apart), a parameter count
independent of N, gradients, shapes, a fit to a permutation-invariant target, and use inside a Learner."""

import copy
import time

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from agent_node.config import LearnerConfig
from agent_node.gnn import GNNCritic
from agent_node.learner import Learner
from agent_node.networks import MLPCritic


@pytest.fixture(autouse=True)
def one_thread():
    """Small CPU models run far faster (and in bounded time on a loaded machine) on one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def inputs(seed: int, batch: int, n: int, obs_dim: int, act_dim: int, scale: float = 1.0):
    g = torch.Generator().manual_seed(seed)
    obs = scale * torch.randn(batch, n, obs_dim, generator=g)
    act = torch.rand(batch, n, act_dim, generator=g) * 2 - 1
    return obs, act


def permutation_gap(critic: torch.nn.Module, obs: torch.Tensor, act: torch.Tensor, perm) -> float:
    """max |Q(o, a) - Q(Mo, Ma)| over the batch for the agent permutation ``perm``."""
    perm = torch.as_tensor(list(perm))
    with torch.no_grad():
        return (critic(obs, act) - critic(obs[:, perm], act[:, perm])).abs().max().item()


# --- permutation invariance --------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(data=st.data(), n=st.integers(2, 12), batch=st.integers(1, 6), obs_dim=st.integers(1, 7),
       act_dim=st.integers(1, 3), hidden=st.sampled_from([16, 64, 128]), rounds=st.integers(0, 2),
       seed=st.integers(0, 2**31 - 1), scale=st.floats(0.1, 5.0))
def test_output_is_invariant_to_permuting_agents(data, n, batch, obs_dim, act_dim, hidden, rounds, seed, scale):
    perm = data.draw(st.permutations(range(n)))
    torch.manual_seed(seed)
    critic = GNNCritic(n, obs_dim, act_dim, hidden, rounds=rounds)
    obs, act = inputs(seed, batch, n, obs_dim, act_dim, scale)
    assert permutation_gap(critic, obs, act, perm) <= 1e-5


def test_the_invariance_check_tells_the_mlp_critic_apart():
    """The same check, on the MLP critic (agent order matters there): every non-identity permutation
    moves its output, by far more than the tolerance the GNN meets."""
    n, obs_dim, act_dim = 4, 3, 2
    torch.manual_seed(0)
    mlp, gnn = MLPCritic(n, obs_dim, act_dim), GNNCritic(n, obs_dim, act_dim)
    obs, act = inputs(1, 32, n, obs_dim, act_dim)
    for perm in ([1, 0, 2, 3], [3, 2, 1, 0], [1, 2, 3, 0]):
        assert permutation_gap(mlp, obs, act, perm) > 1e-3
        assert permutation_gap(gnn, obs, act, perm) <= 1e-5
    assert permutation_gap(mlp, obs, act, [0, 1, 2, 3]) == 0.0


def test_each_agents_input_matters():
    """Invariance is not constancy: changing one agent's observation or action changes Q."""
    torch.manual_seed(0)
    critic = GNNCritic(5, 3, 2)
    obs, act = inputs(2, 8, 5, 3, 2)
    with torch.no_grad():
        q = critic(obs, act)
        for j in range(5):
            obs2, act2 = obs.clone(), act.clone()
            obs2[:, j] += 1.0
            act2[:, j] = -act2[:, j]
            assert (critic(obs2, act) - q).abs().max() > 1e-4
            assert (critic(obs, act2) - q).abs().max() > 1e-4


# --- parameters and shapes ---------------------------------------------------------------------------------
@pytest.mark.parametrize("hidden", [32, 128])
def test_parameter_count_does_not_depend_on_n(hidden):
    counts = {n: sum(p.numel() for p in GNNCritic(n, 18, 2, hidden).parameters()) for n in (1, 2, 3, 10, 20, 100)}
    assert len(set(counts.values())) == 1, counts
    # and so one parameter vector (consensus, checkpoints) serves every N
    torch.manual_seed(0)
    small, big = GNNCritic(3, 18, 2, hidden), GNNCritic(20, 18, 2, hidden)
    vector_to_parameters(parameters_to_vector(small.parameters()), big.parameters())
    big.load_state_dict(small.state_dict())
    obs, act = inputs(0, 4, 7, 18, 2)
    with torch.no_grad():
        torch.testing.assert_close(small(obs, act), big(obs, act))


def test_fewer_parameters_than_the_mlp_at_ten_agents():
    gnn = sum(p.numel() for p in GNNCritic(10, 18, 2, 128).parameters())
    mlp = sum(p.numel() for p in MLPCritic(10, 18, 2, 128).parameters())
    assert gnn < mlp


@pytest.mark.parametrize("batch,n", [(1, 1), (1, 5), (7, 2), (256, 10), (3, 50)])
def test_output_shape_is_batch(batch, n):
    critic = GNNCritic(n, 4, 2, 32)
    obs, act = inputs(0, batch, n, 4, 2)
    q = critic(obs, act)
    assert q.shape == (batch,) and q.dtype == torch.float32 and torch.isfinite(q).all()


def test_works_for_an_n_other_than_the_constructed_one():
    critic = GNNCritic(3, 4, 2, 32)
    for n in (1, 3, 8):
        assert critic(*inputs(0, 5, n, 4, 2)).shape == (5,)


def test_bad_shapes_are_rejected():
    critic = GNNCritic(3, 4, 2, 32)
    obs, act = inputs(0, 5, 3, 4, 2)
    with pytest.raises(ValueError):
        critic(obs.flatten(1), act.flatten(1))
    with pytest.raises(ValueError):
        critic(obs, act[:, :2])
    with pytest.raises(ValueError):
        GNNCritic(3, 4, 2, rounds=-1)


@pytest.mark.parametrize("rounds,head_layers", [(0, 1), (1, 2), (2, 2)])
def test_gradients_reach_every_parameter_and_the_actions(rounds, head_layers):
    torch.manual_seed(0)
    critic = GNNCritic(6, 5, 2, 64, rounds=rounds, head_layers=head_layers)
    obs, act = inputs(3, 64, 6, 5, 2)
    act.requires_grad_(True)
    critic(obs, act).square().mean().backward()
    for name, p in critic.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name
    assert act.grad is not None and (act.grad.abs().sum(-1) > 0).all()  # every agent's action, every sample


# --- learning ----------------------------------------------------------------------------------------------
def invariant_target(obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """mean over agents of a nonlinear function of (o_j, a_j), plus the spread around the swarm's centroid."""
    per_agent = torch.tanh(obs[..., 0]) * act[..., 0] + 0.5 * obs[..., 1] ** 2 - act[..., 1] * obs[..., 2]
    spread = (obs[..., :2] - obs[..., :2].mean(1, keepdim=True)).square().sum(-1)
    return per_agent.mean(1) + 0.5 * spread.mean(1)


def test_fits_a_permutation_invariant_target():
    torch.manual_seed(0)
    n, obs_dim, act_dim = 5, 3, 2
    critic = GNNCritic(n, obs_dim, act_dim)
    opt = torch.optim.Adam(critic.parameters(), lr=3e-3)
    test_obs, test_act = inputs(123, 1024, n, obs_dim, act_dim)
    test_y = invariant_target(test_obs, test_act)
    start = time.perf_counter()
    for step in range(500):
        obs, act = inputs(step, 128, n, obs_dim, act_dim)
        loss = (critic(obs, act) - invariant_target(obs, act)).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    elapsed = time.perf_counter() - start
    with torch.no_grad():
        nmse = ((critic(test_obs, test_act) - test_y).square().mean() / test_y.var()).item()
        # it learned the function, not the agent order: held-out samples with shuffled agents score the same
        perm = torch.randperm(n)
        nmse_perm = ((critic(test_obs[:, perm], test_act[:, perm]) - test_y).square().mean() / test_y.var()).item()
    assert nmse < 0.05, nmse  # about 0.02 (0.017-0.023 over six seeds)
    assert abs(nmse_perm - nmse) < 1e-5
    assert elapsed < 60.0


# --- inside the learner ------------------------------------------------------------------------------------
def test_learner_update_and_consensus_vectors_with_gnn_critics():
    """Swapping GNN critics into a Learner (as bench/bench_critic.py does): updates run, the consensus
    vectors have the GNN's size for every N, and they load back."""
    cfg = LearnerConfig(batch_size=16, buffer_size=16, hidden=32).resolved("swapping")
    sizes = set()
    for n in (2, 4):
        learner = Learner(agent=1, n_agents=n, obs_dim=3, act_dim=2, cfg=cfg, episode_length=25, seed=0)
        learner.q1, learner.q2, learner.qc = (GNNCritic(n, 3, 2, cfg.hidden) for _ in range(3))
        learner.q1_target, learner.q2_target, learner.qc_target = (
            copy.deepcopy(m) for m in (learner.q1, learner.q2, learner.qc))
        learner.critic_r_opt = torch.optim.Adam([*learner.q1.parameters(), *learner.q2.parameters()], lr=cfg.lr_q)
        learner.critic_c_opt = torch.optim.Adam(learner.qc.parameters(), lr=cfg.lr_q)
        rng = np.random.default_rng(n)
        batch = {"obs": rng.standard_normal((16, n, 3)).astype(np.float32),
                 "act": rng.uniform(-1, 1, (16, n, 2)).astype(np.float32),
                 "next_obs": rng.standard_normal((16, n, 3)).astype(np.float32),
                 "reward": rng.standard_normal(16).astype(np.float32),
                 "cost": rng.uniform(0, 1, 16).astype(np.float32), "terminated": np.zeros(16, bool)}
        for _ in range(3):
            stats = learner.update(batch)
        assert all(np.isfinite(v) for v in stats.values())
        vectors = learner.consensus_vectors()
        assert vectors["critic_r"].size == 2 * vectors["critic_c"].size
        assert vectors["critic_c"].size == sum(p.numel() for p in learner.qc.parameters())
        sizes.add(vectors["critic_c"].size)
        learner.load_consensus_vectors({k: v * 0.5 for k, v in vectors.items()})
        np.testing.assert_allclose(learner.consensus_vectors()["critic_c"], vectors["critic_c"] * 0.5, rtol=1e-6)
    assert len(sizes) == 1
