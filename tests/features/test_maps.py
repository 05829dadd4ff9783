"""Feature maps: the paper's polynomial basis and its array core."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from wlps.features import Identity, Polynomial
from wlps.features.maps import poly_features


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
