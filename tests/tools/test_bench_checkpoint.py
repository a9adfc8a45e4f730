"""The benchmark's checkpoint section (bench/micro.py) writes a node's checkpoints as a run does: periodic ones with
the buffer in its segment files beside the checkpoint, and a final one with the last 200 episodes inside it."""
import pytest

from bench.micro import checkpoint_cost
from launch.inprocess import EPISODE_LENGTH, task_dims


@pytest.mark.timeout(120)
def test_periodic_and_final_checkpoints_are_timed_and_the_final_one_holds_200_episodes():
    res = checkpoint_cost(3, task="formation", hidden=16, seed=0, reps=2)
    assert res["n"] == 3 and res["every_episodes"] == 50
    assert 0 < res["checkpoint_s"] < 30 and 0 < res["final_checkpoint_s"] < 30
    obs_dim, act_dim = task_dims("formation", 3)
    # 200 episodes of L+1 joint observations, L joint actions, reward, cost (float32), terminated (bool), length
    episodes = 200 * (((EPISODE_LENGTH + 1) * 3 * obs_dim + EPISODE_LENGTH * 3 * act_dim + 2 * EPISODE_LENGTH) * 4
                      + EPISODE_LENGTH + 8)
    assert episodes <= res["final_bytes"] - res["bytes"] <= episodes + 100_000   # plus the pickling's own bytes
