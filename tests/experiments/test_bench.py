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


def test_import_breakdown_attributes_self_time_to_package_groups():
    from wlps.experiments.bench import import_breakdown

    stderr = "\n".join([
        "import time: self [us] | cumulative | imported package",
        "import time:      1000 |       1000 |     numpy._core",
        "import time:      2000 |       3000 |   numpy",
        "import time:       500 |        500 |       llvmlite.binding",
        "import time:      1500 |       2000 |   numba",
        "import time:       250 |        250 | PIL.Image",
        "import time:       100 |        100 | json",
        "some other line",
    ])
    got = import_breakdown(stderr)
    assert got["numpy"] == pytest.approx(0.003)
    assert got["numba"] == pytest.approx(0.002)
    assert got["matplotlib"] == pytest.approx(0.00025)
    assert got["other"] == pytest.approx(0.0001)
    assert got["scipy"] == 0.0
