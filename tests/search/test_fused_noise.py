"""The kernel draws each trial's noise itself: the same numbers as numpy, bit for bit."""

import numpy as np
import pytest

from wlps.search import _fused
from wlps.search.batched import trial_noise, trial_rng


@pytest.mark.parametrize("seed, index, n_iter, n", [(0, 0, 200, 200), (0, 999, 3, 7), (12345, 17, 5, 1)])
def test_draw_normals_equals_trial_noise(seed, index, n_iter, n):
    ref = trial_noise(seed, index, n_iter, n)
    got = np.empty_like(ref)
    _fused.draw_normals(trial_rng(seed, index), got.reshape(-1))
    np.testing.assert_array_equal(got, ref)


def test_draw_normals_equals_numpy_through_the_tails_and_advances_the_generator():
    # 2e6 draws reach |z| > 4.5, deep in the ziggurat's tail and wedge branches (exp, log1p)
    a, b = trial_rng(7, 3), trial_rng(7, 3)
    ref = a.standard_normal(2_000_000)
    got = np.empty_like(ref)
    _fused.draw_normals(b, got)
    np.testing.assert_array_equal(got, ref)
    assert np.abs(ref).max() > 4.5
    np.testing.assert_array_equal(a.standard_normal(5), b.standard_normal(5))
