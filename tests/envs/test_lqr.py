"""Tests of the multi-dimensional LQG task (``wlps.envs.lqr``) and its truth (``lqr_truth``).

Expected values come from independent routes: the 1-D closed forms of ``lqg_truth``, the
residuals of the Riccati and Lyapunov equations, the optimality of the Riccati gain among
perturbed gains, and Monte Carlo simulations of many independent chains (tolerance 4 standard
errors across chains, fixed seeds).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

from wlps._validation import ParameterError, ShapeError
from wlps.envs import lqg_truth as lt
from wlps.envs import lqr_truth as rt
from wlps.envs.lqg import LQGEnv, LQGTask
from wlps.envs.lqr import LQREnv, LQRTask

# A 3-D, 2-action system whose open loop is unstable (eigenvalue 1.1), with coupled costs.
A3 = np.array([[1.05, 0.10, 0.00], [0.00, 0.95, 0.20], [0.10, 0.00, 0.90]])
B3 = np.array([[1.0, 0.0], [0.0, 0.5], [0.3, 1.0]])
Q3 = np.array([[1.0, 0.2, 0.0], [0.2, 0.5, 0.1], [0.0, 0.1, 2.0]])
R3 = np.array([[1.0, 0.2], [0.2, 0.5]])
W3 = np.array([[0.25, 0.05, 0.0], [0.05, 0.16, 0.02], [0.0, 0.02, 0.09]])
S3 = np.array([[0.3, 0.1], [0.1, 0.2]])
BETA = 0.95


def _task3(**kw):
    return LQRTask(A=A3, B=B3, Q=Q3, R=R3, noise_cov=W3, **kw)


# ----------------------------------------------------------------------------- 1-D = lqg_truth
@pytest.mark.parametrize("beta", [0.0, 0.5, 0.9, 0.99])
def test_one_dimensional_gain_is_the_scalar_riccati_solution(beta):
    P, K = rt.discounted_lqr(1.0, 1.0, 1.0, 1.0, beta)
    P1, K1 = lt.discounted_riccati(beta)
    assert P.shape == (1, 1) and K.shape == (1, 1)
    np.testing.assert_allclose([P[0, 0], -K[0, 0]], [P1, K1], rtol=1e-10)


def test_paper_gain_at_beta_099():
    assert rt.discounted_lqr(1, 1, 1, 1, 0.99)[1][0, 0] == pytest.approx(-0.6152512, abs=1e-7)


@settings(max_examples=40, deadline=None)
@given(t0=st.floats(-2.0, 2.0), t1=st.floats(-1.95, -0.05), su2=st.floats(0.05, 2.0),
       sw2=st.floats(0.01, 1.0), c=st.floats(-5.0, 20.0), beta=st.floats(0.0, 0.99))
def test_one_dimensional_truth_equals_the_closed_forms(t0, t1, su2, sw2, c, beta):
    args = (1.0, 1.0, 1.0, 1.0, t1, t0)
    assert rt.stationary_reward(*args, su2, sw2, c) == pytest.approx(
        lt.stationary_reward(t0, t1, c, su2, sw2), rel=1e-9, abs=1e-9)
    assert rt.mean_policy_cost(*args, sw2) == pytest.approx(
        lt.mean_policy_cost(t0, t1, sw2), rel=1e-9, abs=1e-9)
    m, S = rt.stationary_state_moments(1.0, 1.0, t1, t0, su2, sw2)
    m1, v1 = lt.stationary_state_moments(t0, t1, su2, sw2)
    np.testing.assert_allclose([m[0], S[0, 0]], [m1, v1], rtol=1e-9, atol=1e-9)
    if beta * (1 + t1) ** 2 < 1:
        v = rt.policy_value(*args, su2, sw2, beta, c)
        np.testing.assert_allclose([v.quadratic[0, 0], v.linear[0], v.constant],
                                   lt.policy_value_coefficients([t0, t1], beta, c, None, su2, sw2),
                                   rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- residuals, optimality
def test_riccati_solution_in_3d_has_zero_residual_and_matches_scipy():
    import scipy.linalg

    P, K = rt.discounted_lqr(A3, B3, Q3, R3, BETA)
    res = rt.riccati_residual(P, A3, B3, Q3, R3, BETA)
    assert np.max(np.abs(res)) < 1e-10 * np.max(np.abs(P))
    sb = math.sqrt(BETA)
    np.testing.assert_allclose(P, scipy.linalg.solve_discrete_are(sb * A3, sb * B3, Q3, R3), rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    assert rt.spectral_radius(math.sqrt(BETA) * rt.closed_loop(A3, B3, K)) < 1
    assert rt.spectral_radius(A3) > 1  # the open loop is unstable: the gain matters


def test_riccati_gain_is_optimal_among_perturbed_gains():
    """Policy evaluation at K* gives the Riccati P; any other gain costs more in the PSD order."""
    P, K = rt.discounted_lqr(A3, B3, Q3, R3, BETA)
    at_opt = rt.policy_value(A3, B3, Q3, R3, K, None, None, W3, BETA)
    np.testing.assert_allclose(-at_opt.quadratic, P, rtol=1e-9)
    rng = np.random.default_rng(0)
    for _ in range(20):
        dK = 0.05 * rng.standard_normal(K.shape)
        other = rt.policy_value(A3, B3, Q3, R3, K + dK, None, None, W3, BETA)
        gap = np.linalg.eigvalsh(at_opt.quadratic - other.quadratic)  # P_K - P >= 0
        assert gap.min() > -1e-9 and gap.max() > 1e-6


def test_stationary_covariance_solves_the_lyapunov_equation():
    _, K = rt.discounted_lqr(A3, B3, Q3, R3, BETA)
    k = np.array([0.3, -0.2])
    m, S = rt.stationary_state_moments(A3, B3, K, k, S3, W3)
    F = A3 + B3 @ K
    np.testing.assert_allclose(S, F @ S @ F.T + B3 @ S3 @ B3.T + W3, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(m, F @ m + B3 @ k, rtol=1e-12, atol=1e-14)


# ----------------------------------------------------------------------------- Monte Carlo, 3-D
def _chains(task, K, k, S, x0, n_chains, n_steps, rng):
    """Rewards (n_steps, n_chains) of independent chains of u ~ N(k + K x, S), through the env's
    own transition and reward functions."""
    L = np.linalg.cholesky(S) if S is not None else None
    x = np.broadcast_to(x0, (n_chains, task.d_x)).astype(float)
    out = np.empty((n_steps, n_chains))
    for t in range(n_steps):
        u = k + x @ K.T
        if L is not None:
            u = u + rng.standard_normal((n_chains, task.d_u)) @ L.T
        out[t] = task.reward(x, u)
        x = task.transition(x, u, rng.standard_normal((n_chains, task.d_x)))
    return out, x


def test_stationary_reward_and_mean_policy_cost_in_3d_against_monte_carlo():
    task = _task3(reward_offset=5.0)
    _, K = rt.discounted_lqr(A3, B3, Q3, R3, BETA)
    k = np.array([0.3, -0.2])
    m, S = rt.stationary_state_moments(A3, B3, K, k, S3, W3)
    rng = np.random.default_rng(1)
    n_chains, n_steps = 2000, 200
    # start from the stationary law so that every step is a stationary draw
    x0 = m + rng.standard_normal((n_chains, 3)) @ np.linalg.cholesky(S).T
    r, _ = _chains(task, K, k, S3, x0, n_chains, n_steps, rng)
    per_chain = r.mean(axis=0)
    se = per_chain.std(ddof=1) / math.sqrt(n_chains)
    truth = rt.stationary_reward(A3, B3, Q3, R3, K, k, S3, W3, c=5.0)
    assert abs(per_chain.mean() - truth) < 4 * se, (per_chain.mean(), truth, se)
    # a different policy's stationary reward is outside the Monte Carlo band: the test can fail
    assert abs(rt.stationary_reward(A3, B3, Q3, R3, 0.8 * K, k, S3, W3, c=5.0) - truth) > 10 * se

    m0, S0 = rt.stationary_state_moments(A3, B3, K, k, None, W3)
    x0 = m0 + rng.standard_normal((n_chains, 3)) @ np.linalg.cholesky(S0).T
    r, _ = _chains(_task3(), K, k, None, x0, n_chains, n_steps, rng)
    per_chain = -r.mean(axis=0)
    se = per_chain.std(ddof=1) / math.sqrt(n_chains)
    assert abs(per_chain.mean() - rt.mean_policy_cost(A3, B3, Q3, R3, K, k, W3)) < 4 * se


def test_discounted_value_of_the_riccati_policy_in_3d_against_monte_carlo():
    """From a fixed x_1 the discounted return of u = K* x + N(0, S) has mean V(x_1), whose
    quadratic part is the Riccati solution; the offset policy is checked too."""
    task = _task3(reward_offset=1.0)
    P, K = rt.discounted_lqr(A3, B3, Q3, R3, BETA)
    x1 = np.array([1.0, -2.0, 0.5])
    n_chains, n_steps = 4000, 400  # BETA ** 400 ~ 1e-9: the cut-off tail is negligible
    disc = BETA ** np.arange(n_steps)
    for k, seed in ((np.zeros(2), 2), (np.array([0.4, -0.3]), 3)):
        r, _ = _chains(task, K, k, S3, x1, n_chains, n_steps, np.random.default_rng(seed))
        G = disc @ r
        se = G.std(ddof=1) / math.sqrt(n_chains)
        V = rt.policy_value(A3, B3, Q3, R3, K, k, S3, W3, BETA, c=1.0)
        assert abs(G.mean() - V(x1)) < 4 * se, (k, G.mean(), V(x1), se)
    assert abs(V(x1) - V(np.zeros(3))) > 10 * se  # the state-dependent part is resolved


def test_riccati_gain_beats_perturbed_gains_in_monte_carlo_by_the_analytic_margin():
    """The DARE gain by simulation: with common random numbers from x_1, the discounted return
    of u = K* x + N(0, S) exceeds that of each perturbed gain K* + dK, and the mean difference
    is V_K*(x_1) - V_K(x_1) from policy_value within 4 standard errors."""
    task = _task3()
    _, K = rt.discounted_lqr(A3, B3, Q3, R3, BETA)
    x1 = np.array([1.0, -2.0, 0.5])
    n_chains, n_steps = 400, 300  # BETA ** 300 ~ 2e-7: the cut-off tail is negligible
    disc = BETA ** np.arange(n_steps)
    best, _ = _chains(task, K, np.zeros(2), S3, x1, n_chains, n_steps, np.random.default_rng(7))
    V_best = rt.policy_value(A3, B3, Q3, R3, K, None, S3, W3, BETA)(x1)
    for j, dK in enumerate((0.15 * np.ones_like(K), -0.1 * np.eye(2, 3))):
        other, _ = _chains(task, K + dK, np.zeros(2), S3, x1, n_chains, n_steps, np.random.default_rng(7))
        gap = disc @ (best - other)
        se = gap.std(ddof=1) / math.sqrt(n_chains)
        margin = V_best - rt.policy_value(A3, B3, Q3, R3, K + dK, None, S3, W3, BETA)(x1)
        assert margin > 8 * se and abs(gap.mean() - margin) < 4 * se, (j, gap.mean(), margin, se)


# ----------------------------------------------------------------------------- validation
def test_matrix_errors_name_the_matrix():
    with pytest.raises(ShapeError, match="B must be a 3 x"):
        rt.discounted_lqr(A3, np.ones((2, 2)), Q3, R3, BETA)
    with pytest.raises(ParameterError, match="Q must be symmetric"):
        rt.discounted_lqr(A3, B3, Q3 + np.triu(np.ones((3, 3)), 1), R3, BETA)
    with pytest.raises(ParameterError, match="R must be positive definite"):
        rt.discounted_lqr(A3, B3, Q3, np.zeros((2, 2)), BETA)
    with pytest.raises(ParameterError, match="spectral radius"):
        rt.stationary_reward(A3, B3, Q3, R3, np.zeros((2, 3)), None, S3, W3)
    with pytest.raises(ShapeError, match="gain must be a 2 x 3"):
        rt.mean_policy_cost(A3, B3, Q3, R3, np.zeros((3, 2)), None, W3)
    with pytest.raises(ParameterError, match="noise_cov must be positive semi-definite"):
        LQRTask(A=A3, B=B3, noise_cov=-W3)
    with pytest.raises(ParameterError, match="either task or its fields"):
        LQREnv(LQRTask(), A=2.0)


# ----------------------------------------------------------------------------- the environment
def _checked(env):
    """``check_env`` with the warnings of unbounded Box spaces (the LQG has no bounds) allowed."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    unexpected = [str(w.message) for w in caught
                  if "infinity" not in str(w.message) and "symmetric and normalized" not in str(w.message)
                  and "different from the unwrapped" not in str(w.message)]
    assert unexpected == []


