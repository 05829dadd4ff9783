"""Feature maps: the paper's polynomial basis, the other families (total-degree polynomial, RBF,
Fourier, standardization) and their array cores: shapes, names, known values, invariances."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from wlps._validation import ParameterError, ShapeError
from wlps.features import (
    RBF,
    Fourier,
    Identity,
    Polynomial,
    Standardized,
    TotalDegreePolynomial,
    feature_families,
)
from wlps.features.maps import (
    fourier_features,
    median_distance,
    monomial_exponents,
    poly_features,
    rbf_features,
    total_degree_features,
)


@settings(max_examples=50, deadline=None)
@given(arrays(float, st.tuples(st.integers(1, 4), st.integers(1, 30)),
              elements=st.floats(-10, 10)), st.integers(0, 6))
def test_poly_features_are_the_powers(X, k):
    P = poly_features(X, k)
    assert P.shape == X.shape + (k + 1,)
    want = X[..., None] ** np.arange(k + 1)
    np.testing.assert_allclose(P, want, rtol=1e-13, atol=1e-300)
    assert np.all(P[..., 0] == 1.0)


def test_polynomial_design_is_nested_and_dimension_major():
    X = np.array([[2.0, -1.0], [0.5, 3.0]])
    P = Polynomial(2, d_x=2).transform(X)
    np.testing.assert_array_equal(P, [[1, 2, 4, -1, 1], [1, 0.5, 0.25, 3, 9]])
    assert Polynomial(2, d_x=2).names() == ["1", "x0^1", "x0^2", "x1^1", "x1^2"]
    x = np.linspace(-2, 2, 7)
    np.testing.assert_array_equal(Polynomial(5).transform(x)[:, :3], Polynomial(2).transform(x))


def test_identity_features():
    X = np.array([[1.0, 2.0]])
    np.testing.assert_array_equal(Identity(d_x=2).transform(X), [[1, 1, 2]])
    np.testing.assert_array_equal(Identity(d_x=2, bias=False).transform(X), X)


# ----------------------------------------------------------------------------- the families
STATES = np.random.default_rng(0).normal(size=(50, 3))


@pytest.mark.parametrize("d_x,k", [(1, 0), (1, 4), (2, 3), (3, 2), (4, 3)])
def test_total_degree_counts_every_monomial_once(d_x, k):
    E = monomial_exponents(d_x, k)
    assert E.shape == (math.comb(d_x + k, k), d_x)
    assert len({tuple(r) for r in E}) == E.shape[0] and E.sum(axis=1).max() == k
    assert np.all(np.diff(E.sum(axis=1)) >= 0)  # graded: by total degree
    m = TotalDegreePolynomial(k, d_x=d_x)
    X = np.random.default_rng(1).normal(size=(7, d_x))
    Phi = m.transform(X)
    assert Phi.shape == (7, m.n_features) and len(m.names()) == m.n_features
    np.testing.assert_allclose(Phi, np.prod(X[:, None, :] ** E, axis=-1), rtol=1e-13)


def test_total_degree_known_values_names_and_nesting():
    m = TotalDegreePolynomial(2, d_x=2)
    np.testing.assert_array_equal(m.transform(np.array([[2.0, 3.0]])), [[1, 2, 3, 4, 6, 9]])
    assert m.names() == ["1", "x0", "x1", "x0^2", "x0*x1", "x1^2"]
    big = TotalDegreePolynomial(4, d_x=3).transform(STATES)
    np.testing.assert_array_equal(big[:, :10], TotalDegreePolynomial(2, d_x=3).transform(STATES))
    # in one dimension it is the paper's basis, bit for bit
    x = np.linspace(-2, 2, 9)
    np.testing.assert_array_equal(TotalDegreePolynomial(5).transform(x), Polynomial(5).transform(x))
    assert TotalDegreePolynomial(5).names() == Polynomial(5).names()
    # the array core takes leading axes
    Xb = np.random.default_rng(2).normal(size=(4, 6, 2))
    np.testing.assert_array_equal(total_degree_features(Xb, 3)[1], total_degree_features(Xb[1], 3))


def test_rbf_known_values_and_grid():
    m = RBF([[0.0, 0.0], [1.0, 0.0]], bandwidth=2.0)
    Phi = m.transform(np.array([[1.0, 1.0]]))
    np.testing.assert_allclose(Phi, [[1.0, np.exp(-2 / 8), np.exp(-1 / 8)]], rtol=1e-14)
    assert m.names() == ["1", "rbf0", "rbf1"] and m.n_features == 3 and m.d_x == 2
    g = RBF.grid(2, 3, low=-1.0, high=[1.0, 3.0], bandwidth=1.0, bias=False)
    np.testing.assert_array_equal(np.asarray(g.centres)[:4], [[-1, -1], [-1, 1], [-1, 3], [0, -1]])
    assert g.n_features == 9 and g.names()[0] == "rbf0"
    assert RBF.grid(1, 1, low=0.0, high=2.0).centres == ((1.0,),)


def test_rbf_is_invariant_to_moving_states_and_centres_together():
    m = RBF.random(3, 8, seed=4, bandwidth=0.9)
    shift = np.array([0.3, -2.0, 5.0])
    moved = RBF(np.asarray(m.centres) + shift, bandwidth=0.9)
    np.testing.assert_allclose(moved.transform(STATES + shift), m.transform(STATES), rtol=1e-12)
    # and to scaling both with the bandwidth
    scaled = RBF(2.5 * np.asarray(m.centres), bandwidth=2.5 * 0.9)
    np.testing.assert_allclose(scaled.transform(2.5 * STATES), m.transform(STATES), rtol=1e-12)
    Xb = np.random.default_rng(5).normal(size=(2, 4, 3))
    np.testing.assert_array_equal(rbf_features(Xb, m.centres, 0.9)[0], rbf_features(Xb[0], m.centres, 0.9))


def test_random_maps_are_seeded_values():
    assert RBF.random(3, 5, seed=7) == RBF.random(3, 5, seed=7)
    assert RBF.random(3, 5, seed=7) != RBF.random(3, 5, seed=8)
    assert hash(Fourier.random(2, 4, seed=1)) == hash(Fourier.random(2, 4, seed=1))
    C = np.asarray(RBF.random(2, 200, seed=9, low=[0.0, -5.0], high=[1.0, 5.0]).centres)
    assert C[:, 0].min() >= 0 and C[:, 0].max() < 1 and C[:, 1].min() >= -5 and C[:, 1].max() < 5
    with pytest.raises(ParameterError, match="seed"):
        RBF.random(2, 5, seed=None)
    m = RBF.random(2, 3, seed=1, bandwidth=1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.bandwidth = 2.0


def test_median_heuristic_fit_returns_a_new_map():
    X = np.array([[0.0], [1.0], [3.0]])  # pairwise distances 1, 2, 3
    assert median_distance(X) == 2.0
    m = RBF.grid(1, 4)
    with pytest.raises(ParameterError, match="bandwidth is not set"):
        m.transform(X)
    f = m.fit(X)
    assert f.bandwidth == 2.0 and m.bandwidth is None and f.centres == m.centres
    assert f.fit(10 * X) is f  # a set bandwidth is kept: fit is idempotent
    # the heuristic scales with the states, so the fitted map is scale-invariant
    g = RBF(5.0 * np.asarray(m.centres)).fit(5.0 * STATES[:, :1])
    np.testing.assert_allclose(g.transform(5.0 * STATES[:, :1]), m.fit(STATES[:, :1]).transform(STATES[:, :1]),
                               rtol=1e-12)
    with pytest.raises(ParameterError, match="median distance"):
        median_distance(np.zeros((5, 2)))
    # more rows than max_rows: evenly spaced rows, deterministic
    big = np.random.default_rng(3).normal(size=(3000, 2))
    assert median_distance(big, max_rows=500) == median_distance(big[np.linspace(0, 2999, 500).round().astype(int)])


def test_fourier_grid_is_the_cosine_basis_on_the_box():
    m = Fourier.grid(2, 2, low=0.0, high=[1.0, 2.0])
    assert m.n_frequencies == 8 and m.n_features == 9 and len(m.names()) == 9
    x = np.array([[0.25, 0.5]])
    c = np.array([(i, j) for i in range(3) for j in range(3)][1:], dtype=float)
    want = np.cos(np.pi * (c @ np.array([0.25, 0.5 / 2.0])))
    np.testing.assert_allclose(m.transform(x), [np.concatenate([[1.0], want])], rtol=1e-13, atol=1e-15)
    # on [-1, 1] the same basis is that of [0, 1] after the affine map
    np.testing.assert_allclose(Fourier.grid(3, 2).transform(2 * np.abs(STATES) % 2 - 1),
                               Fourier.grid(3, 2, low=0.0, high=1.0).transform((2 * np.abs(STATES) % 2) / 2),
                               rtol=1e-12, atol=1e-12)


def test_random_fourier_features_approximate_the_gaussian_kernel():
    """2/m sum_j cos(w_j x/h + b_j) cos(w_j y/h + b_j) -> exp(-|x-y|^2/(2h^2)); tolerance 4 SE."""
    m = Fourier.random(2, 4000, seed=12, bandwidth=1.3, bias=False)
    x, y = np.array([[0.2, -0.4]]), np.array([[1.0, 0.1]])
    terms = 2.0 * m.transform(x)[0] * m.transform(y)[0]
    k = np.exp(-np.sum((x - y) ** 2) / (2 * 1.3**2))
    assert abs(terms.mean() - k) <= 4 * terms.std(ddof=1) / np.sqrt(terms.size)
    f = Fourier.random(2, 6, seed=3)
    with pytest.raises(ParameterError, match="bandwidth is not set"):
        f.transform(x)
    assert f.fit(STATES[:, :2]).bandwidth == median_distance(STATES[:, :2])
    Xb = np.random.default_rng(6).normal(size=(3, 4, 2))
    np.testing.assert_array_equal(fourier_features(Xb, m.frequencies, m.phases, 1.3)[2],
                                  fourier_features(Xb[2], m.frequencies, m.phases, 1.3))


def test_standardized_from_data():
    X = 3.0 + 4.0 * STATES
    X[:, 2] = 7.0  # a constant state dimension is only centred
    s = Standardized.fit(Identity(d_x=3), X)
    np.testing.assert_allclose(s.mean, [3.0 + 4 * STATES[:, 0].mean(), 3.0 + 4 * STATES[:, 1].mean(), 7.0])
    assert s.scale[2] == 1.0
    Z = s.transform(X)[:, 1:]
    np.testing.assert_allclose(Z[:, :2].mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(Z[:, :2].std(axis=0), 1.0, rtol=1e-12)
    assert s.names() == Identity(d_x=3).names() and s.n_features == 4
    # an affine change of the raw states changes nothing after standardization
    t = Standardized.fit(RBF.grid(3, 2), -2.0 * X + 5.0)
    u = Standardized.fit(RBF.grid(3, 2), X)
    np.testing.assert_allclose(t.transform(-2.0 * X[:, :] + 5.0), RBF(-np.asarray(u.base.centres), u.base.bandwidth)
                               .transform(u.standardize(X)), rtol=1e-10)
    # the base's bandwidth is fitted to the standardized states
    assert u.base.bandwidth == median_distance(u.standardize(X))
    with pytest.raises(ShapeError):
        Standardized(Identity(d_x=2), [0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    with pytest.raises(ParameterError, match="scale must be > 0"):
        Standardized(Identity(d_x=1), [0.0], [0.0])


@pytest.mark.parametrize("m", [TotalDegreePolynomial(3, d_x=3), RBF.grid(3, 2, bandwidth=1.0),
                               RBF.random(3, 6, seed=0, bandwidth=1.0, bias=False), Fourier.grid(3, 1),
                               Fourier.random(3, 5, seed=0, bandwidth=1.0),
                               Standardized.fit(Fourier.random(3, 5, seed=1), STATES)])
def test_every_family_has_the_feature_map_contract(m):
    Phi = m.transform(STATES)
    assert Phi.shape == (50, m.n_features) and len(m.names()) == m.n_features
    assert np.all(np.isfinite(Phi))
    np.testing.assert_array_equal(m.transform(STATES[:5]), Phi[:5])  # row by row
    with pytest.raises(ShapeError):
        m.transform(STATES[:, :2])
    assert "d_x=3" in repr(m) or m.d_x == 3


def test_feature_families_from_one_spec():
    fams = feature_families("poly:1-3,rbf:10-50,fourier:8-64", STATES, seed=4)
    names = [nm for nm, _ in fams]
    assert names == ["poly:1", "poly:2", "poly:3", "rbf:10", "rbf:20", "rbf:40", "rbf:50",
                     "fourier:8", "fourier:16", "fourier:32", "fourier:64"]
    sizes = [m.n_features for _, m in fams]
    # every family is full rank on the 50 states but the two with more columns than states,
    # which keep at most 50 columns that span them (drop_dependent_columns)
    assert sizes[:6] + sizes[7:10] == [4, 10, 20, 11, 21, 41, 9, 17, 33]
    assert sizes[6] <= 50 and sizes[10] <= 50
    full = feature_families("poly:1-3,rbf:10-50,fourier:8-64", STATES, seed=4, rtol=None)
    assert [m.n_features for _, m in full] == [4, 10, 20, 11, 21, 41, 51, 9, 17, 33, 65]
    for (nm, m), (_, f) in zip(fams, full):
        assert isinstance(f, Standardized) and f.transform(STATES).shape == (50, f.n_features)
        assert m == f or (nm in ("rbf:50", "fourier:64") and m.base == f)
    rbf = dict(fams)["rbf:20"]
    assert rbf.base.bandwidth == median_distance(rbf.standardize(STATES))
    assert np.all(np.abs(np.asarray(rbf.base.centres)) <= 2.0)
    # a candidate is the same map whatever else the spec lists, and the seed changes it
    assert dict(feature_families("rbf:20/5", STATES, seed=4))["rbf:20"] == rbf
    assert dict(feature_families("rbf:20", STATES, seed=5))["rbf:20"] != rbf
    assert [nm for nm, _ in feature_families("fourier:3-3, poly:0", STATES)] == ["fourier:3", "poly:0"]


@pytest.mark.parametrize("spec,match", [("", "at least one"), ("poly", "family:sizes"),
                                        ("spline:3", "family must be one of"), ("rbf:0", ">= 1"),
                                        ("poly:3-1", "a <= b"), ("rbf:x", "integers"),
                                        ("poly:2,poly:1-2", "twice")])
def test_feature_families_bad_specs(spec, match):
    with pytest.raises(ParameterError, match=match):
        feature_families(spec, STATES)


def test_complex_states_are_refused_not_cut_to_their_real_part():
    from wlps._validation import ParameterTypeError
    from wlps.features.maps import Polynomial, as_states

    with pytest.raises(ParameterTypeError, match="X must be real"):
        Polynomial(order=2).transform(np.array([0.5, 1.0 + 2j]))
    # real input of any numeric dtype still converts; float64 arrays pass through uncopied
    X = np.arange(3.0)
    assert as_states(X).base is X
    np.testing.assert_array_equal(as_states([1, 2, 3]), X[:, None] + 1)
