"""Tests of the discounted future rewards Q_i^beta (paper eq. 7).

The reference is the definition itself, written as an O(n^2) double sum
``Q_i = sum_{j >= i} beta^(j-i) r_j`` that stops at the first episode boundary at or after i
(inclusive) and adds ``beta^(s-i+1) V_s`` when that boundary s is a truncation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wlps._validation import NonFiniteError, ParameterError, ParameterTypeError, ShapeError
from wlps.returns import discounted_returns

BETAS = [0.0, 0.5, 0.9, 0.99]


def naive_q(r, beta, terminated=None, truncated=None, bootstrap=None):
    """Q_i from the definition, one sequence at a time (O(n^2)).

    Without masks the sequence is one episode truncated at its last step (the record ends).
    """
    r = np.asarray(r, dtype=float)
    n = r.size
    term = np.zeros(n, bool) if terminated is None else np.asarray(terminated, bool)
    trunc = np.zeros(n, bool) if truncated is None else np.asarray(truncated, bool)
    trunc = trunc.copy()
    if not term[-1]:
        trunc[-1] = True  # the data end at n
    q = np.zeros(n)
    for i in range(n):
        total = 0.0
        for j in range(i, n):
            total += beta ** (j - i) * r[j]
            if term[j]:
                break
            if trunc[j]:
                if bootstrap is not None:
                    total += beta ** (j - i + 1) * bootstrap[j]
                break
        q[i] = total
    return q


def naive_q_batch(R, beta, **masks):
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, R.shape[-1])
    out = np.empty_like(flat)
    flat_masks = {k: (None if v is None else np.asarray(v).reshape(flat.shape)) for k, v in masks.items()}
    for b in range(flat.shape[0]):
        out[b] = naive_q(flat[b], beta, **{k: (None if v is None else v[b]) for k, v in flat_masks.items()})
    return out.reshape(R.shape)


# ----------------------------------------------------------------------------- definition
@pytest.mark.parametrize("beta", BETAS)
def test_matches_double_sum_1d(beta):
    r = np.random.default_rng(0).normal(1.0, 2.0, size=37)
    np.testing.assert_allclose(discounted_returns(r, beta), naive_q(r, beta), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("beta", BETAS)
def test_matches_double_sum_batched(beta):
    R = np.random.default_rng(1).normal(size=(4, 23))
    Q = discounted_returns(R, beta)
    assert Q.shape == R.shape
    np.testing.assert_allclose(Q, naive_q_batch(R, beta), rtol=1e-12, atol=1e-12)


def test_matches_double_sum_three_axes():
    R = np.random.default_rng(2).normal(size=(2, 3, 11))
    np.testing.assert_allclose(discounted_returns(R, 0.8), naive_q_batch(R, 0.8), rtol=1e-12, atol=1e-12)


def test_beta_zero_is_the_reward():
    r = np.random.default_rng(3).normal(size=10)
    np.testing.assert_array_equal(discounted_returns(r, 0.0), r)


def test_constant_reward_closed_form():
    # Q_i = c (1 - beta^(n-i)) / (1 - beta) for a constant reward c (geometric series).
    n, beta, c = 50, 0.9, 3.0
    i = np.arange(n)
    expected = c * (1 - beta ** (n - i)) / (1 - beta)
    np.testing.assert_allclose(discounted_returns(np.full(n, c), beta), expected, rtol=1e-12)


def test_single_step():
    np.testing.assert_array_equal(discounted_returns([2.5], 0.9), [2.5])


# ----------------------------------------------------------------------------- boundaries
def _masks(rng, shape, p=0.15):
    kind = rng.choice(3, size=shape, p=[1 - p, p / 2, p / 2])
    return kind == 1, kind == 2  # terminated, truncated (never both)


@pytest.mark.parametrize("beta", BETAS)
def test_boundaries_1d(beta):
    rng = np.random.default_rng(4)
    r = rng.normal(size=40)
    term, trunc = _masks(rng, r.shape)
    assert term.any() and trunc.any()
    Q = discounted_returns(r, beta, terminated=term, truncated=trunc)
    np.testing.assert_allclose(Q, naive_q(r, beta, term, trunc), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("beta", BETAS)
def test_boundaries_batched(beta):
    rng = np.random.default_rng(5)
    R = rng.normal(size=(5, 30))
    term, trunc = _masks(rng, R.shape)
    Q = discounted_returns(R, beta, terminated=term, truncated=trunc)
    np.testing.assert_allclose(Q, naive_q_batch(R, beta, terminated=term, truncated=trunc),
                               rtol=1e-12, atol=1e-12)


def test_boundary_step_is_inclusive_and_stops_the_sum():
    r = np.array([1.0, 2.0, 3.0, 4.0])
    term = np.array([False, True, False, False])
    beta = 0.5
    # episode 1 = steps 0..1, episode 2 = steps 2..3
    expected = [1 + 0.5 * 2, 2, 3 + 0.5 * 4, 4]
    np.testing.assert_allclose(discounted_returns(r, beta, terminated=term), expected, rtol=1e-15)
    np.testing.assert_allclose(discounted_returns(r, beta, truncated=term), expected, rtol=1e-15)


def test_only_one_mask_given():
    rng = np.random.default_rng(6)
    r = rng.normal(size=25)
    term, _ = _masks(rng, r.shape, p=0.3)
    np.testing.assert_allclose(discounted_returns(r, 0.9, terminated=term), naive_q(r, 0.9, term, None),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(discounted_returns(r, 0.9, truncated=term), naive_q(r, 0.9, None, term),
                               rtol=1e-12, atol=1e-12)


def test_integer_masks_are_accepted():
    r = np.arange(6.0)
    term = np.array([0, 0, 1, 0, 0, 0])
    np.testing.assert_allclose(discounted_returns(r, 0.7, terminated=term),
                               naive_q(r, 0.7, term.astype(bool)), rtol=1e-12)


# ----------------------------------------------------------------------------- bootstrap
@pytest.mark.parametrize("beta", [0.0, 0.6, 0.99])
def test_bootstrap_only_at_truncated_steps(beta):
    rng = np.random.default_rng(7)
    r = rng.normal(size=40)
    V = rng.normal(5.0, 1.0, size=40)
    term, trunc = _masks(rng, r.shape, p=0.3)
    term[-1], trunc[-1] = False, True
    Q = discounted_returns(r, beta, terminated=term, truncated=trunc, bootstrap=V)
    np.testing.assert_allclose(Q, naive_q(r, beta, term, trunc, V), rtol=1e-12, atol=1e-12)
    # V at terminated or interior steps never matters
    V2 = V.copy()
    V2[~trunc] += 1e3
    np.testing.assert_array_equal(Q, discounted_returns(r, beta, terminated=term, truncated=trunc, bootstrap=V2))


def test_bootstrap_not_added_at_terminated_last_step():
    r = np.array([1.0, 1.0, 1.0])
    term = np.array([False, False, True])
    Q = discounted_returns(r, 0.5, terminated=term, bootstrap=np.full(3, 100.0))
    np.testing.assert_allclose(Q, [1.75, 1.5, 1.0], rtol=1e-15)


@pytest.mark.parametrize("beta", [0.0, 0.5, 0.99])
def test_bootstrap_without_masks_at_the_end(beta):
    rng = np.random.default_rng(8)
    R = rng.normal(size=(3, 20))
    V = rng.normal(size=(3, 20))
    Q = discounted_returns(R, beta, bootstrap=V)
    n = R.shape[1]
    i = np.arange(n)
    expected = naive_q_batch(R, beta) + beta ** (n - i) * V[:, -1:]
    np.testing.assert_allclose(Q, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Q, naive_q_batch(R, beta, bootstrap=V), rtol=1e-12, atol=1e-12)


def test_exact_bootstrap_removes_truncation_bias():
    # For a constant reward c the true value is c/(1-beta); bootstrapping with it gives
    # Q_i = c/(1-beta) at every step, however the record was cut.
    beta, c = 0.9, 2.0
    r = np.full(12, c)
    trunc = np.zeros(12, bool)
    trunc[[3, 8]] = True
    Q = discounted_returns(r, beta, truncated=trunc, bootstrap=np.full(12, c / (1 - beta)))
    np.testing.assert_allclose(Q, c / (1 - beta), rtol=1e-13)


# ----------------------------------------------------------------------------- purity
def test_inputs_not_modified():
    rng = np.random.default_rng(9)
    r = rng.normal(size=(2, 15))
    term, trunc = _masks(rng, r.shape, p=0.3)
    V = rng.normal(size=r.shape)
    copies = [a.copy() for a in (r, term, trunc, V)]
    for a in (r, term, trunc, V):
        a.setflags(write=False)  # any in-place write raises
    Q1 = discounted_returns(r, 0.9, terminated=term, truncated=trunc, bootstrap=V)
    Q2 = discounted_returns(r, 0.9, bootstrap=V)
    for a, c in zip((r, term, trunc, V), copies):
        np.testing.assert_array_equal(a, c)
    assert not np.shares_memory(Q1, r) and not np.shares_memory(Q2, r)
    Q1[...] = 0.0  # the result is a fresh, writable array
    np.testing.assert_array_equal(r, copies[0])


# ----------------------------------------------------------------------------- properties
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), beta=st.floats(0.0, 0.999),
       a=st.floats(-10, 10), b=st.floats(-10, 10))
def test_linear_in_rewards(seed, n, beta, a, b):
    rng = np.random.default_rng(seed)
    r1, r2 = rng.normal(size=(2, n))
    term, trunc = _masks(rng, (n,), p=0.3)
    f = lambda r: discounted_returns(r, beta, terminated=term, truncated=trunc)  # noqa: E731
    scale = 1 + abs(a) + abs(b)
    np.testing.assert_allclose(f(a * r1 + b * r2), a * f(r1) + b * f(r2), rtol=1e-10,
                               atol=1e-10 * scale * n)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 40), beta=st.floats(0.0, 0.999))
def test_backward_recursion(seed, n, beta):
    # Q_i = r_i + beta Q_{i+1} inside an episode, Q_i = r_i at a terminated step.
    rng = np.random.default_rng(seed)
    r = rng.normal(size=n)
    term, _ = _masks(rng, (n,), p=0.3)
    Q = discounted_returns(r, beta, terminated=term)
    nxt = np.append(Q[1:], 0.0)
    expected = r + beta * np.where(term, 0.0, nxt)
    np.testing.assert_allclose(Q, expected, rtol=1e-10, atol=1e-10 * (1 + np.abs(Q).max()))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n1=st.integers(1, 20), n2=st.integers(1, 20),
       beta=st.floats(0.0, 0.999), boundary=st.sampled_from(["terminated", "truncated"]))
def test_episodes_are_independent(seed, n1, n2, beta, boundary):
    # Concatenating two episodes with a boundary gives each episode's own Q.
    rng = np.random.default_rng(seed)
    r1, r2 = rng.normal(size=n1), rng.normal(size=n2)
    mask = np.zeros(n1 + n2, bool)
    mask[n1 - 1] = True
    Q = discounted_returns(np.concatenate([r1, r2]), beta, **{boundary: mask})
    np.testing.assert_allclose(Q, np.concatenate([discounted_returns(r1, beta), discounted_returns(r2, beta)]),
                               rtol=1e-12, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), B=st.integers(1, 5), n=st.integers(1, 15))
def test_rows_of_a_batch_are_independent(seed, B, n):
    rng = np.random.default_rng(seed)
    R = rng.normal(size=(B, n))
    term, trunc = _masks(rng, R.shape, p=0.3)
    Q = discounted_returns(R, 0.95, terminated=term, truncated=trunc)
    for b in range(B):
        np.testing.assert_allclose(Q[b], discounted_returns(R[b], 0.95, terminated=term[b], truncated=trunc[b]),
                                   rtol=1e-13, atol=1e-13)


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize("beta", [1.0, -0.1, math.nan, 1.5, math.inf])
def test_bad_beta(beta):
    with pytest.raises(ParameterError) as e:
        discounted_returns(np.ones(3), beta)
    assert "beta" in str(e.value) and "\n" not in str(e.value)


def test_beta_of_wrong_type():
    with pytest.raises(ParameterTypeError):
        discounted_returns(np.ones(3), "0.9")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_rewards(bad):
    r = np.ones(10)
    r[4] = bad
    with pytest.raises(NonFiniteError) as e:
        discounted_returns(r, 0.9)
    msg = str(e.value)
    assert "rewards" in msg and "index 4" in msg and "\n" not in msg


def test_non_finite_bootstrap():
    V = np.ones(5)
    V[2] = np.nan
    with pytest.raises(NonFiniteError):
        discounted_returns(np.ones(5), 0.9, bootstrap=V)


@pytest.mark.parametrize("name", ["terminated", "truncated", "bootstrap"])
def test_mask_shape_mismatch(name):
    value = np.zeros(4, bool) if name != "bootstrap" else np.zeros(4)
    with pytest.raises(ShapeError) as e:
        discounted_returns(np.ones(5), 0.9, **{name: value})
    assert name in str(e.value) and "\n" not in str(e.value)


def test_batched_mask_shape_mismatch():
    with pytest.raises(ShapeError):
        discounted_returns(np.ones((2, 5)), 0.9, terminated=np.zeros(5, bool))


def test_terminated_and_truncated_at_the_same_step():
    term = np.zeros((2, 5), bool)
    trunc = np.zeros((2, 5), bool)
    term[1, 3] = trunc[1, 3] = True
    with pytest.raises(ShapeError) as e:
        discounted_returns(np.ones((2, 5)), 0.9, terminated=term, truncated=trunc)
    msg = str(e.value)
    assert "(1, 3)" in msg and "\n" not in msg


def test_scalar_rewards():
    with pytest.raises(ShapeError):
        discounted_returns(1.0, 0.9)


def test_non_boolean_mask_values():
    with pytest.raises(ShapeError):
        discounted_returns(np.ones(3), 0.9, terminated=np.array([0, 2, 0]))


def _plain_recursion(r, term, trunc, boot, beta):
    """Q_t = r_t + beta (cont_t Q_{t+1} + trunc_t V_t), one Python step at a time, per row."""
    want = np.empty_like(r)
    B, n = r.shape
    for b in range(B):
        nxt = 0.0
        for t in range(n - 1, -1, -1):
            last = t == n - 1
            tail = 0.0 if (term[b, t] or trunc[b, t] or last) else nxt
            if (trunc[b, t] or last) and not term[b, t]:
                tail = tail + boot[b, t]
            nxt = r[b, t] + beta * tail
            want[b, t] = nxt
    return want


@pytest.mark.parametrize("B, n", [(3, 500), (40, 60)])  # the segment filter; the loop over steps
def test_boundaries_equal_the_plain_backward_recursion_bit_for_bit(B, n):
    """Either path computes Q_t = r_t + beta (cont_t Q_{t+1} + trunc_t V_t) with the recursion's
    own operations: equal to the last bit to a plain loop over t, on (B, n) rewards with random
    boundaries and a bootstrap, and row by row in 1-D."""
    rng = np.random.default_rng(4)
    r = rng.standard_normal((B, n))
    term = rng.random((B, n)) < 0.02
    trunc = (rng.random((B, n)) < 0.03) & ~term
    boot = rng.standard_normal((B, n))
    beta = 0.97
    want = _plain_recursion(r, term, trunc, boot, beta)
    got = discounted_returns(r, beta, terminated=term, truncated=trunc, bootstrap=boot)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(discounted_returns(r[1], beta, terminated=term[1], truncated=trunc[1],
                                                     bootstrap=boot[1]), want[1])


@pytest.mark.parametrize("long", [40, 900])
def test_segment_filter_pads_or_splits_by_length_bit_for_bit(long):
    """The segments are filtered as rows of one padded array (a 40-row segment before 20-row
    ones pads to 49 x 40 <= 4n entries) or by length classes (a 900-row one before five would
    pad to 6 x 900 > 4n): both equal the plain recursion to the last bit, with terminated and
    truncated ends."""
    rng = np.random.default_rng(5)
    n = 1000
    r = rng.standard_normal((1, n)) * 10.0 ** rng.uniform(-3, 3, (1, n))
    ends = np.zeros(n, dtype=bool)
    ends[long - 1::20] = True  # one long segment, then 20-row ones
    assert (ends.sum() * long <= 4 * n) == (long == 40)
    term = (ends & (rng.random(n) < 0.5))[None]
    trunc = ends[None] & ~term
    boot = rng.standard_normal((1, n))
    want = _plain_recursion(r, term, trunc, boot, 0.99)
    np.testing.assert_array_equal(discounted_returns(r, 0.99, terminated=term, truncated=trunc, bootstrap=boot), want)
    np.testing.assert_array_equal(discounted_returns(r, 0.99, terminated=term, truncated=trunc),
                                  _plain_recursion(r, term, trunc, np.zeros_like(boot), 0.99))


@pytest.mark.parametrize("arg", ["rewards", "bootstrap"])
def test_complex_input_is_refused_not_cut_to_its_real_part(arg):
    r = np.ones(4)
    kwargs = {"bootstrap": np.zeros(4)}
    if arg == "rewards":
        r = r + 1e-3j
    else:
        kwargs["bootstrap"] = kwargs["bootstrap"] + 1j
    with pytest.raises(ParameterTypeError, match=f"{arg} must be real"):
        discounted_returns(r, 0.9, truncated=np.array([0, 0, 0, 1], bool), **kwargs)
