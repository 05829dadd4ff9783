"""Fuzzing: every call returns finite results or raises a typed wlps error, never a NaN or a
traceback from deep inside numpy."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from wlps import LinearGaussianPolicy, Polynomial, WlpsError, discounted_returns, weighted_mle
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
@given(n=st.integers(0, 25), order=st.integers(0, 3), learn=st.booleans(), data=st.data())
def test_weighted_mle_finite_or_typed(n, order, learn, data):
    X = data.draw(arrays(np.float64, n, elements=wild))
    U = data.draw(arrays(np.float64, n, elements=wild))
    w = data.draw(arrays(np.float64, n, elements=wild))
    neg = data.draw(st.sampled_from(["raise", "allow"]))
    model = LinearGaussianPolicy(Polynomial(order), learn_variance=learn)
    try:
        with np.errstate(all="ignore"):
            fit = weighted_mle(model, X, U, w, negative_weights=neg)
    except WlpsError:
        return
    assert np.all(np.isfinite(fit.params))
    assert np.isfinite(fit.llf) and np.isfinite(fit.n_eff) and np.isfinite(fit.cond)
    for crit in (ic, wll):
        try:
            assert np.isfinite(crit(fit))
        except WlpsError:
            pass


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
