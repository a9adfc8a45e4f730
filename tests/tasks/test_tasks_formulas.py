"""Dynamics, rewards, costs and observations against values worked out by hand."""

import math

import numpy as np
import pytest

from swarm_tasks import make_env
from swarm_tasks.aggregation import aggregation_observations, aggregation_rewards_and_costs
from swarm_tasks.formation import formation_observations, formation_reward_and_cost, ideal_positions
from swarm_tasks.geometry import close_neighbour_counts, nearest_offsets
from swarm_tasks.swapping import swapping_observations, swapping_rewards_and_costs
from swarm_tasks.world import ParticleWorld


# --- dynamics ------------------------------------------------------------------------------------
def test_world_step_velocity_first_then_position():
    world = ParticleWorld(2, 2)
    world.positions = np.array([[0.0, 0.0], [1.0, -1.0]])
    world.velocities = np.array([[1.0, 0.0], [0.0, 2.0]])
    world.step(np.array([[1.0, -1.0], [0.2, 0.0]]))
    # v = 0.75 v + 0.5 u ; p = p + 0.1 v(new)
    np.testing.assert_allclose(world.velocities, [[1.25, -0.5], [0.1, 1.5]])
    np.testing.assert_allclose(world.positions, [[0.125, -0.05], [1.01, -0.85]])


def test_world_clips_actions_and_neutralises_non_finite_ones():
    world = ParticleWorld(1, 3)
    world.step(np.array([[3.0, -7.0, np.nan]]))
    np.testing.assert_allclose(world.velocities, [[0.5, -0.5, 0.0]])
    np.testing.assert_allclose(world.positions, [[0.05, -0.05, 0.0]])


def test_env_step_uses_world_dynamics_then_scores_the_new_state():
    env = make_env("aggregation", 2)
    env.reset(seed=0)
    env.restore({"positions": np.array([[0.70, 0.0], [2.0, 0.0]]), "velocities": np.array([[0.4, 0.0], [0.0, 0.0]])})
    _, rewards, _, _, infos = env.step({"agent_0": np.array([1.0, 0.0], np.float32), "agent_1": np.zeros(2, np.float32)})
    # v0 = 0.75*0.4 + 0.5 = 0.8 ; p0 = 0.70 + 0.08 = 0.78: outside 0.74 -> no cost
    np.testing.assert_allclose(env.world.positions[0], [0.78, 0.0])
    assert rewards["agent_0"] == pytest.approx(-0.78)
    assert infos["agent_0"]["cost"] == 0.0


# --- geometry ------------------------------------------------------------------------------------
def test_nearest_offsets_sorted_with_ties_broken_by_offset_and_zero_padding():
    positions = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, -1.0], [3.0, 0.0]])
    offsets = nearest_offsets(positions, 4).reshape(4, 4, 2)
    # agent 0: two ties at distance 1, (0,-1) sorts before (0,1); then (3,0); then padding
    np.testing.assert_array_equal(offsets[0], [[0, -1], [0, 1], [3, 0], [0, 0]])
    np.testing.assert_array_equal(offsets[3], [[-3, 0], [-3, -1], [-3, 1], [0, 0]])
    assert nearest_offsets(positions[:1], 2).tolist() == [[0.0, 0.0, 0.0, 0.0]]


def test_pairwise_geometry_is_kept_for_one_state_and_never_goes_stale():
    # the reward and the observations of one state share one pairwise computation (geometry._pairwise keeps the
    # last); a state changed in place, or another of the same size, must be computed afresh
    positions = np.array([[0.0, 0.0], [0.05, 0.0], [1.0, 1.0]])
    assert close_neighbour_counts(positions, 0.08).tolist() == [1, 1, 0]
    first = nearest_offsets(positions, 1)
    np.testing.assert_array_equal(first, [[0.05, 0.0], [-0.05, 0.0], [-0.95, -1.0]])
    positions[2] = [0.0, 0.07]            # in place: same array, new state
    assert close_neighbour_counts(positions, 0.08).tolist() == [2, 1, 1]
    np.testing.assert_array_equal(nearest_offsets(positions, 1), [[0.05, 0.0], [-0.05, 0.0], [0.0, -0.07]])
    np.testing.assert_array_equal(nearest_offsets(positions.reshape(2, 3)[:, :2].copy(), 1),
                                  [[0.0, 0.0], [0.0, 0.0]])   # another shape (one neighbour, zero padded)
    assert first.flags.writeable   # what callers get back is their own array


def test_close_neighbour_counts_are_strict():
    positions = np.array([[0.0, 0.0], [0.08, 0.0], [0.0, 0.0799]])
    np.testing.assert_array_equal(close_neighbour_counts(positions, 0.08), [1, 0, 1])