@pytest.mark.parametrize("make", [
    lambda: gym.make("wlps/LQG-v0"),
    lambda: gym.make("wlps/LQR-v0"),
    lambda: LQREnv(_task3()),
    lambda: gym.make("wlps/LQR-v0", A=A3, B=B3, Q=Q3, R=R3, noise_cov=W3),
], ids=["LQG-v0", "LQR-v0 1-D", "LQREnv 3-D", "LQR-v0 3-D"])
def test_passes_gymnasium_env_checker(make):
    import wlps.envs  # noqa: F401  (registers the ids)

    _checked(make())


def test_step_follows_the_task_equations_in_3d():
    task = _task3(reward_offset=2.0, initial_mean=[0.1, 0.2, 0.3], initial_cov=np.diag([1.0, 2.0, 0.5]))
    env = LQREnv(task)
    obs, _ = env.reset(seed=7)
    rng, _ = seeding.np_random(7)  # the env's generator, reproduced
    x = np.array([0.1, 0.2, 0.3]) + np.sqrt([1.0, 2.0, 0.5]) * rng.standard_normal(3)
    np.testing.assert_allclose(obs, x, rtol=1e-14)
    for u in ([0.5, -1.0], [0.0, 0.0], [2.0, 0.3]):
        u = np.array(u)
        obs, r, te, tr, info = env.step(u)
        assert r == pytest.approx(2.0 - x @ Q3 @ x - u @ R3 @ u, rel=1e-13)
        z = rng.standard_normal(3)
        x = A3 @ x + B3 @ u + task._noise_sd @ z
        np.testing.assert_allclose(obs, x, rtol=1e-13, atol=1e-14)
        assert te is False and tr is False and info == {"diverged": False}
    # the noise factor is a square root of W (symmetric, not Cholesky's): same law
    np.testing.assert_allclose(task._noise_sd @ task._noise_sd.T, W3, rtol=1e-12, atol=1e-15)


