"""Fuzzing: every call returns finite results or raises a typed wlps error, never a NaN or a
traceback from deep inside numpy."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from wlps import (LinearGaussianPolicy, NonFiniteError, ParameterTypeError, Polynomial, WlpsError,
                  discounted_returns, weighted_mle)
from wlps.selection import criterion_from_llf, ic, wll

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                 st.floats(-1e3, 1e3), st.sampled_from([0.0, -1.0, 1e300, -1e300]))


@SETTINGS
@given(r=arrays(np.float64, st.tuples(st.integers(1, 4), st.integers(1, 30)), elements=wild),
       beta=st.one_of(st.floats(allow_nan=True), st.floats(0, 0.999)), masks=st.booleans(),
       data=st.data())
def test_returns_finite_or_typed(r, beta, masks, data):
    kw = {}
    if masks:
        kw["terminated"] = data.draw(arrays(np.bool_, r.shape))
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            q = discounted_returns(r, beta, **kw)
    except WlpsError:
        return
    assert q.shape == r.shape
    # overflow of finite but huge rewards is the only way to a non-finite sum; it is reported
    # by the estimator that consumes Q, never hidden
    assert np.all(np.isfinite(q)) or np.any(np.abs(r) > 1e300)


@SETTINGS
@given(n=st.integers(1, 25), order=st.integers(0, 3), learn=st.booleans(), data=st.data())
def test_weighted_mle_refuses_a_non_finite_input(n, order, learn, data):
    finite = st.one_of(st.floats(-1e3, 1e3), st.sampled_from([0.0, -1.0, 1e300, -1e300]))
    X, U, w = (data.draw(arrays(np.float64, n, elements=finite)) for _ in range(3))
    where = data.draw(st.sampled_from(["X", "U", "weights"]))
    bad = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    {"X": X, "U": U, "weights": w}[where][data.draw(st.integers(0, n - 1))] = bad
    model = LinearGaussianPolicy(Polynomial(order), learn_variance=learn)
    with pytest.raises(NonFiniteError, match=where):
        weighted_mle(model, X, U, w, negative_weights=data.draw(st.sampled_from(["raise", "allow"])))


@SETTINGS
@given(order=st.integers(0, 3), extra=st.integers(2, 30), learn=st.booleans(), data=st.data())
def test_weighted_mle_on_a_well_posed_batch_is_finite_and_scale_free(order, extra, learn, data):
    """Spread states (a jittered grid), bounded actions and positive weights within a factor
    1e3 of each other, at any overall scale 1e-300..1e290: the fit always exists, is finite, and
    depends only on the ratios of the weights."""
    n = order + 1 + extra
    grid = np.linspace(-2.0, 2.0, n)
    X = grid + data.draw(arrays(np.float64, n, elements=st.floats(-0.4, 0.4))) * (grid[1] - grid[0])
    U = data.draw(arrays(np.float64, n, elements=st.floats(-10, 10)))
    ratio = data.draw(arrays(np.float64, n, elements=st.floats(1e-3, 1.0)))
    scale = 10.0 ** data.draw(st.integers(-300, 290))
    model = LinearGaussianPolicy(Polynomial(order), learn_variance=learn)
    fit = weighted_mle(model, X, U, ratio * scale)
    unit = weighted_mle(model, X, U, ratio)
    assert np.all(np.isfinite(fit.params)) and np.isfinite(fit.llf) and np.isfinite(fit.cond)
    np.testing.assert_allclose(fit.params, unit.params, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fit.llf, unit.llf * scale, rtol=1e-9)
    np.testing.assert_allclose(fit.n_eff, unit.n_eff, rtol=1e-12)
    for crit in (ic, wll):
        assert np.isfinite(crit(fit))


def test_weighted_mle_with_weights_near_the_float_limit():
    """Only ratios matter for params: 1e306 each is not a rank-0 design; at 1e308 each the sum
    of the weights is not a float, which is said (not 'rank deficient')."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=50)
    U = -0.5 * X + rng.normal(size=50)
    model = LinearGaussianPolicy(Polynomial(3), learn_variance=True)
    unit = weighted_mle(model, X, U, np.ones(50))
    np.testing.assert_allclose(weighted_mle(model, X, U, np.full(50, 1e306)).params, unit.params,
                               rtol=1e-12)
    with pytest.raises(NonFiniteError, match="sum of the weights exceeds the float range.*ratios"):
        weighted_mle(model, X, U, np.full(50, 1e308))


@pytest.mark.parametrize("where", ["X", "U", "weights"])
def test_complex_input_is_a_typed_error_not_its_real_part(where):
    args = {"X": np.linspace(-1, 1, 10), "U": np.linspace(1, -1, 10), "weights": np.ones(10)}
    args[where] = args[where] + 1e-3j
    with pytest.raises(ParameterTypeError, match=f"{where} must be real; got complex"):
        weighted_mle(LinearGaussianPolicy(Polynomial(1)), args["X"], args["U"], args["weights"])


@SETTINGS
@given(llf=wild, m=st.integers(1, 10), n=st.integers(-2, 1000), ws=wild,
       weights=st.sampled_from(["raw", "normalized", "other"]), name=st.sampled_from(["ic", "wll", "aic", "bic"]))
def test_criteria_finite_or_typed(llf, m, n, ws, weights, name):
    try:
        with np.errstate(all="ignore"):
            v = criterion_from_llf(name, llf, m, n, ws, weights)
    except WlpsError:
        return
    assert np.isfinite(v) or abs(llf) > 1e300


@pytest.mark.parametrize("value, message", [
    ([1.0, 2j], "X must be real; got complex"),  # a Python complex among floats (object array)
    (["1.0", "2.0"], "X must be an array of numbers; got dtype <U3"),
])
def test_as_real_refuses_what_a_float_cast_would_drop_or_misread(value, message):
    from wlps._validation import as_real

    with pytest.raises(ParameterTypeError, match=message):
        as_real("X", value)
    from fractions import Fraction

    np.testing.assert_array_equal(as_real("X", [Fraction(1, 2), 2]), [0.5, 2.0])
