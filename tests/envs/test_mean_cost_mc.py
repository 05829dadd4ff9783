"""The Monte Carlo mean-policy cost (for polynomial policies) against the closed form."""

from __future__ import annotations

import numpy as np
import pytest

from wlps._validation import ParameterError
from wlps.envs import lqg_truth


def test_monte_carlo_excess_matches_the_closed_form_for_linear_policies():
    coef = np.array([[0.0, -0.5, 0.0], [0.05, -0.7, 0.0], [0.0, -0.62, 0.0], [0.1, -1.2, 0.0]])
    exact = lqg_truth.excess_mean_policy_cost(coef[:, 0], coef[:, 1], 0.99)
    for seed in range(3):
        ex, se = lqg_truth.excess_mean_policy_cost_mc(coef, 0.99, seed=seed)
        assert np.all(se > 0)
        assert np.all(np.abs(ex - exact) < 4.5 * se + 1e-12), (ex, exact, se)


def test_monte_carlo_excess_is_sharp_near_the_optimum_and_sees_nonlinear_terms():
    opt = lqg_truth.optimal_params(0.99)
    near = np.array([[opt[0], opt[1], 0.0], [opt[0], opt[1], 0.05]])
    ex, se = lqg_truth.excess_mean_policy_cost_mc(near, 0.99, seed=0)
    assert abs(ex[0]) < 1e-12  # the optimum against itself on the same noise
    assert ex[1] > 4 * se[1]  # a quadratic term costs something, and the estimate says so


def test_monte_carlo_excess_is_infinite_for_a_diverging_policy():
    ex, se = lqg_truth.excess_mean_policy_cost_mc(np.array([[0.0, 0.5, 0.3]]), 0.99, n_steps=200)
    assert np.isinf(ex[0]) and np.isinf(se[0])


def test_monte_carlo_excess_rejects_a_too_short_run():
    with pytest.raises(ParameterError, match="n_steps"):
        lqg_truth.excess_mean_policy_cost_mc(np.array([[0.0, -0.5]]), 0.99, n_steps=5)
