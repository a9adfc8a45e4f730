"""The cost-to-go a bootstrapping cost critic estimates from a cost profile, and where each dual test meets b:
computed by hand."""
from __future__ import annotations

import numpy as np
import pytest

from launch.cost_profile import cost_to_go, dual_tests, older_transitions

pytestmark = pytest.mark.timeout(60)


def test_the_cost_to_go_bootstraps_past_the_end_with_the_last_steps_mean():
    # c = [0, 2, 2], γ = 0.5, tail over the last 2 steps: c_∞ = 2, worth 2 / (1 - 0.5) = 4 from T on
    # G_2 = 2 + 0.5 · 4 = 4; G_1 = 2 + 0.5 · 4 = 4; G_0 = 0 + 0.5 · 4 = 2
    np.testing.assert_allclose(cost_to_go([0.0, 2.0, 2.0], 0.5, tail_steps=2), [2.0, 4.0, 4.0])
    # a single cost at the start and none after it: G_0 = 1, every later G_t = 0
    np.testing.assert_allclose(cost_to_go([1.0, 0, 0, 0, 0, 0], 0.5), [1.0, 0, 0, 0, 0, 0])


def test_a_front_loaded_cost_makes_the_buffer_test_lenient_and_the_first_state_test_strict():
    tests = dual_tests([1.0, 0, 0, 0, 0, 0], gamma=0.5, b_bar=2.0)
    # b = (1 - 0.5^6) · 2 / (0.5 · 6) = (63/64) · 2/3 = 0.65625; 20c's analogue c̄ / (1 - γ) = (1/6) / 0.5 = 1/3
    assert tests["b"] == pytest.approx(0.65625) and tests["episode_cost"] == 1.0
    # buffer: mean G_t = 1/6, a share of 0.5; first state: G_0 = 1, a share of 3
    assert tests["share"] == pytest.approx({"buffer": 0.5, "start": 3.0})
    # met at T b (1 - γ) / share = 6 · 0.65625 · 0.5 / share
    assert tests["met_at"] == pytest.approx({"buffer": 3.9375, "start": 0.65625})


def test_an_even_cost_gives_both_tests_the_undiscounted_equivalent_of_b():
    # c constant over T = 25 steps: G_t = c / (1 - γ) at every t, both shares 1, and either test is met at
    # (1 - γ^T) b̄, 1.4452 for Formation's b̄ = 2 and γ = 0.95
    tests = dual_tests(np.full(25, 0.1), gamma=0.95, b_bar=2.0)
    assert tests["share"] == pytest.approx({"buffer": 1.0, "start": 1.0})
    assert tests["met_at"]["buffer"] == pytest.approx((1 - 0.95 ** 25) * 2.0) == pytest.approx(1.4452, abs=1e-4)
    assert tests["b"] == pytest.approx(1.1562, abs=1e-4)


def test_episodes_without_cost_are_a_clear_error():
    with pytest.raises(ValueError, match="cost nothing"):
        dual_tests(np.zeros(25), gamma=0.95, b_bar=2.0)


def test_older_costlier_episodes_in_the_buffer_raise_its_mean_to_first_order():
    costs = [4.0, 4.0, 2.0, 2.0]
    # a buffer of 2 episodes, the last 2 episodes: after episode 2 it holds episodes 1-2 (mean 3), after
    # episode 3 episodes 2-3 (mean 2); 2.5 on average against the window's 2: ratio 1.25, adding
    # (1 - γ)(1.25 - 1) = 0.125 for γ = 0.5
    old = older_transitions(costs, buffer_episodes=2, window=2, gamma=0.5)
    assert old == pytest.approx({"buffer_cost": 2.5, "window_cost": 2.0, "ratio": 1.25, "adds": 0.125})
    # a buffer that holds the whole run: (4 + 4 + 2) / 3 and 12 / 4, 19/6 on average, ratio 19/12
    old = older_transitions(costs, buffer_episodes=100, window=2, gamma=0.5)
    assert old["buffer_cost"] == pytest.approx(19 / 6) and old["adds"] == pytest.approx(0.5 * 7 / 12)
    # a steady cost: the buffer is the window, nothing added
    assert older_transitions([3.0] * 6, 4, 3, 0.95)["adds"] == pytest.approx(0.0)


def test_the_buffer_comparison_needs_the_window_and_a_cost():
    with pytest.raises(ValueError, match="window"):
        older_transitions([1.0, 1.0], buffer_episodes=5, window=3, gamma=0.95)
    with pytest.raises(ValueError, match="cost nothing"):
        older_transitions([1.0, 0.0, 0.0], buffer_episodes=5, window=2, gamma=0.95)


def _policy(dual_states: str = "buffer"):
    from types import SimpleNamespace
    return SimpleNamespace(cfg=SimpleNamespace(gamma=0.5, cost_threshold=2.0, buffer_size=12, dual_states=dual_states),
                           run=SimpleNamespace(episode_length=6))


def _metrics(run_dir, costs, qc):
    run_dir.mkdir()
    lines = ["episode,team_cost,qc_mean_mean"] + [f"{e},{c},{q}" for e, (c, q) in enumerate(zip(costs, qc))]
    (run_dir / "metrics.csv").write_text("\n".join(lines) + "\n")


def test_the_report_sets_the_buffer_comparison_beside_the_logged_estimate(tmp_path):
    from launch.cost_profile import describe
    profile = np.array([[1.0, 0, 0, 0, 0, 0]])            # buffer share 0.5 (above), T = 6, B = 12: 2 episodes
    _metrics(tmp_path / "run", [4, 4, 2, 2], ["", 0.1, 0.5, 0.5])
    text = describe(tmp_path / "run", _policy(), profile, window=2)
    # ratio 1.25 adds 0.125 (above): 0.625; logged 0.5 against the window's 20c analogue 2 / 6 / 0.5 = 2/3: 0.75
    assert text.splitlines()[-1] == ("  last 2 training episodes: the buffer's cost 2.500 per episode, 1.25 times "
                                     "theirs (2.000); its older actions add +0.125 to the buffer share: 0.625 "
                                     "(Q̂_c logged at the buffer test's states: 0.750 of 20c)")
    # the first-state test's estimate is set beside the first-state share (G_0 = 1 against 1/6 / 0.5: 3)
    assert describe(tmp_path / "run", _policy("start"), profile, window=2).endswith(
        "; Q̂_c logged at the first-state test's states: 0.750 of 20c, against the first-state share 3.000")
    # a window longer than the run, or no metrics.csv: the profile's three lines alone
    assert len(describe(tmp_path / "run", _policy(), profile, window=5).splitlines()) == 3
    assert len(describe(tmp_path, _policy(), profile, window=2).splitlines()) == 3


def test_a_window_without_cost_is_said_and_not_an_error(tmp_path):
    from launch.cost_profile import describe
    _metrics(tmp_path / "run", [1, 1, 0, 0], [0.1, 0.1, 0.0, 0.0])
    text = describe(tmp_path / "run", _policy(), np.array([[1.0, 0, 0, 0, 0, 0]]), window=2)
    assert text.splitlines()[-1] == "  last 2 training episodes cost nothing: no buffer comparison"
