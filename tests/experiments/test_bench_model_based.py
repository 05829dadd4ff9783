"""wlps bench model-based: its metrics, its misspecified truth and its simulated best gain."""

import json

import numpy as np
import pytest

from wlps.envs import lqg_truth
from wlps.envs.lqg import LQGTask
from wlps.experiments.bench_model_based import (
    CubicLQGTask,
    best_linear_gain,
    run_model_based_bench,
    samples_to_within,
    write_model_based_outputs,
)


def test_samples_to_within_counts_from_where_it_stays():
    ex = np.array([[0.5, 0.5, 0.5], [0.005, 0.5, 0.002], [0.02, 0.004, 0.001], [0.009, 0.003, 0.5]])
    np.testing.assert_array_equal(samples_to_within(ex, 200), [600, 400, np.inf])


def test_cubic_task_adds_the_cubic_and_resets_outside_the_bound():
    t = CubicLQGTask(cubic=0.1, reset_bound=5.0)
    x, u, z = np.array([1.0, 2.0, 4.0]), np.array([0.5, -1.0, 0.0]), np.array([0.2, -0.4, 0.3])
    xn, reset = t.transition(x, u, z)
    np.testing.assert_allclose(xn[:2], x[:2] + u[:2] + 0.1 * x[:2] ** 3 + 0.5 * z[:2])
    assert reset.tolist() == [False, False, True] and xn[2] == z[2]     # 4 + 6.4 + 0.15 > 5


def test_best_linear_gain_finds_the_average_reward_optimum_of_the_lqg():
    gains = np.linspace(-0.9, -0.35, 23)
    best = best_linear_gain(LQGTask(reward_offset=0.0), gains=gains, chains=20, steps=6000, burn_in=200,
                            window=0.15, seed=3)
    # the estimator's own target: the vertex of the quadratic fitted to the exact curve
    exact = np.array([lqg_truth.stationary_reward(0.0, g, 0.0) for g in gains])
    near = np.abs(gains - gains[np.argmax(exact)]) <= 0.15
    c2, c1, _ = np.polyfit(gains[near], exact[near], 2)
    assert abs(-c1 / (2 * c2) - (-0.618034)) < 0.01
    assert abs(best["theta1"] - (-c1 / (2 * c2))) < 4 * best["se"], best


def test_a_tiny_bench_writes_its_three_files(tmp_path):
    data = run_model_based_bench(seeds=2, n_iter=3, n_samples=50, chunk=1,
                                 best_kwargs={"gains": np.linspace(-1.2, -0.6, 7), "chains": 3, "steps": 300,
                                              "burn_in": 50, "window": 0.25},
                                 variance_kwargs={"replicates": 5, "n": 50})
    paths = write_model_based_outputs(data, tmp_path)
    saved = json.loads(paths["json"].read_text())
    for est in ("model_free", "model_based", "hybrid"):
        assert "samples_to_1pct_median" in saved["well_specified"][est]
        assert np.isfinite(saved["misspecified"][est]["final_abs_gain_error_median"])
    assert paths["png"].stat().st_size > 0 and "## Verdicts" in paths["md"].read_text()
    with pytest.raises(ValueError, match="seeds"):
        run_model_based_bench(seeds=0)


@pytest.mark.parametrize("argv,needle", [(["--seeds", "0"], "seeds must be an integer >= 1"),
                                         (["--trials", "3"], "does not take --trials")])
def test_cli_refuses_bad_input_in_one_line_before_any_work(argv, needle, tmp_path, capsys):
    from wlps.cli import main

    out = tmp_path / "out"
    assert main(["bench", "model-based", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and err[0].startswith("wlps bench: error:")
    assert not out.exists()
