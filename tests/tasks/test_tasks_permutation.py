"""Definition 1 on random hand-set states: for any permutation M of the agents,
Z(Ms, Ma) = M Z(s, a) for rewards and costs, o(Ms) = M o(s), and the transition commutes with M.

Agent j of the permuted env is agent perm[j] of the original, so every per-agent quantity of the
permuted env at j must equal the original's at perm[j].
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from swarm_tasks import TASK_NAMES, make_env

COORDINATE = st.floats(-1.5, 1.5, allow_nan=False, width=64)  # small range: many ties and collisions


def permuted(env, values, perm):
    """A per-agent dict ordered by agent id, as an array, permuted."""
    return np.array([values[agent] for agent in env.possible_agents])[perm]


def draw_state_and_actions(data, env):
    snapshot = {
        key: data.draw(arrays(np.float64, value.shape, elements=COORDINATE), label=key)
        for key, value in env.snapshot().items()
    }
    if "local_states" in snapshot:  # toy: states are cosines
        snapshot["local_states"] = np.clip(snapshot["local_states"], -1.0, 1.0)
        actions = data.draw(arrays(np.int64, env.n_agents, elements=st.integers(0, 1)), label="actions")
    else:
        shape = (env.n_agents, *env.action_space("agent_0").shape)
        actions = data.draw(arrays(np.float64, shape, elements=COORDINATE), label="actions")
    return snapshot, actions


@pytest.mark.parametrize(("name", "kwargs"), [(name, {}) for name in TASK_NAMES] + [("formation", {"local_observation": True})],
                         ids=[*TASK_NAMES, "formation-local"])
@settings(max_examples=40, deadline=None)
@given(n_agents=st.sampled_from([2, 4, 6, 7]), data=st.data())
def test_permutation_preserving(name, kwargs, n_agents, data):
    if name == "toy" and n_agents % 2:
        n_agents += 1
    env, permuted_env = make_env(name, n_agents, **kwargs), make_env(name, n_agents, **kwargs)
    env.reset(seed=0)
    permuted_env.reset(seed=0)
    snapshot, actions = draw_state_and_actions(data, env)
    perm = np.array(data.draw(st.permutations(range(n_agents)), label="perm"))

    env.restore(snapshot)
    permuted_env.restore(
        {key: value[perm] if key in env.AGENT_STATE_KEYS else value for key, value in snapshot.items()}
    )
    np.testing.assert_allclose(
        permuted(env, env.current_observations(), perm),
        permuted(permuted_env, permuted_env.current_observations(), np.arange(n_agents)),
        atol=1e-6,
    )

    agents = env.possible_agents
    obs, rewards, _, _, infos = env.step({agent: actions[i] for i, agent in enumerate(agents)})
    obs_p, rewards_p, _, _, infos_p = permuted_env.step({agent: actions[perm[j]] for j, agent in enumerate(agents)})
    identity = np.arange(n_agents)
    np.testing.assert_allclose(permuted(env, obs, perm), permuted(env, obs_p, identity), atol=1e-6)
    np.testing.assert_allclose(permuted(env, rewards, perm), permuted(env, rewards_p, identity), atol=1e-9)
    costs = {agent: info["cost"] for agent, info in infos.items()}
    costs_p = {agent: info["cost"] for agent, info in infos_p.items()}
    np.testing.assert_allclose(permuted(env, costs, perm), permuted(env, costs_p, identity), atol=1e-9)
    next_state, next_state_p = env.snapshot(), permuted_env.snapshot()
    for key, value in next_state.items():
        expected = value[perm] if key in env.AGENT_STATE_KEYS else value
        np.testing.assert_array_equal(next_state_p[key], expected)
