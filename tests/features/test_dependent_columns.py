"""Columns of a feature family that are linearly dependent on the data are dropped once, when the
family is fitted (Pendulum's polynomials of (cos th, sin th, thdot), where cos^2 + sin^2 = 1).

References: the dimension of the polynomials of degree <= k on the cylinder S^1 x R, counted by
hand ((k + 1)^2); the minimum-norm weighted least squares of the unreduced design (numpy lstsq)
for the fit of the reduced one; the IC (eq. 12) written out; exact equality for the maps of
full-rank families and for the actions of a policy read back from policy.json.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from wlps._validation import ParameterError, ParameterTypeError, ShapeError
from wlps import training as gr
from wlps.features import Columns, Standardized, TotalDegreePolynomial, drop_dependent_columns, feature_families
from wlps.features.maps import DEPENDENCE_RTOL, independent_columns
from wlps.linalg import weighted_solve
from wlps.policies import SoftmaxPolicy
from wlps.policies.linear_gaussian import LinearGaussianPolicy
from wlps.selection import select_model


def pendulum_states(n, seed, dtype=np.float32):
    """Pendulum-v1's observation (cos th, sin th, thdot), rounded to the env's float32."""
    rng = np.random.default_rng(seed)
    th, thdot = rng.uniform(-np.pi, np.pi, n), rng.uniform(-8.0, 8.0, n)
    return np.stack([np.cos(th), np.sin(th), thdot], axis=1).astype(dtype).astype(float)


def cylinder_dimension(k):
    """Polynomials of degree <= k in (cos th, sin th, thdot) as functions on the cylinder: for each
    power j of thdot, the polynomials of degree <= k - j in (cos, sin) restricted to the circle are
    the trigonometric polynomials of degree <= k - j (dimension 2 (k - j) + 1)."""
    return sum(2 * (k - j) + 1 for j in range(k + 1))


X = pendulum_states(600, 0)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_pendulum_polynomials_keep_the_dimension_of_the_cylinder(dtype):
    Xd = pendulum_states(600, 0, dtype)
    fams = dict(feature_families("poly:1-3", Xd))
    raw = dict(feature_families("poly:1-3", Xd, rtol=None))
    w = np.random.default_rng(1).uniform(0.1, 1.0, Xd.shape[0])
    U = np.random.default_rng(2).normal(size=Xd.shape[0])
    for k in (1, 2, 3):
        f, full = fams[f"poly:{k}"], raw[f"poly:{k}"]
        assert f.n_features == cylinder_dimension(k) == (4, 9, 16)[k - 1]
        assert full.n_features == math.comb(3 + k, k)
        Phi, Phi_full = f.transform(Xd), full.transform(Xd)
        _, ok, cond = weighted_solve(Phi, U, w)  # the reduced design is well conditioned
        assert ok and cond < 100
        if k >= 2:  # before: float64 states give a singular design; the env's float32 ones a
            _, ok_full, cond_full = weighted_solve(Phi_full, U, w)  # direction of rounding noise
            assert cond_full > 1e6 and ok_full == (dtype is np.float32)
        # the kept columns span every column of the family (the same model)
        S = Phi_full / np.linalg.norm(Phi_full, axis=0)
        coef = np.linalg.lstsq(Phi, S, rcond=None)[0]
        assert np.max(np.linalg.norm(S - Phi @ coef, axis=0)) <= DEPENDENCE_RTOL
    # nested families stay nested: the kept poly:2 columns are the leading ones of poly:3
    assert fams["poly:3"].names()[:9] == fams["poly:2"].names()
    np.testing.assert_array_equal(fams["poly:3"].transform(X)[:, :9], fams["poly:2"].transform(X))
    assert fams["poly:1"] == raw["poly:1"]  # poly:1 is full rank: not wrapped


def test_the_ic_counts_the_kept_columns_and_the_fit_is_the_minimum_norm_one():
    """Every candidate now fits (the rank-deficient ones raised before); m of eq. 12 is the number
    of kept columns (+ the learned variance), and the fit is the unreduced family's minimum-norm
    weighted least squares, so "m = rank with a minimum-norm fit" would give the same IC."""
    rng = np.random.default_rng(3)
    n = X.shape[0]
    U = 0.3 * X[:, 1:2] * X[:, 2:] + rng.normal(0, 0.5, (n, 1))
    w = rng.uniform(0.0, 1.0, n)
    fams = feature_families("poly:1-3", X)
    models = [LinearGaussianPolicy(f, variance=1.0, learn_variance=True) for _, f in fams]
    table = select_model(models, X, U, w, "ic", on_error="raise")
    raw = dict(feature_families("poly:1-3", X, rtol=None))
    for k, (m, fit, score) in enumerate(zip(table.n_params, table.fits, table.scores), start=1):
        assert m == cylinder_dimension(k) + 1 == fit.n_params
        assert score == pytest.approx(fit.llf * n / w.sum() - 0.5 * m * math.log(n), rel=1e-12)
        A = np.sqrt(w)[:, None] * raw[f"poly:{k}"].transform(X)
        s = np.linalg.norm(A, axis=0)
        theta = np.linalg.lstsq(A / s, np.sqrt(w)[:, None] * U, rcond=1e-5)[0] / s[:, None]
        mean_min_norm = raw[f"poly:{k}"].transform(X) @ theta
        Theta, var = models[k - 1].split(fit.params)
        np.testing.assert_allclose(fams[k - 1][1].transform(X) @ Theta, mean_min_norm, rtol=0, atol=1e-6)
        np.testing.assert_allclose(var, np.sum(w[:, None] * (U - mean_min_norm) ** 2) / w.sum(), rtol=1e-6)


def test_a_full_rank_family_is_unchanged_bit_for_bit():
    S = np.random.default_rng(4).normal(size=(300, 4))
    spec = "poly:1-2,rbf:8-16,fourier:8"
    a, b = feature_families(spec, S, seed=2), feature_families(spec, S, seed=2, rtol=None)
    assert [nm for nm, _ in a] == [nm for nm, _ in b]
    for (_, fa), (_, fb) in zip(a, b):
        assert type(fa) is Standardized and fa == fb
        np.testing.assert_array_equal(fa.transform(S), fb.transform(S))
        p = np.arange(fa.n_features + 1, dtype=float)
        assert gr.policy_to_dict(LinearGaussianPolicy(fa, learn_variance=True), p) == \
            gr.policy_to_dict(LinearGaussianPolicy(fb, learn_variance=True), p)


@pytest.mark.parametrize("kind", ["gaussian", "softmax"])
def test_policy_json_of_a_reduced_family_reproduces_the_actions(kind, tmp_path):
    fmap = dict(feature_families("poly:3", X))["poly:3"]
    assert isinstance(fmap, Columns)
    if kind == "gaussian":
        model = LinearGaussianPolicy(fmap, variance=0.5, learn_variance=True)
    else:
        model = SoftmaxPolicy(fmap, 3)
    p = np.random.default_rng(5).normal(0, 0.3, model.n_params)
    if kind == "gaussian":
        p[-1] = 0.4
    gr.save_policy(tmp_path / "policy.json", model, p, env="Pendulum-v1")
    loaded = gr.load_policy(tmp_path / "policy.json")
    assert loaded.model == model and loaded.model.features.keep == fmap.keep
    Xn = pendulum_states(50, 6)
    act = (lambda pol: pol.mean(Xn)) if kind == "gaussian" else (lambda pol: pol.greedy(Xn))
    np.testing.assert_array_equal(act(loaded), act(model.bind(p)))
    np.testing.assert_array_equal(loaded.model.sample(p, Xn, np.random.default_rng(7)),
                                  model.sample(p, Xn, np.random.default_rng(7)))


def test_independent_columns_on_known_designs():
    rng = np.random.default_rng(8)
    a, b, c = rng.normal(size=(3, 40))
    Phi = np.stack([a, b, a + b, np.zeros(40), c, 2 * a], axis=1)
    assert independent_columns(Phi) == (0, 1, 4)
    # a dependent set loses its last member; positive column scales change nothing
    assert independent_columns(np.stack([a + b, a, b], axis=1)) == (0, 1)
    assert independent_columns(Phi * np.logspace(-3, 3, 6)) == (0, 1, 4)
    # rtol is the sine of the angle to the span of the kept columns
    u = a / np.linalg.norm(a)
    e = b - u * (u @ b)
    e /= np.linalg.norm(e)
    tilted = np.stack([u, u + 1e-3 * e], axis=1)  # sine 1e-3 / sqrt(1 + 1e-6)
    assert independent_columns(tilted, rtol=0.99e-3) == (0, 1)
    assert independent_columns(tilted, rtol=1.01e-3) == (0,)
    # never more columns than rows
    assert len(independent_columns(rng.normal(size=(5, 9)))) == 5


def test_constant_state_dimension_drops_its_powers():
    S = np.random.default_rng(9).normal(size=(100, 2))
    S[:, 1] = 3.0  # constant in this sample: centred to 0 by the standardization
    f = drop_dependent_columns(Standardized.fit(TotalDegreePolynomial(2, d_x=2), S), S)
    assert f.names() == ["1", "x0", "x0^2"]


def test_bad_input_is_refused_with_one_line_errors():
    base = TotalDegreePolynomial(2, d_x=3)
    for keep in [(2, 1), (0, 10), (), (0.0, 1.0), ((0, 1),)]:
        with pytest.raises(ParameterError, match="keep must"):
            Columns(base, keep)
    with pytest.raises(ParameterTypeError, match="base must be a FeatureMap"):
        Columns("poly", (0,))
    with pytest.raises(ParameterError, match="rtol"):
        independent_columns(np.eye(3), rtol=0.0)
    with pytest.raises(ShapeError, match="Phi must have shape"):
        independent_columns(np.ones(3))
    with pytest.raises(ParameterTypeError, match="fmap must be a FeatureMap"):
        drop_dependent_columns(np.eye(3), X)
    with pytest.raises(ParameterError, match="every feature"):
        drop_dependent_columns(Columns(base, (1,)), np.zeros((5, 3)))
    with pytest.raises(ParameterError, match="rtol"):
        feature_families("poly:2", X, rtol=2.0)


def test_a_sweep_whose_seeds_keep_different_column_counts_stacks_and_rebuilds():
    """How many columns a family keeps depends on the seed's first batch (rbf:32 on 200 Pendulum
    states keeps 33 columns at seed 1, 32 at seed 3); the sweep's arrays are padded to the
    config's width (32 centres + bias + variance = 34), so they stack, and every trial rebuilds."""
    cfg = gr.GymRunConfig.for_task("Pendulum-v1", features="poly:1,rbf:32", iterations=2, samples=200,
                                   eval_episodes=1)
    sweep = gr.SweepConfig(cfg, (1, 3))
    a = gr.gym_trials(sweep, range(2))
    assert a["params"].shape == (2, 34)
    sizes = []
    for i, s in enumerate(sweep.seeds):
        res = gr.result_from_arrays(cfg.with_seed(s), a, i)
        sizes.append(res.n_params[1])
        assert res.params.size == res.n_params[res.model_index] and np.all(np.isfinite(res.params))
        assert np.all(np.isnan(a["params"][i][res.params.size:]))
    assert sizes == [34, 33]