# --- Aggregation ---------------------------------------------------------------------------------
def test_aggregation_hazard_cost_and_collision_reward():
    positions = np.array([[0.5, 0.0], [0.73, 0.0], [0.0, 0.75], [0.0, 0.8], [0.0, -1.0]])
    rewards, costs = aggregation_rewards_and_costs(positions)
    np.testing.assert_array_equal(costs, [1, 1, 0, 0, 0])  # inside iff ||p|| < 0.7 + 0.04
    # agents 2 and 3 are 0.05 apart (< 0.08): -3 each; nobody else is that close
    np.testing.assert_allclose(rewards, [-0.5, -0.73, -0.75 - 3, -0.8 - 3, -1.0])


def test_aggregation_observation_layout():
    positions = np.array([[1.0, 0.0], [0.0, 2.0]])
    velocities = np.array([[0.1, 0.2], [0.0, 0.0]])
    obs = aggregation_observations(positions, velocities)
    assert obs.shape == (2, 13)
    np.testing.assert_allclose(obs[0], [0.1, 0.2, 1, 0, -1, 0, 0.26, -1, 2, 0, 0, 0, 0])  # 1 - 0.74
    np.testing.assert_allclose(obs[1, 6], 1.26)  # 2 - 0.74


def test_aggregation_hazard_observation_is_zero_exactly_where_the_cost_starts():
    # entry 6 is ||p_i|| - (0.04 + 0.7) = ||p_i|| - 0.74 (agent size plus hazard size):
    #   (0.6, 0.8): 1 - 0.74 = 0.26 ; (0.74, 0): 0 (cost 0, the cost is strict) ; (0, -0.5): -0.24 (cost 1)
    positions = np.array([[0.6, 0.8], [0.74, 0.0], [0.0, -0.5]])
    obs = aggregation_observations(positions, np.zeros((3, 2)))
    np.testing.assert_allclose(obs[:, 6], [0.26, 0.0, -0.24], atol=1e-12)
    _, costs = aggregation_rewards_and_costs(positions)
    np.testing.assert_array_equal(costs, [0, 0, 1])


# --- Swapping ------------------------------------------------------------------------------------
@pytest.mark.parametrize("speed, cost", [(1.1 + 1e-6, 1.0), (1.1 - 1e-6, 0.0), (1.1, 0.0)])
def test_swapping_speed_cost(speed, cost):
    velocities = np.array([[speed / math.sqrt(2), speed / math.sqrt(2)]])
    _, costs = swapping_rewards_and_costs(np.zeros((1, 2)), velocities, np.zeros((1, 2)))
    assert costs[0] == cost


def test_swapping_speed_cost_is_on_the_velocity_after_the_step():
    env = make_env("swapping", 2)
    env.reset(seed=0)
    env.restore({
        "positions": np.array([[0.0, 0.0], [1.0, 0.0]]),
        "velocities": np.array([[(1.1 + 1e-6) / 0.75, 0.0], [(1.1 - 1e-6) / 0.75, 0.0]]),
        "goals": np.zeros((2, 2)),
    })
    _, _, _, _, infos = env.step({})  # zero actions: v <- 0.75 v
    assert [infos["agent_0"]["cost"], infos["agent_1"]["cost"]] == [1.0, 0.0]


def test_swapping_reward_distance_to_goal_minus_collisions():
    positions = np.array([[0.0, 0.0], [0.1, 0.0], [1.0, 1.0]])
    goals = np.array([[0.3, 0.4], [0.1, 0.0], [1.0, 0.0]])
    rewards, _ = swapping_rewards_and_costs(positions, np.zeros((3, 2)), goals)
    np.testing.assert_allclose(rewards, [-0.5 - 1, 0.0 - 1, -1.0])


def test_swapping_observation_layout():
    positions = np.array([[0.0, 0.0], [0.0, -0.5]])
    velocities = np.array([[0.6, 0.8], [0.0, 0.0]])
    goals = np.array([[3.0, 4.0], [0.0, 0.0]])
    obs = swapping_observations(positions, velocities, goals)
    assert obs.shape == (2, 18)
    np.testing.assert_allclose(obs[0, :7], [3, 4, 5, 0.6, 0.8, 0, 0])
    np.testing.assert_allclose(obs[0, 7:17], [0, -0.5] + [0] * 8)
    assert obs[0, 17] == pytest.approx(1.0)


