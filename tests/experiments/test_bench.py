"""The benchmark's numpy baseline does the same work as the fused kernel (same numbers)."""

import numpy as np
import pytest

from wlps.experiments.bench import numpy_chains_batch
from wlps.experiments.figure1 import Figure1Config, _chains
from wlps.search.batched import run_lqg_chains


@pytest.mark.parametrize("reading", ["a", "b"])
def test_numpy_baseline_equals_fused_kernel(reading):
    # few iterations: over many, a rounding difference can flip a reset at the bound and the
    # two implementations then follow different (equally valid) paths
    cfg = Figure1Config(trials=8, iterations=3, samples=120, reading=reading)
    for ch in _chains(cfg):
        ref = run_lqg_chains(cfg.task, [ch], trials=cfg.trials, n_iter=cfg.iterations,
                             n_samples=cfg.samples, seed=cfg.seed)
        ok = ref.status[:, 0] == 0
        got = numpy_chains_batch(cfg.task, cfg.start, ch.orders, ch.criterion, range(cfg.trials),
                                 cfg.iterations, cfg.samples, cfg.beta, cfg.seed)
        # normal equations of order 5 on |x| <= 5: agreement limited by cond(Gram) ~ 1e8
        np.testing.assert_allclose(got[ok], ref.theta[ok, 0, -1, : got.shape[1]], rtol=1e-5, atol=1e-6)
