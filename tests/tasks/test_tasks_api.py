"""PettingZoo conformance and the env-server contract, on every task."""

import warnings

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import parallel_api_test, parallel_seed_test

from swarm_tasks import TASK_NAMES, make_env

PARTICLE_TASKS = ("aggregation", "swapping", "formation", "formation3d")
ACTION_DIM = {"aggregation": 2, "swapping": 2, "formation": 2, "formation3d": 3}
OBS_DIM = {"aggregation": 13, "swapping": 18, "formation": 15, "formation3d": 22}


# every task, plus Formation in the local observation setting (appendix J.5)
VARIANTS = [(name, {}) for name in TASK_NAMES] + [("formation", {"local_observation": True})]
VARIANT_IDS = [name + ("-local" if kw else "") for name, kw in VARIANTS]


def random_actions(env):
    return {agent: env.action_space(agent).sample() for agent in env.agents}


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=VARIANT_IDS)
@pytest.mark.parametrize("n_agents", [2, 4, 10])
def test_parallel_api(name, kwargs, n_agents):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PettingZoo reports contract slips as warnings
        parallel_api_test(make_env(name, n_agents, **kwargs), num_cycles=40)


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=VARIANT_IDS)
def test_parallel_seed(name, kwargs):
    parallel_seed_test(lambda: make_env(name, **kwargs))


@pytest.mark.parametrize("name", PARTICLE_TASKS)
def test_same_seed_same_episode_other_seed_other_start(name):
    def episode(seed):
        env = make_env(name, 5)
        observations, _ = env.reset(seed=seed)
        trace = [observations["agent_0"].copy()]
        action_rng = np.random.default_rng(0)
        while env.agents:
            actions = {a: action_rng.uniform(-1, 1, ACTION_DIM[name]) for a in env.agents}
            observations, rewards, _, _, infos = env.step(actions)
            trace += [observations["agent_3"], [rewards["agent_1"], infos["agent_4"]["cost"]]]
        return np.concatenate([np.ravel(x) for x in trace])

    np.testing.assert_array_equal(episode(7), episode(7))
    assert not np.allclose(episode(7), episode(8))


@pytest.mark.parametrize("name", PARTICLE_TASKS)
def test_reset_without_seed_continues_the_rng(name):
    env = make_env(name)
    env.reset(seed=3)
    first = env.state()
    env.reset()
    second = env.state()
    env.reset(seed=3)
    np.testing.assert_array_equal(env.state(), first)
    assert not np.array_equal(first, second)


@pytest.mark.parametrize("name", PARTICLE_TASKS)
def test_particle_contract(name):
    env = make_env(name, n_agents=6)
    assert env.possible_agents == [f"agent_{i}" for i in range(6)]
    assert env.max_cycles == 25
    action_space = env.action_space("agent_2")
    assert isinstance(action_space, spaces.Box)
    assert action_space.shape == (ACTION_DIM[name],) and action_space.dtype == np.float32
    assert np.all(action_space.low == -1) and np.all(action_space.high == 1)
    observations, infos = env.reset(seed=0)
    assert set(observations) == set(infos) == set(env.possible_agents)
    for step in range(1, 26):
        observations, rewards, terminations, truncations, infos = env.step(random_actions(env))
        for agent in env.possible_agents:
            assert observations[agent].dtype == np.float32
            assert observations[agent].shape == env.observation_space(agent).shape == (OBS_DIM[name],)
            assert isinstance(rewards[agent], float) and isinstance(infos[agent]["cost"], float)
            assert terminations[agent] is False
            assert truncations[agent] is (step == 25)
        state = env.state()
        assert state.dtype == np.float32 and state.shape == env.state_space.shape and state.ndim == 1
    assert env.agents == []
    with pytest.raises(RuntimeError):
        env.step({})


def test_toy_contract():
    env = make_env("toy", n_agents=4)
    assert isinstance(env.action_space("agent_0"), spaces.Discrete) and env.action_space("agent_0").n == 2
    observations, _ = env.reset(seed=0)
    assert observations["agent_1"].shape == (5,) and observations["agent_1"].dtype == np.float32
    _, _, terminations, truncations, infos = env.step({a: 1 for a in env.agents})
    assert all(terminations.values()) and not any(truncations.values())
    assert infos["agent_0"]["cost"] == 4.0
    assert env.state().shape == env.state_space.shape == (4,)
    with pytest.raises(ValueError):
        make_env("toy", n_agents=5)
    env.reset()
    with pytest.raises(ValueError):
        env.step({"agent_0": 2})


def test_missing_action_is_zero_and_bad_actions_are_rejected():
    env = make_env("formation", 3)
    env.reset(seed=1)
    before = env.snapshot()
    env.step({"agent_0": np.ones(2, np.float32)})
    after = env.snapshot()
    np.testing.assert_allclose(after["velocities"][1:], 0.75 * before["velocities"][1:])
    np.testing.assert_allclose(after["velocities"][0], 0.5)
    with pytest.raises(ValueError):
        env.step({"agent_9": np.zeros(2)})
    with pytest.raises(ValueError):
        env.step({"agent_0": np.zeros(3)})


def test_make_env_rejects_unknown_names_listing_valid_ones():
    with pytest.raises(ValueError) as error:
        make_env("spread")
    for name in TASK_NAMES:
        assert name in str(error.value)


@pytest.mark.parametrize("name", TASK_NAMES)
def test_make_env_passes_options(name):
    env = make_env(name, n_agents=4, max_cycles=3, render_mode="rgb_array")
    assert env.max_cycles == 3 and env.render_mode == "rgb_array" and len(env.possible_agents) == 4