def test_default_lqr_env_is_the_papers_lqg_step_for_step():
    a, b = LQREnv(), LQGEnv(LQGTask(reward_offset=0.0))
    xa, _ = a.reset(seed=11)
    xb, _ = b.reset(seed=11)
    np.testing.assert_array_equal(xa, xb)
    for u in np.linspace(-2, 2, 15):
        sa, sb = a.step(np.array([u])), b.step(np.array([u]))
        np.testing.assert_array_equal(sa[0], sb[0])
        assert sa[1] == sb[1]


def test_divergence_is_a_truncation_with_finite_state():
    env = LQREnv(A=np.diag([3.0, 1.0]), B=np.eye(2), divergence_bound=100.0)
    env.reset(seed=0)
    for t in range(40):
        obs, r, te, tr, info = env.step(np.zeros(2))
        if tr:
            break
    assert tr and info["diverged"] and not te and np.all(np.isfinite(obs)) and t < 40


def test_task_is_frozen_and_records_itself():
    task = _task3()
    with pytest.raises(ValueError):
        task.A[0, 0] = 2.0
    d = json.loads(json.dumps(task.to_dict()))
    np.testing.assert_array_equal(LQRTask(**d).A, task.A)


# ----------------------------------------------------------------------------- registration
def _fresh(code: str) -> list:
    out = subprocess.run([sys.executable, "-c", "import json, sys, warnings\n" + code],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


_CHECK = (
    "from gymnasium.utils.env_checker import check_env\n"
    "def checked(env):\n"
    "    with warnings.catch_warnings(record=True) as w:\n"
    "        warnings.simplefilter('always')\n"
    "        check_env(env.unwrapped, skip_render_check=True)\n"
    "    return [str(m.message) for m in w if 'infinity' not in str(m.message)\n"
    "            and 'symmetric and normalized' not in str(m.message)]\n"
)


def test_import_wlps_changes_no_global_state_and_register_envs_makes_both_ids():
    """``import wlps`` imports no gymnasium, leaves ``sys.meta_path`` and the environment as they
    were and registers nothing; ``wlps.register_envs()`` then makes both ids, which pass check_env
    (1-D LQG, 1-D and 3-D LQR)."""
    code = (
        "import os\n"
        "finders, env = list(sys.meta_path), dict(os.environ)\n"
        "import wlps\n"
        "untouched = sys.meta_path == finders and dict(os.environ) == env\n"
        "before = 'gymnasium' in sys.modules\n"
        "import gymnasium as gym\n"
        + _CHECK +
        "unregistered = [i for i in ('wlps/LQG-v0', 'wlps/LQR-v0') if i not in gym.registry]\n"
        "ids = wlps.register_envs()\n"
        "lqg = gym.make('wlps/LQG-v0')\n"
        "lqr3 = gym.make('wlps/LQR-v0', A=[[1.05, 0.1, 0], [0, 0.9, 0.2], [0, 0, 0.8]],\n"
        "                B=[[1.0, 0], [0.5, 0.2], [0, 1.0]], Q=[[1, 0, 0], [0, 0.5, 0], [0, 0, 2]],\n"
        "                R=[[0.1, 0], [0, 0.3]], noise_cov=[[0.25, 0, 0], [0, 0.09, 0], [0, 0, 0.16]])\n"
        "bad = checked(lqg) + checked(gym.make('wlps/LQR-v0')) + checked(lqr3)\n"
        "print(json.dumps([untouched, before, unregistered, ids, type(lqg.unwrapped).__name__,\n"
        "                  lqg.spec.max_episode_steps, lqr3.observation_space.shape, bad]))\n"
    )
    untouched, before, unregistered, ids, name, steps, shape, bad = _fresh(code)
    assert untouched is True and before is False
    assert unregistered == ids == ["wlps/LQG-v0", "wlps/LQR-v0"]
    assert (name, steps, shape) == ("LQGEnv", 200, [3])
    assert bad == []


@pytest.mark.parametrize("order", [
    "import gymnasium as gym\nimport wlps\nwlps.register_envs()\n",  # the explicit call
    "import wlps.envs\nimport gymnasium as gym\n",          # the env package registers its ids
    "import gymnasium as gym\n",                             # the module-prefix form, cold
], ids=["register_envs", "wlps.envs", "prefix"])
def test_registration_in_any_import_order(order):
    make = "'wlps.envs:wlps/LQG-v0'" if "wlps" not in order else "'wlps/LQG-v0'"
    bad = _fresh(order + _CHECK + f"print(json.dumps(checked(gym.make({make}))))\n")
    assert bad == []
