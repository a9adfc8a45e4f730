"""The cost-to-go a bootstrapping cost critic estimates from a cost profile, and where each dual test meets b:
computed by hand."""
from __future__ import annotations

import numpy as np
import pytest

from launch.cost_profile import cost_to_go, dual_tests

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
