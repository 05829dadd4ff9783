"""The learning benchmark: a tiny run writes its three files with the documented keys."""

from __future__ import annotations

import numpy as np
import pytest

from wlps.experiments import bench_learning as bl
from wlps.store import read_json

KEYS = {"frac_within_1pct", "abs_gain_error_median", "median_excess_cost", "theta1_median", "steps_per_s"}


@pytest.fixture(scope="module")
def tiny():
    return bl.run_learning_bench(seeds=3, n_iter=4)


def test_tiny_run_has_every_method_and_key(tiny):
    assert "wlps" in tiny["methods"] and "wlps-paper" in tiny["methods"]
    assert set(tiny["methods"]) == set(bl.default_methods())
    for name, s in tiny["methods"].items():
        assert KEYS <= set(s), name
        assert 0.0 <= s["frac_within_1pct"] <= 1.0
        assert s["steps_per_s"] > 0
        c = tiny["curves"][name]
        assert c["samples"] == [200 * t for t in range(5)]
        assert len(c["excess_rel_median"]) == 5
    assert tiny["optimum"]["theta1"] == pytest.approx(-0.6152512, abs=1e-6)
    # the start (0, -0.5) is ~3 % above the optimal mean-policy cost for every method
    for c in tiny["curves"].values():
        assert c["excess_rel_median"][0] == pytest.approx(tiny["curves"]["wlps"]["excess_rel_median"][0])
        assert c["excess_rel_median"][0] == pytest.approx(0.030, abs=0.002)


def test_writes_json_markdown_and_png(tiny, tmp_path):
    paths = bl.write_learning_outputs(tiny, tmp_path)
    data = read_json(tmp_path / "learning.json")
    assert set(data["methods"]) == set(tiny["methods"])
    assert KEYS <= set(data["methods"]["wlps"]) and "curves" in data
    md = (tmp_path / "learning.md").read_text()
    assert "| method |" in md and all(f"| {m} |" in md for m in tiny["methods"])
    png = (tmp_path / "learning.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000
    assert set(paths) == {"json", "md", "png"}


def test_main_writes_the_three_files_and_a_manifest(tmp_path, monkeypatch):
    real = bl.run_learning_bench
    monkeypatch.setattr(bl, "run_learning_bench",
                        lambda seeds, progress=None: real(seeds=seeds, n_iter=2, methods=["wlps", "pgpe"],
                                                          progress=progress))
    calls = []
    data = bl.main_bench_learning(tmp_path, seeds=2, progress=calls.append)
    assert calls == [2, 2]
    assert {"learning.json", "learning.md", "learning.png"} <= {p.name for p in tmp_path.iterdir()}
    assert read_json(tmp_path / "learning.json")["manifest"]["command"] == "bench learning"
    assert set(data["methods"]) == {"wlps", "pgpe"}


def test_unknown_method_is_rejected_with_the_choices():
    with pytest.raises(ValueError, match="methods must be among .*wlps"):
        bl.run_learning_bench(seeds=1, n_iter=1, methods=["wlsp"])


def test_tuning_rule_prefers_share_then_gain_error():
    rows = [{"frac_within_1pct": 0.9, "abs_gain_error_median": 0.001},
            {"frac_within_1pct": 1.0, "abs_gain_error_median": 0.02},
            {"frac_within_1pct": 1.0, "abs_gain_error_median": 0.01}]
    assert bl.best_setting(rows) is rows[2]


def test_tuning_and_benchmark_trials_are_disjoint(monkeypatch):
    assert min(bl.TUNING_TRIALS) >= 100
    # and run_tuning really scores on them, never on the benchmark's trials 0..99
    seen = []
    real = bl.run_learning_bench

    def spy(seeds, methods=None, seed=0, first_trial=0, hyper=None, **kw):
        seen.append(range(first_trial, first_trial + seeds))
        return real(seeds=1, n_iter=1, methods=methods, seed=seed, first_trial=first_trial, hyper=hyper)

    monkeypatch.setattr(bl, "run_learning_bench", spy)
    out = bl.run_tuning({"gpomdp": [{"learning_rate": 0.005}], "wlps": [{"kappa": 7.0}]})
    assert set(out) == {"gpomdp", "wlps"} and len(seen) == 2
    assert all(r == bl.TUNING_TRIALS and not set(r) & set(range(100)) for r in seen)


def test_diverging_trials_are_frozen_and_flagged():
    """A literal WLPS chain pushed to an unstable gain stops instead of passing NaN on."""
    spec = bl.default_methods()["wlps-paper"]
    start = np.array([[0.0, -0.5], [0.0, -2.5]])  # the second closed loop is unstable
    out = bl.run_batched(spec.make(start, None, 3), bl.LQGTask(), [0, 1], n_iter=3)
    assert list(out["stopped"]) == [False, True]
    assert np.all(np.isfinite(out["path"]))


def test_a_method_whose_package_is_missing_is_named(monkeypatch):
    import dataclasses

    from wlps.experiments import bench_learning as bl
    from wlps.search.baselines import registry

    assert bl.missing_dependency("wlps") is None
    fake = dataclasses.replace(registry.METHODS["cmaes"], requires="no_such_package_xyz")
    monkeypatch.setitem(registry.METHODS, "cmaes", fake)
    assert bl.missing_dependency("cmaes") == "no_such_package_xyz"
    assert "cmaes" not in bl.default_methods()