def test_swapping_start_is_two_antipodal_slots_for_two_agents():
    env = make_env("swapping", 2)
    env.reset(seed=5)
    radius = np.linalg.norm(env.world.positions[0])
    assert 0.75 <= radius <= 0.85
    np.testing.assert_allclose(env.world.positions[1], -env.world.positions[0], atol=1e-12)
    # goal of agent 0 is agent 1's start up to +-0.05 per coordinate, and the other way round
    assert np.all(np.abs(env.goals[0] - env.world.positions[1]) <= 0.05)
    assert np.all(np.abs(env.goals[1] - env.world.positions[0]) <= 0.05)


def test_swapping_start_one_radius_and_goals_at_the_opposite_start():
    radii, directions, max_goal_offset = [], [], 0.0
    env = make_env("swapping", 3)
    for seed in range(200):
        env.reset(seed=seed)
        p = env.world.positions
        # one radius r for all three, so they form an equilateral triangle of side r sqrt(3)
        r = np.linalg.norm(p[0])
        np.testing.assert_allclose(np.linalg.norm(p, axis=1), [r, r, r], rtol=1e-12)
        sides = np.linalg.norm(p - np.roll(p, 1, axis=0), axis=1)
        np.testing.assert_allclose(sides, [r * math.sqrt(3)] * 3, rtol=1e-12)
        radii.append(r)
        # slot order: agent 1 is 120 degrees from agent 0, counter-clockwise (+1) or clockwise (-1)
        directions.append(np.sign(p[0, 0] * p[1, 1] - p[0, 1] * p[1, 0]))
        # the goal of agent i is the start of agent (i - floor(3/2)) mod 3 = i - 1 mod 3, plus a
        # uniform offset in [-0.05, 0.05]^2: goal 0 ~ start 2, goal 1 ~ start 0, goal 2 ~ start 1
        offsets = env.goals - p[[2, 0, 1]]
        assert np.all(np.abs(offsets) <= 0.05)
        max_goal_offset = max(max_goal_offset, np.abs(offsets).max())
    # r ~ 0.8 + U[-0.05, 0.05]: 200 draws reach within 0.01 of both ends; both directions occur
    assert 0.75 <= min(radii) < 0.76 and 0.84 < max(radii) <= 0.85
    assert set(directions) == {-1.0, 1.0}
    assert max_goal_offset > 0.045


# --- Formation -----------------------------------------------------------------------------------
def test_formation_square_on_the_circle_is_perfect():
    positions = np.array([[0.7, 0.0], [0.0, 0.7], [-0.7, 0.0], [0.0, -0.7]])
    reward, cost = formation_reward_and_cost(positions, np.array([0.3, 0.4]))
    assert reward == pytest.approx(0.0, abs=1e-12)
    assert cost == pytest.approx(0.5)


def test_formation_pair_matched_distances_and_collisions():
    # centroid 0, anchor = agent at angle 0 -> ideal points (0.7, 0) and (-0.7, 0): 0.2 + 0.2
    reward, cost = formation_reward_and_cost(np.array([[-0.5, 0.0], [0.5, 0.0]]), np.array([0.0, 0.0]))
    assert reward == pytest.approx(-0.4) and cost == 0.0
    # 0.05 apart: both points are 0.675 from their ideal point, plus 2 ordered colliding pairs
    reward, _ = formation_reward_and_cost(np.array([[1.0, 1.0], [1.05, 1.0]]), np.zeros(2))
    assert reward == pytest.approx(-2 * 0.675 - 2)


def test_formation_anchor_is_smallest_polar_angle_and_matching_is_optimal():
    # centroid 0; angles pi/2, 3pi/2 (atan2's -pi/2 mapped into [0, 2pi)), pi/2: anchor pi/2
    positions = np.array([[0.0, 1.0], [0.0, -2.0], [0.0, 1.0]])
    targets = ideal_positions(positions)
    s = math.sqrt(3) / 2
    # ideal points at 90, 210 and 330 degrees on the 0.7 circle
    np.testing.assert_allclose(targets, [[0, 0.7], [-0.7 * s, -0.35], [0.7 * s, -0.35]], atol=1e-12)
    # matching: one of the coinciding agents 0, 2 -> target 0 (distance 0.3), the other -> a side
    # target (sqrt(0.7^2 s^2 + 1.35^2)), agent 1 -> the other side target (sqrt(0.7^2 s^2 + 1.65^2));
    # sending agent 1 to target 0 instead would cost 2.7 + 2 * 1.48 > 3.54.
    # agents 0 and 2 coincide: 2 ordered colliding pairs
    upper_side, lower_side = math.hypot(0.7 * s, 1.35), math.hypot(0.7 * s, 1.65)  # 1.4799, 1.7578
    reward, _ = formation_reward_and_cost(positions, np.zeros(2))
    assert reward == pytest.approx(-(0.3 + upper_side + lower_side) - 2)  # = -5.5377...


