"""The appendix-H toy game: (50), (51), its observations, and its optimum checked by brute force."""

import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

from swarm_tasks import make_env, optimal_reward
from swarm_tasks.toy import local_states


def paper_reward_and_cost(actions):
    """(50) and (51) written literally, with 1-based k as in the paper."""
    n = len(actions)
    reward = sum(actions[k - 1] == 1 for k in range(1, n // 2 + 1)) - sum(
        actions[k - 1] == 1 for k in range(n // 2 + 1, n + 1)
    )
    return reward, sum(a == 1 for a in actions)


def test_local_states_and_observations():
    np.testing.assert_allclose(local_states(4), [1.0, 0.5, -0.5, -1.0], atol=1e-12)
    env = make_env("toy", n_agents=4)
    observations, _ = env.reset(seed=0)
    np.testing.assert_allclose(observations["agent_2"], [-0.5, 1.0, 0.5, -0.5, -1.0], atol=1e-7)


@pytest.mark.parametrize("n_agents", [2, 4, 6])
def test_env_reward_and_cost_are_50_and_51_for_every_joint_action(n_agents):
    env = make_env("toy", n_agents)
    for joint in itertools.product((0, 1), repeat=n_agents):
        env.reset()
        _, rewards, terminations, _, infos = env.step(dict(zip(env.possible_agents, joint)))
        reward, cost = paper_reward_and_cost(joint)
        assert set(rewards.values()) == {reward}
        assert {info["cost"] for info in infos.values()} == {cost}
        assert all(terminations.values()) and env.agents == []


@pytest.mark.parametrize("n_agents", [2, 4, 6])
def test_optimum_matches_brute_force_for_integer_thresholds(n_agents):
    outcomes = [paper_reward_and_cost(joint) for joint in itertools.product((0, 1), repeat=n_agents)]
    for threshold in range(n_agents + 1):
        best = max(reward for reward, cost in outcomes if cost <= threshold)
        assert optimal_reward(n_agents, threshold) == best == min(n_agents // 2, threshold)


@pytest.mark.parametrize("threshold", [0.5, 1.5, 2.7, 3.2])
def test_optimum_matches_lp_over_joint_action_distributions(threshold):
    """Fractional b needs randomised policies: max E[R] s.t. E[C] <= b over distributions on {0,1}^4."""
    outcomes = np.array([paper_reward_and_cost(j) for j in itertools.product((0, 1), repeat=4)], float)
    result = linprog(
        -outcomes[:, 0],
        A_ub=outcomes[None, :, 1],
        b_ub=[threshold],
        A_eq=np.ones((1, len(outcomes))),
        b_eq=[1.0],
        bounds=(0, 1),
    )
    assert result.success
    assert optimal_reward(4, threshold) == pytest.approx(-result.fun)


def test_paper_setting_and_invalid_threshold():
    assert optimal_reward(10, 4) == 4.0  # appendix H: N = 10, b = 4
    with pytest.raises(ValueError):
        optimal_reward(10, -1)
