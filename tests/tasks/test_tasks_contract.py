"""The task contract every player shares (swarm_tasks/contract.py)."""
import numpy as np
import pytest

from swarm_tasks.contract import (all_agents, make_task, parse_task_kwargs, reset_seed, stack_observations,
                                  step_costs, step_rewards)

pytestmark = pytest.mark.timeout(60)


def test_task_kwargs_become_ints_floats_booleans_or_text():
    assert parse_task_kwargs(" size=0.05, max_cycles=25,local=TRUE,shape=ring ") == {
        "size": 0.05, "max_cycles": 25, "local": True, "shape": "ring"}
    assert parse_task_kwargs("") == {}
    with pytest.raises(ValueError, match="'size' is not name=value"):
        parse_task_kwargs("size")


def test_make_task_builds_a_named_task_with_its_length_and_options():
    env = make_task("formation", 3, 7, "local_observation=false", render_mode="rgb_array")
    assert env.possible_agents == ["agent_0", "agent_1", "agent_2"] and env.max_cycles == 7
    with pytest.raises(ValueError, match="unknown task 'hover'"):
        make_task("hover", 3, 7)


def test_reset_seed_is_a_pure_function_of_run_seed_and_episode():
    assert reset_seed(3, 5) == int(np.random.SeedSequence([3, 5]).generate_state(1)[0])
    assert reset_seed(3, 5) != reset_seed(3, 6) != reset_seed(4, 6)


def test_one_step_becomes_rows_in_the_agents_order():
    agents = ["agent_0", "agent_1"]
    state = stack_observations({"agent_1": [[3, 4]], "agent_0": np.array([1, 2], np.float64)}, agents)
    assert state.dtype == np.float32 and state.tolist() == [[1, 2], [3, 4]]
    assert step_rewards({"agent_1": 2}, agents) == [0.0, 2.0]
    assert step_costs({"agent_0": {"cost": 1}, "agent_1": {}}, agents) == [1.0, 0.0]
    assert all_agents({"agent_0": True, "agent_1": True}) and not all_agents({"agent_0": True, "agent_1": False})
    assert not all_agents({})