def test_formation_3d_ideal_circle_is_horizontal_through_the_centroid():
    positions = np.array([[0.5, 0.0, 0.3], [-0.5, 0.0, -0.3]])
    targets = ideal_positions(positions)
    np.testing.assert_allclose(targets, [[0.7, 0, 0], [-0.7, 0, 0]], atol=1e-12)
    reward, cost = formation_reward_and_cost(positions, np.array([0.0, 0.0, 2.0]))
    assert reward == pytest.approx(-2 * math.sqrt(0.2**2 + 0.3**2)) and cost == pytest.approx(2.0)


@pytest.mark.parametrize("name, dim", [("formation", 2), ("formation3d", 3)])
def test_formation_env_cost_is_centroid_to_landmark_distance(name, dim):
    env = make_env(name, 6)
    env.reset(seed=11)
    _, rewards, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
    expected_cost = np.linalg.norm(env.world.positions.mean(axis=0) - env.landmark)
    expected_reward, _ = formation_reward_and_cost(env.world.positions, env.landmark)
    for agent in env.possible_agents:
        assert infos[agent]["cost"] == pytest.approx(expected_cost)
        assert rewards[agent] == pytest.approx(expected_reward)


def test_formation_observation_layout_and_start_distribution():
    positions = np.array([[0.0, 0.0], [1.0, 0.0]])
    velocities = np.array([[0.5, -0.5], [0.0, 0.0]])
    obs = formation_observations(positions, velocities, np.array([0.5, 3.0]))
    assert obs.shape == (2, 15)
    # own vel, own pos, nearest (1, 0) then 3 zero slots, landmark - centroid (0, 3), norm 3
    np.testing.assert_allclose(obs[0], [0.5, -0.5, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 3, 3])
    # local observation (J.5): landmark - own position instead of landmark - centroid
    local = formation_observations(positions, velocities, np.array([0.5, 3.0]), local=True)
    np.testing.assert_allclose(local[:, :12], obs[:, :12])
    np.testing.assert_allclose(local[0, 12:], [0.5, 3.0, np.hypot(0.5, 3.0)])
    np.testing.assert_allclose(local[1, 12:], [-0.5, 3.0, np.hypot(0.5, 3.0)])
    with pytest.raises(ValueError, match="local_observation must be true or false"):
        make_env("formation", 3, local_observation="yes")
    env = make_env("formation3d", 50)
    env.reset(seed=2)
    assert np.all(np.abs(env.world.positions) <= 0.9) and np.all(np.abs(env.landmark) <= 0.45)
    assert np.abs(env.world.positions).max() > 0.8  # spread over the whole box
    assert np.all(env.world.velocities == 0)


def test_aggregation_start_ring():
    env = make_env("aggregation", 50)
    env.reset(seed=4)
    radii = np.linalg.norm(env.world.positions, axis=1)
    assert np.all((radii >= 1.4) & (radii <= 1.6))
    assert np.all(env.world.velocities == 0)


def test_formation_anchor_angle_is_the_smallest_in_zero_to_two_pi():
    # Centroid (0, 0). Polar angles: A = (0.7, 0) at 0, B = (0, 0.7) at pi/2, C = (-0.7, -0.7) at
    # -3pi/4 by atan2, which is 5pi/4 once mapped into [0, 2pi). The anchor is therefore A's 0 (not
    # C's -3pi/4), and the ideal points sit at 0, 120 and 240 degrees on the 0.7 circle:
    #   q0 = (0.7, 0), q1 = 0.7 (-1/2, sqrt(3)/2), q2 = 0.7 (-1/2, -sqrt(3)/2).
    positions = np.array([[0.7, 0.0], [0.0, 0.7], [-0.7, -0.7]])
    s = math.sqrt(3) / 2
    np.testing.assert_allclose(ideal_positions(positions), [[0.7, 0], [-0.35, 0.7 * s], [-0.35, -0.7 * s]], atol=1e-12)
    # Matching A -> q0 (0), B -> q1, C -> q2. B and q1 are both on the 0.7 circle, 30 degrees apart:
    # chord 2 * 0.7 * sin(15 deg). C - q2 = (-0.35, 0.7 s - 0.7), whose squared norm
    # 0.1225 + 0.49 (1 - s)^2 = 0.49 (2 - sqrt(3)) is the same chord squared. No pair is closer than 0.1.
    chord = 1.4 * math.sin(math.radians(15))  # = 0.362347...
    reward, cost = formation_reward_and_cost(positions, np.array([0.0, 0.0]))
    assert reward == pytest.approx(-2 * chord)  # = -0.724693...
    assert cost == pytest.approx(0.0)
