"""Tests of ``wlps verify``: each check's figures against the paper's theory, at a fast seeded size.

The quick configuration runs once per module, through the command line (``wlps verify
--quick``), which also writes the files; the figures are read back from ``verify.json``. Each test asserts the figures of one check against independently derived values and
tolerances from standard errors: -1/2 rates, binomial tolerances, g* = (0, -4/99) at the
behaviour policy (0, -0.5), ln E[Q] = ln(eta / (1 - beta)) for the Laplace offsets, the
Riccati and golden-ratio gains for the monotonicity band. Passing flags alone are not enough.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import subprocess
import sys
from dataclasses import FrozenInstanceError, replace
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate

from wlps import cli
from wlps._validation import ParameterError, ParameterTypeError
from wlps.experiments import verify as V
from wlps.experiments.verify import lemma2_rate as L2
from wlps.experiments.verify import lemma3_coverage as L3
from wlps.experiments.verify import monotone_improvement as MI
from wlps.experiments.verify import theorem1_emps as T1
from wlps.experiments.verify import theorem2_laplace as T2
from wlps.store import read_json, to_jsonable

BETA, C = 0.99, 10.0
ETA = 8.25  # eta(0, -0.5) = c - 0.5 - 0.75 * (1 + 0.25) / (1 - 0.25)
G_STAR = np.array([0.0, 0.5 * (-2.0 / 3.0) / ETA])  # sigma^2 E[phi phi^T]^-1 grad eta / eta = (0, -4/99)
K_BETA = 0.6152512  # discounted Riccati gain at beta = 0.99 (lqg-facts)
K_AVG = (math.sqrt(5.0) - 1.0) / 2.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = cli.main(["verify", "--quick", "--seed", "0", "--out", str(out)])
    return out, code, read_json(out / "verify.json"), printed.getvalue()


@pytest.fixture(scope="module")
def checks(run):
    return run[2]["checks"]


# ------------------------------------------------------------------------- the files
def test_outputs_are_written_and_readable(run):
    out, code, saved, _ = run
    assert set(saved) == {"config", "checks", "passed", "verdicts", "verdict_counts", "timings"}
    assert set(saved["checks"]) == set(V.CHECKS)
    assert all(isinstance(c["passed"], bool) for c in saved["checks"].values())
    assert saved["passed"] == all(c["passed"] for c in saved["checks"].values())
    assert code == (0 if saved["passed"] else 1)
    assert V.VerifyConfig.from_dict(saved["config"]) == V.VerifyConfig.quick(seed=0)
    md = (out / "verify.md").read_text()
    assert "| check | library correct | criterion | figures | time (s) |" in md
    assert "| claim | where | statement | verdict | figure | value | target | condition |" in md
    for name in V.CHECKS:
        assert f"| {name} |" in md
    for claim, verdict in saved["verdicts"].items():
        assert f"| {claim} |" in md and f"**{verdict}**" in md
    # every table row has the header's number of cells: no literal | in a cell
    for line in md.splitlines():
        if line.startswith("| claim |"):
            width = line.count(" | ")
        if line.startswith("| lemma2_consistency |"):
            assert line.replace("\\|", "").count(" | ") == width
    for png in ("verify_rate.png", "verify_coverage.png", "verify_emps.png", "verify_laplace.png",
                "verify_monotone.png"):
        assert (out / png).stat().st_size > 5000
    man = read_json(out / "manifest.json")
    assert man["command"] == "verify" and man["seed"] == 0 and man["quick"] is True


def test_all_checks_pass_at_the_quick_defaults(checks):
    """``passed`` is the library's part: it computes what each check tests correctly."""
    assert {k: v["passed"] for k, v in checks.items()} == {k: True for k in V.CHECKS}


#: The verdicts on the paper's claims at the quick defaults. The full defaults agree except lemma3_normality,
#: "holds in part" there: they add the paper's n = 200, where the sandwich intervals undercover.
VERDICTS = {"lemma2_consistency": "holds", "lemma3_rate": "holds", "lemma3_normality": "holds",
            "lemma3_lag_terms": "holds", "theorem1_emps_limit": "holds in part", "theorem2_laplace": "holds in part",
            "theorem2_ic_learned_variance": "holds in part", "monotone_expected": "holds in part", "monotone_sampled": "refuted"}


def test_verdicts_on_the_papers_claims(run, checks):
    _, _, saved, printed = run
    assert saved["verdicts"] == VERDICTS
    assert saved["verdict_counts"] == {"holds": 4, "holds in part": 4, "refuted": 1}
    docs = (Path(__file__).resolve().parents[2] / "docs" / "inference.md").read_text()
    table = docs.split("### The verdicts", 1)[1].split("### Does the library", 1)[0]
    for name, chk in checks.items():
        assert chk["claims"], name
        for c in chk["claims"]:
            assert c["verdict"] in ("holds", "holds in part", "refuted")
            assert c["statement"] and c["section"] and c["figure"] and c["target"] and c["condition"]
            assert math.isfinite(c["value"])
            # printed: one verdict per claim, with its figure and condition
            assert f"{c['verdict'].upper():<14s} {c['claim']}" in printed
            assert c["condition"] in printed
    assert "library correct in 5/5 checks; paper's claims (9): holds 4, holds in part 4, refuted 1" in printed
    # docs/inference.md carries the verdict table of a full run: one row per claim, its verdict
    # (the full defaults add n = 200 to lemma3_normality, which makes it "holds in part")
    full = {**VERDICTS, "lemma3_normality": "holds in part"}
    for claim, verdict in full.items():
        row = [ln for ln in table.splitlines() if ln.startswith(f"| `{claim}` |")]
        assert len(row) == 1 and f"**{verdict}**" in row[0], claim


def test_no_claim_holds_that_its_own_figure_refutes(checks):
    """The sampled reading of monotone improvement: 35-45 % of steps lower eta, so it is refuted;
    the expected-update reading holds only outside the band between the two optima."""
    mono = {c["claim"]: c for c in checks["monotone_improvement"]["claims"]}
    s = mono["monotone_sampled"]
    assert s["verdict"] == "refuted"
    assert 0.5 < s["value"] < 1 - 10 * s["se"]
    assert 1 - s["value"] == pytest.approx(
        1 - min(r["share_improving"] for r in checks["monotone_improvement"]["by_n"]))
    e = mono["monotone_expected"]
    assert e["verdict"] == "holds in part" and e["value"] < 1 and "-K_avg, -K_beta" in e["condition"]
    for chk in checks.values():  # a claim that holds has its figure on target within the stated SEs
        for c in chk["claims"]:
            if c["claim"] == "lemma3_rate" and c["verdict"] == "holds":
                assert abs(c["value"] + 0.5) <= 3 * c["se"]
            if c["claim"] == "lemma2_consistency" and c["verdict"] == "holds":
                far = checks["lemma2_rate"]["far"]
                assert far["on_theta_bar"] and far["off_theta_prime"]


def test_verdicts_follow_the_figures(tiny):
    """The verdict rules, fed other figures: each verdict labelled "holds" can fail."""
    _, result, _ = tiny
    setting = result.config.setting
    mono = result.checks["monotone_improvement"]
    band = mono.band_theta1
    all_up = tuple(replace(r, share_improving=1.0, share_improving_se=0.0) for r in mono.by_n)
    assert MI._claims(setting, all_up, mono.population_to_fixed_point, band)[1].verdict == "holds"
    half = tuple(replace(r, share_improving=0.6, share_improving_se=0.01) for r in mono.by_n)
    assert MI._claims(setting, half, mono.population_to_fixed_point, band)[1].verdict == "refuted"
    outside = replace(mono.population_to_fixed_point, non_improving_steps=3, non_improving_all_inside_band=False)
    assert MI._claims(setting, mono.by_n, outside, band)[0].verdict == "refuted"
    none = replace(mono.population_to_fixed_point, non_improving_steps=0)
    pop_up = tuple(replace(r, population_share_improving=1.0) for r in mono.by_n)
    assert MI._claims(setting, pop_up, none, band)[0].verdict == "holds"
    with pytest.raises(ParameterError, match="verdict must be one of"):
        replace(mono.claims[0], verdict="passes")
    # lemma3_lag_terms: holds only if the sandwich covers in the lag task and HC0 does not
    l3, cfg3 = result.checks["lemma3_coverage"], result.config.lemma3_coverage
    good = replace(l3.lag.by_cov_type["sandwich"], coverage=(0.95,), coverage_ok=True, sd_ratio=(1.0,),
                   sd_ratio_se=(0.01,))
    bad = replace(good, coverage=(0.90,), coverage_ok=False, sd_ratio=(0.90,))

    def lag_with(sw, hc0):
        return replace(l3.lag, by_cov_type={"sandwich": sw, "hc0": hc0, "fisher": good})

    assert L3._lag_claim(setting, cfg3, lag_with(good, bad)).verdict == "holds"
    assert L3._lag_claim(setting, cfg3, lag_with(good, good)).verdict == "holds in part"
    assert L3._lag_claim(setting, cfg3, lag_with(bad, bad)).verdict == "refuted"
    assert L3._lag_claim(setting, cfg3, lag_with(replace(good, sd_ratio=(0.95,)), bad)).verdict == "refuted"


def _fit_inverse(y, se, x):
    """Weighted least squares of ``y = b / x`` (weights 1 / se^2): ``b`` and the residuals in SEs."""
    w = 1.0 / np.asarray(se) ** 2
    b = float(np.sum(w * y / x) / np.sum(w / x**2))
    return b, (y - b / x) / se


def _mean_q(ns):
    """E_n[Q], the mean of Q^beta over n steps from the behaviour policy (closed form)."""
    from wlps.envs import lqg_truth

    return np.array([lqg_truth.expected_moments((0.0, -0.5), BETA, C, horizon=int(n),
                                                sigma_u2=lqg_truth.SIGMA_U2).q_phi_phi[0, 0] for n in ns])


# ----------------------------------------------------------------------- lemma2_rate
def test_lemma2_rmse_decays_at_rate_one_half(checks):
    c = checks["lemma2_rate"]
    rows = c["by_n"]
    assert -0.6 <= c["slope"] <= -0.4
    # asymptotically exactly -1/2: over n >= 1000 the slope is within 3 SEs of it
    assert abs(c["slope_n_ge_1000"] + 0.5) <= 3 * c["slope_n_ge_1000_se"]
    assert np.all(np.diff([r["rmse"] for r in rows]) < 0)
    # consistency: the bias is b / n (fitted; the rest within 3 SEs), not O(1)
    ns = np.array([r["n"] for r in rows], dtype=float)
    for j in range(2):
        b, z = _fit_inverse(np.array([r["bias"][j] for r in rows]), np.array([r["bias_se"][j] for r in rows]), ns)
        assert np.all(np.abs(z) <= 3) and abs(b) <= 3.0, (j, b, z)


def test_lemma2_tells_theta_bar_from_theta_prime(checks):
    """Far from the fixed point theta_bar - theta' is many SEs: WLPS lands on theta_bar, the
    unweighted MLE (the control) on theta', and the check tells them apart."""
    far = checks["lemma2_rate"]["far"]
    assert (far["beta"], tuple(far["behaviour"])) == (0.9, (0.0, -1.5))
    step, se = np.asarray(far["step"]), np.asarray(far["bias_se"])
    assert step[1] > 30 * se[1]  # theta_bar_1 - theta'_1 = 0.063
    assert np.all(np.abs(far["bias_vs_theta_bar"]) <= 3 * se)
    assert far["on_theta_bar"] and far["off_theta_prime"]
    assert not far["unit_weights_on_theta_bar"]
    assert np.all(np.abs(far["unit_weights_bias_vs_theta_prime"]) <= 3 * se)


# ------------------------------------------------------------------- lemma3_coverage
def test_lemma3_sandwich_coverage_and_sd(checks):
    c = checks["lemma3_coverage"]
    R = c["replications"]
    assert c["coverage_tolerance"] == pytest.approx(2.576 * math.sqrt(0.95 * 0.05 / R))
    assert np.all(np.abs(np.asarray(c["coverage"]) - 0.95) <= c["coverage_tolerance"])
    ratio, se = np.asarray(c["sd_ratio"]), np.asarray(c["sd_ratio_se"])
    assert np.all(np.abs(ratio - 1.0) <= 3 * se), (ratio, se)
    main = c["by_n"][0]
    assert main["maxlags"] == math.floor(4 * (1000 / 100) ** (2 / 9)) == 6
    assert main["by_cov_type"]["hc0"]["sd_ratio"] != main["by_cov_type"]["sandwich"]["sd_ratio"]
    # the Monte Carlo sd of theta_1 at n = 1000 is about 0.0226 (lqg-facts: 0.0564 at n = 200, ~ 1/sqrt(n))
    assert main["mc_sd"][1] == pytest.approx(0.0564 * math.sqrt(200 / 1000), rel=4 * 0.035)


def test_lemma3_bandwidth_rule_against_its_alternatives(checks):
    """At coverage_n the sandwich is also reported at bandwidth 0 (= HC0), 2 x the rule and n/10;
    a large bandwidth biases the sd down (the scores sum to zero at the root)."""
    main = checks["lemma3_coverage"]["by_n"][0]
    rule, n = main["maxlags"], main["n"]
    by = main["by_maxlags"]
    assert list(by) == [str(L) for L in sorted({0, rule, 2 * rule, n // 10})] == list(
        map(str, L3.bandwidth_alternatives(n)))
    assert by["0"] == main["by_cov_type"]["hc0"] and by[str(rule)] == main["by_cov_type"]["sandwich"]
    assert np.all(np.asarray(by[str(n // 10)]["sd_ratio"]) < np.asarray(by[str(rule)]["sd_ratio"]))
    assert all(not b["by_maxlags"] for b in checks["lemma3_coverage"]["by_n"][1:])


def test_lemma3_figures_are_those_of_the_weighted_mle_results():
    """Coverage and sd of every cov_type are read off weighted_mle results on the same streams:
    the share of fit.conf_int intervals that cover theta_bar_n, and the RMS of the standard errors."""
    from wlps import LinearGaussianPolicy, Polynomial, discounted_returns, weighted_mle
    from wlps.envs import lqg_truth
    from wlps.experiments.verify.shared import sequences

    setting, cfg = V.Setting(), V.Lemma3Config(coverage_n=200, coverage_extra_ns=(), coverage_replications=6,
                                               coverage_contrast=None)
    block = L3.run(setting, cfg).by_n[0]
    target = lqg_truth.wlps_root(setting.behaviour, setting.beta, setting.reward_offset, horizon=200)
    model = LinearGaussianPolicy(Polynomial(order=1), variance=lqg_truth.SIGMA_U2)
    fits = [weighted_mle(model, x, u, q, negative_weights="allow")
            for X, U, R in sequences(setting, "lemma3_coverage", 0, 200, 6)
            for x, u, q in zip(X, U, discounted_returns(R, setting.beta))]
    for ct, fig in block.by_cov_type.items():
        ci = np.array([f.conf_int(0.05, cov_type=ct) for f in fits])  # (R, 2, 2)
        covered = (ci[..., 0] <= target) & (target <= ci[..., 1])
        np.testing.assert_array_equal(fig.coverage, covered.mean(axis=0))
        bse = np.array([np.sqrt(np.diag(f.cov_params(ct))) for f in fits])
        np.testing.assert_allclose(fig.sd, np.sqrt(np.mean(bse**2, axis=0)), rtol=1e-12)
    np.testing.assert_allclose(block.by_cov_type["sandwich"].sd,
                               np.sqrt(np.mean([f.bse**2 for f in fits], axis=0)), rtol=1e-12)


def test_lemma3_fisher_fails_where_the_weights_depend_on_the_action(checks):
    """At beta = 0.5, c = 6 the weights Q_i contain -u_i^2 with a large share: the model-based
    meat sum w^2 F overstates Var(sum w psi), the sandwich does not."""
    ct = checks["lemma3_coverage"]["contrast"]
    assert (ct["beta"], ct["reward_offset"]) == (0.5, 6.0)
    sw, fi = ct["by_cov_type"]["sandwich"], ct["by_cov_type"]["fisher"]
    assert np.all(np.abs(np.asarray(sw["sd_ratio"]) - 1.0) <= 4 * np.asarray(sw["sd_ratio_se"]) + 0.02)
    assert np.all(np.abs(np.asarray(sw["coverage"]) - 0.95) <= ct["coverage_tolerance"])
    assert np.max((np.asarray(fi["sd_ratio"]) - 1.0) / np.asarray(fi["sd_ratio_se"])) > 4


def test_lemma3_lag_terms_hc0_fails_where_the_sandwich_holds(run, checks):
    """In the lag task (x' = -0.5 x + u, r = 2 - x^2, beta = 0.8, order-0 policy, n = 2000) the
    scores are positively autocorrelated: the sandwich (Bartlett, rule L = 7) covers 0 within the
    binomial tolerance with its sd within 3 SE of the MC sd; HC0 (Gamma alone) is too narrow by
    more than 3 SE. The target 0 is exact (symmetry): the mean estimate is within 3 SE of it."""
    lag = checks["lemma3_coverage"]["lag"]
    R = run[2]["config"]["lag_replications"]
    assert (lag["a"], lag["beta"], lag["reward_offset"], lag["n"]) == (-0.5, 0.8, 2.0, 2000)
    assert lag["maxlags"] == math.floor(4 * (2000 / 100) ** (2 / 9)) == 7
    assert lag["target"] == [0.0] and abs(lag["bias"][0]) <= 3 * lag["mc_sd"][0] / math.sqrt(R)
    assert lag["coverage_tolerance"] == pytest.approx(2.576 * math.sqrt(0.95 * 0.05 / R))
    sw, hc0 = lag["by_cov_type"]["sandwich"], lag["by_cov_type"]["hc0"]
    assert sw["failed"] == hc0["failed"] == 0 and 0 < lag["negative_weight_share"] < 0.03
    assert abs(sw["coverage"][0] - 0.95) <= lag["coverage_tolerance"] and sw["coverage_ok"]
    assert abs(sw["sd_ratio"][0] - 1.0) <= 3 * sw["sd_ratio_se"][0] and lag["sd_ok"]
    assert (1.0 - hc0["sd_ratio"][0]) > 3 * hc0["sd_ratio_se"][0] and hc0["coverage"][0] < 0.95
    assert lag["by_maxlags"]["0"] == hc0 and lag["by_maxlags"]["7"] == sw and set(lag["by_maxlags"]) == {"0", "7", "14"}
    claim = {c["claim"]: c for c in checks["lemma3_coverage"]["claims"]}["lemma3_lag_terms"]
    assert claim["verdict"] == "holds" and claim["value"] == sw["coverage"][0]
    assert "Gamma_i" in claim["statement"]


def test_lemma3_lag_sequences_follow_the_lqr_task():
    """The lag task's sequences are x' = a x + u with u = sigma_u z from their streams, r = c - x^2,
    started from the stationary N(0, sigma_u^2 / (1 - a^2)); other block sizes give the same numbers."""
    from wlps.search.batched import trial_rng
    from wlps.experiments.verify.shared import stream_index

    cfg = V.Lemma3Config(lag_n=50, lag_replications=7)
    a, _, c = cfg.lag_setting
    task = L3.lag_task(a, c)
    assert task.initial_cov[0, 0] == pytest.approx(0.5 / (1 - a * a)) and task.initial_mean[0] == 0.0
    X, U, R = (np.concatenate(z) for z in zip(*L3.lag_sequences(V.Setting(chunk_elements=1000), cfg)))
    X2, U2, R2 = next(L3.lag_sequences(V.Setting(), cfg))
    np.testing.assert_array_equal(X, X2)
    z = trial_rng(0, stream_index("lemma3_coverage", L3.LAG_STREAM) + 3).standard_normal(51)
    np.testing.assert_allclose(U[3], math.sqrt(0.5) * z[1:], rtol=1e-15)
    assert X[3, 0] == pytest.approx(math.sqrt(0.5 / (1 - a * a)) * z[0], rel=1e-14)
    np.testing.assert_allclose(X[:, 1:], a * X[:, :-1] + U[:, :-1], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(R, c - X**2, rtol=1e-15)


def test_lemma3_catches_sqrt_weights_by_its_coverage(monkeypatch):
    """A meat with sqrt(w) instead of w shrinks the sandwich sd by about sqrt(mean Q) (~ 29 here):
    the check fails on its coverage figure, far outside the binomial tolerance; a fit the library
    cannot give a standard error for (a negative weight under the square root) is counted as
    not covering, not raised."""
    from wlps import discounted_returns
    from wlps.estimation import covariance

    def sqrt_scores(fit, params=None):
        p = fit.params if params is None else np.asarray(params, dtype=float)
        with np.errstate(invalid="ignore"):
            return np.sqrt(fit.weights)[:, None] * fit.model.score(p, fit.X, fit.U)

    cfg = V.Lemma3Config(coverage_n=1000, coverage_extra_ns=(), coverage_replications=200, coverage_contrast=None,
                         lag_n=200, lag_replications=50)
    monkeypatch.setattr(covariance, "weighted_scores", sqrt_scores)
    res = L3.run(V.Setting(), cfg)
    assert not res.passed
    sw = res.by_n[0].by_cov_type["sandwich"]
    assert max(sw.coverage) < 0.2 and max(sw.sd_ratio) < 0.1 and not sw.coverage_ok
    lag = res.lag.by_cov_type["sandwich"]  # c = 2: most sequences have a negative weight
    with_negative = sum(int(np.any(discounted_returns(R, 0.8) < 0, axis=-1).sum())
                        for _, _, R in L3.lag_sequences(V.Setting(), cfg))
    assert lag.failed == with_negative > 10 and "NonFiniteError" in lag.failure
    assert lag.coverage[0] <= 1 - with_negative / 50 and not lag.coverage_ok


# --------------------------------------------------------------------- theorem1_emps
def test_theorem1_same_sample_distance_shrinks_and_steps_align(checks):
    c = checks["theorem1_emps"]
    rows = c["by_beta"]
    np.testing.assert_allclose(c["natural_gradient"], G_STAR, rtol=1e-6, atol=1e-9)
    dist = [r["distance"] for r in rows]
    assert np.all(np.diff(dist) < 0)
    # the distance is mostly the WLPS step: EMPS's own step is far smaller (size 1/n vs 1 - beta)
    assert all(r["step_ratio_emps_over_wlps"] < 0.2 for r in rows)
    # EMPS: n (theta_E - theta') is the natural gradient of ln eta
    d_e, se = np.asarray(c["emps_normalized_step"]), np.asarray(c["emps_normalized_step_se"])
    assert np.all(np.abs(d_e - G_STAR) <= 3 * se), (d_e, se)
    # WLPS: (theta_bar - theta')/(1 - beta) tends to the same vector as beta -> 1 (closed form)
    err = [np.linalg.norm(np.asarray(r["wlps_normalized_step_truth_untruncated"]) - G_STAR) for r in rows]
    assert np.all(np.diff(err) < 0) and err[-1] < 0.05 * np.linalg.norm(G_STAR)
    for r in rows:  # the same-sample WLPS steps estimate their closed form
        s = np.asarray(r["wlps_normalized_step"])
        t = np.asarray(r["wlps_normalized_step_truth_n"])
        assert np.all(np.abs(s - t) <= 3 * np.asarray(r["wlps_normalized_step_se"])), r["beta"]


# ------------------------------------------------------------------ theorem2_laplace
def test_theorem2_differences_follow_the_closed_form(checks):
    c = checks["theorem2_laplace"]
    assert c["quadrature_max_error"] < 1e-8
    ns = np.asarray(c["ns"], dtype=float)
    for o in c["by_order"]:
        m = o["m"]
        v = o["variants"]
        # the raw difference carries -(m/2) ln E[Q], E[Q] = eta / (1 - beta) at stationarity
        assert v["raw"]["limit"] - v["sum_q"]["limit"] == pytest.approx(-0.5 * m * math.log(ETA / (1 - BETA)), abs=1e-6)
        assert v["sum_q"]["limit"] == pytest.approx(v["normalized"]["limit"], abs=1e-12)
        # ... so it is not uniformly bounded in the reward scale: c = 10 -> 100 moves it by (m/2) ln(eta ratio)
        sc = o["scale_limits"]
        assert sc["100"]["raw"] - sc["10"]["raw"] == pytest.approx(-0.5 * m * math.log((100 - 1.75) / ETA), abs=0.02)
        assert abs(sc["100"]["sum_q"] - sc["10"]["sum_q"]) < 0.01
        for name in c["variants"]:
            # the prediction is the limit; at finite n the expansion adds b / n: fitted, the rest is
            # noise within 3 SEs, and b within the check's allowance 5 m
            d, se, pred = (np.asarray(v[name][k]) for k in ("difference", "difference_se", "prediction"))
            b, z = _fit_inverse(d - pred, se, ns)
            assert np.all(np.abs(z) <= 3) and abs(b) <= 5 * m, (m, name, b, z)
        # bounded in n: the paper's difference moves with the truncated mean of Q, the variants do not
        assert v["raw"]["range"] > 10 * v["sum_q"]["range"]
        assert abs(v["raw"]["change_last_decade"]) < 0.1 * 0.5 * m * math.log(10)
        assert 0.9 <= o["llf_growth_exponent_last_decade"] <= 1.1  # L(theta_hat) grows like n


def test_theorem2_learned_variance_through_the_library(checks):
    """The order-1 policy with a learned variance (m = 3): weighted_mle's llf and estimate give the
    numerical ln Z by Laplace, and ln Z - wlps.selection.ic is bounded in n; with the raw weights
    of eq. 12 it sits -(m/2) ln E[Q] below the normalised one."""
    c = checks["theorem2_laplace"]
    lv = c["learned_variance"]
    assert lv["m"] == 3 and lv["llf_error_max"] < 1e-10 and lv["laplace_ok"]
    ns = np.asarray(c["ns"], dtype=float)
    err, se = np.asarray(lv["laplace_error"]), np.asarray(lv["laplace_error_se"])
    # Laplace in ln v is exact but for a term b / W, W = sum Q = n E_n[Q] (the shape of the
    # gamma integral): fitted, the rest is within 3 SEs; ln Z lies above its Laplace form
    EQ = _mean_q(ns)
    b, z = _fit_inverse(err, se, ns * EQ)
    assert np.all(np.abs(z) <= 3) and 0 < b <= 5 * lv["m"], (b, z)
    assert abs(lv["change_last_decade_raw"]) < 0.1 * 1.5 * math.log(10)
    assert abs(lv["change_last_decade_normalized"]) < 0.1 * 1.5 * math.log(10)
    gap = lv["ic_raw_difference"][-1] - lv["ic_normalized_difference"][-1]
    gap_se = math.hypot(lv["ic_raw_difference_se"][-1], lv["ic_normalized_difference_se"][-1])
    assert gap == pytest.approx(-1.5 * math.log(EQ[-1]), abs=3 * gap_se)  # E_n[Q] -> eta / (1 - beta)
    assert EQ[-1] == pytest.approx(ETA / (1 - BETA), rel=0.02)
    claim = [k for k in c["claims"] if k["claim"] == "theorem2_ic_learned_variance"][0]
    assert claim["verdict"] == "holds in part" and claim["value"] == lv["change_last_decade_raw"]


def test_learned_variance_evidence_matches_adaptive_quadrature():
    """ln Z of the learned-variance model (closed form in theta, grid in ln v) against scipy's
    dblquad over (theta, ln v), for a one-feature model on a small weighted sample."""
    rng = np.random.default_rng(3)
    x = rng.normal(size=15)
    u = 0.4 * x + rng.normal(size=15) * 0.6
    w = rng.uniform(0.5, 1.5, size=15)
    G, h = np.array([[[np.sum(w * x * x)]]]), np.array([[np.sum(w * x * u)]])
    suu, W = np.array([np.sum(w * u * u)]), np.array([w.sum()])
    grid = T2.log_evidence_learned_variance(G, h, suu, W, 1.0, 2001, halfwidth=14.0)[0]

    def f(ell, th):
        v = math.exp(ell)
        L = -0.5 * W[0] * math.log(2 * math.pi * v) - 0.5 * np.sum(w * (u - th * x) ** 2) / v
        return math.exp(L + 25.0) * math.exp(-0.5 * th**2) / math.sqrt(2 * math.pi) * math.exp(
            T2._log_prior_logvar(ell))

    val, _ = integrate.dblquad(f, -3.0, 3.0, -6.0, 3.0, epsabs=1e-14, epsrel=1e-10)
    assert grid == pytest.approx(math.log(val) - 25.0, abs=1e-6)


def test_learned_variance_laplace_catches_a_wrong_estimate():
    """Laplace at the true maximiser is close to ln Z; at a variance 1 % off it is not: the
    check's library part can fail."""
    rng = np.random.default_rng(4)
    x = rng.normal(size=(1, 2000))
    u = -0.5 * x + rng.normal(size=(1, 2000)) * 0.7
    w = rng.uniform(50, 150, size=(1, 2000))
    Phi = np.stack([np.ones_like(x), x], axis=-1)
    G = np.einsum("bn,bni,bnj->bij", w, Phi, Phi)
    h = np.einsum("bn,bn,bni->bi", w, u, Phi)
    suu, W = np.sum(w * u * u, axis=1), w.sum(axis=1)
    lnZ = T2.log_evidence_learned_variance(G, h, suu, W, 1.0, 201)
    th = np.linalg.solve(G, h[..., None])[..., 0]
    v = (suu - np.einsum("bi,bi->b", h, th)) / W

    def llf(v_):
        quad = suu - 2 * np.einsum("bi,bi->b", th, h) + np.einsum("bi,bij,bj->b", th, G, th)
        return -0.5 * W * np.log(2 * math.pi * v_) - 0.5 * quad / v_

    good = lnZ - T2.laplace_learned_variance(np.c_[th, v], llf(v), G, W, 1.0)
    bad = lnZ - T2.laplace_learned_variance(np.c_[th, 1.01 * v], llf(1.01 * v), G, W, 1.0)
    assert abs(good[0]) < 1e-4
    assert bad[0] > 1.0


def test_grid_log_integral_matches_adaptive_quadrature():
    """The grid integral of exp(-(t - th)^T H (t - th)/2) N(t; 0, s^2 I) against scipy.integrate."""
    H = np.array([[[180.0, 12.0], [12.0, 150.0]]])
    th = np.array([[0.05, -0.45]])
    grid = T2.log_integral(H, th, 1.0, 121, 8.0)[0]
    sd = 1 / math.sqrt(140.0)

    def f(t1, t0):
        d = np.array([t0, t1]) - th[0]
        return math.exp(-0.5 * d @ H[0] @ d) * math.exp(-0.5 * (t0**2 + t1**2)) / (2 * math.pi)

    val, _err = integrate.dblquad(f, th[0, 0] - 12 * sd, th[0, 0] + 12 * sd,
                                 th[0, 1] - 12 * sd, th[0, 1] + 12 * sd, epsabs=1e-13, epsrel=1e-10)
    assert grid == pytest.approx(math.log(val), abs=1e-7)
    assert T2.log_integral_exact(H, th, 1.0)[0] == pytest.approx(math.log(val), abs=1e-7)


# -------------------------------------------------------------- monotone_improvement
def test_monotone_improvement_share_and_population_map(checks):
    c = checks["monotone_improvement"]
    assert c["band_theta1"] == pytest.approx([-K_AVG, -K_BETA], abs=1e-7)
    for r in c["by_n"]:
        assert r["share_improving"] - 0.5 > 3 * r["share_improving_se"]
        assert r["eta_rise_mean"] > 3 * r["eta_rise_se"]
        assert r["population_share_improving"] == 1.0
        assert r["eta_end_mean"] < c["eta_optimum"]
        # the library's part: the kernel's mean first update is the closed-form expected update
        d, se, t = (np.asarray(r[k]) for k in ("first_step", "first_step_se", "first_step_truth"))
        assert r["first_step_ok"] and np.all(np.abs(d - t) <= 3 * se)
        assert t[1] < 0  # from theta_1 = -0.3 the expected update moves toward -K_beta
    # more samples per iteration, more improving steps (the noise shrinks, the step does not)
    assert c["share_gain_with_n"] > 2 * c["share_gain_with_n_se"]
    d = c["population_to_fixed_point"]
    assert d["theta1_end"] == pytest.approx(-K_BETA, abs=1e-3)
    # the population map stops improving eta exactly when it crosses the average-reward optimum
    assert d["non_improving_steps"] > 0 and d["non_improving_all_inside_band"]
    assert -K_AVG - 1e-5 <= d["theta1_at_first_non_improving"] <= -K_BETA
    assert 0 < d["eta_loss_inside_band"] < 1e-4


def test_monotone_kernel_against_the_library(checks):
    """The fused kernel's update far from the fixed point is the closed-form expected update, and
    its IC choice is wlps.selection's on its own weighted log-likelihoods."""
    k = checks["monotone_improvement"]["kernel"]
    d, se, t = (np.asarray(k[key]) for key in ("step", "step_se", "step_truth"))
    assert t[1] > 30 * se[1]  # 0.063: a kernel with unit weights (step ~0) cannot pass
    assert k["step_ok"] and np.all(np.abs(d - t) <= 3 * se)
    assert k["ic_ok"] and k["ic_disagreements"] == 0 and k["ic_decisions"] == 10 * k["trials"]
    assert k["ic_share_order"][2] > 0  # some choices of order 2: a doubled penalty would change them


# ------------------------------------------------------------------- driver and config
TINY = {"rate_ns": (100, 200), "rate_replications": 20, "rate_far_replications": 20, "rate_far_n": 200, "coverage_n": 200, "coverage_replications": 20, "coverage_contrast": None, "lag_n": 200, "lag_replications": 20,
            "emps_n": 200, "emps_sequences": 10, "emps_truth_n": 1000, "laplace_ns": (100, 200),
            "laplace_replications": 3, "laplace_grid": 21, "laplace_variance_grid": 41, "monotone_ns": (200, 400), "monotone_trials": 3,
            "monotone_iterations": 2, "monotone_population_iterations": 5, "monotone_kernel_trials": 3,
            "monotone_kernel_n": 200}


@pytest.fixture(scope="module")
def tiny():
    cfg = V.VerifyConfig.quick(**TINY)
    calls = []
    return cfg, V.run_verify(cfg, progress=calls.append), calls


def test_run_verify_structure_progress_and_determinism(tiny):
    cfg, result, calls = tiny
    assert calls == [1] * 5
    data = result.to_dict()
    assert set(data) == {"config", "checks", "passed", "verdicts", "verdict_counts", "timings"}
    assert list(data["verdicts"]) == list(VERDICTS)
    assert sum(data["verdict_counts"].values()) == len(VERDICTS)
    assert data["config"]["rate_replications"] == 20
    assert set(data["timings"]["by_check_s"]) == set(V.CHECKS)
    # other block sizes, same streams: the typed rows are equal, float for float
    again = L2.run(replace(cfg.setting, chunk_elements=1000), cfg.lemma2_rate)
    assert again.by_n == result.checks["lemma2_rate"].by_n
    other = L2.run(replace(cfg.setting, seed=1), cfg.lemma2_rate)
    assert other.by_n[0].rmse != again.by_n[0].rmse


def test_run_verify_writes_no_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    V.run_verify(V.VerifyConfig.quick(**{**TINY, "laplace_orders": (0,), "emps_betas": (0.9, 0.99)}))
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------- the frozen result objects
RESULTS = {"lemma2_rate": L2.Lemma2Result, "lemma3_coverage": L3.Lemma3Result,
           "theorem1_emps": T1.Theorem1Result, "theorem2_laplace": T2.Theorem2Result,
           "monotone_improvement": MI.MonotoneResult}


def test_results_are_frozen_typed_objects(tiny):
    _, result, _ = tiny
    assert list(result.checks) == list(V.CHECKS) == list(RESULTS)
    for name, res in result.checks.items():
        assert type(res) is RESULTS[name]
        assert isinstance(res.passed, bool) and isinstance(res.criterion, str)
        assert res.claims and all(isinstance(c, V.Claim) for c in res.claims)
        with pytest.raises(FrozenInstanceError):
            res.passed = not res.passed
    with pytest.raises(FrozenInstanceError):
        result.passed = False
    with pytest.raises(TypeError):  # keyed entries are read-only too
        result.checks["lemma2_rate"] = None
    row = result.checks["lemma3_coverage"].by_n[0]
    assert isinstance(row, L3.CoverageBlock) and not isinstance(row, L3.ContrastBlock)
    with pytest.raises(TypeError):
        row.by_cov_type["sandwich"] = None
    assert result.passed == all(r.passed for r in result.checks.values())


def test_result_to_dict_is_the_json_of_verify_json(tiny):
    """to_dict() is plain JSON data (dicts, lists, numbers, strings, bools, None) and survives a
    round trip through the file format; the keys the report reads are there."""
    _, result, _ = tiny
    data = result.to_dict()
    assert json.loads(json.dumps(to_jsonable(data), allow_nan=False)) == to_jsonable(data)

    def plain(x):
        if isinstance(x, dict):
            return all(isinstance(k, str) and plain(v) for k, v in x.items())
        if isinstance(x, list):
            return all(plain(v) for v in x)
        return x is None or isinstance(x, (bool, int, float, str))

    assert plain(data["checks"])
    c = data["checks"]
    assert {"slope", "slope_se", "slope_n_ge_1000", "by_n"} <= set(c["lemma2_rate"])
    assert {"n", "coverage", "coverage_tolerance", "sd_ratio", "level", "by_n", "contrast", "lag"} <= set(c["lemma3_coverage"])
    assert {"a", "beta", "reward_offset", "negative_weight_share", "sd_ok"} <= set(c["lemma3_coverage"]["lag"])
    assert c["lemma3_coverage"]["contrast"] is None  # TINY has no contrast
    assert set(c["lemma3_coverage"]["by_n"][0]["by_cov_type"]) == {"sandwich", "hc0", "fisher"}
    assert "beta" not in c["lemma3_coverage"]["by_n"][0]  # the report tells the contrast by it
    assert {"by_beta", "natural_gradient", "emps_normalized_step", "truth_n"} <= set(c["theorem1_emps"])
    assert set(c["theorem2_laplace"]["by_order"][0]["variants"]) == set(T2.VARIANTS)
    assert {"by_n", "population_to_fixed_point", "band_theta1", "eta_optimum"} <= set(c["monotone_improvement"])


def test_verify_markdown_and_figures_from_the_data(tiny):
    from wlps.verify_report import verify_figures, verify_markdown

    _, result, _ = tiny
    data = json.loads(json.dumps(to_jsonable(result.to_dict())))
    md = verify_markdown(data)
    for name in V.CHECKS:
        assert f"| {name} |" in md and f"## {name}" in md
    assert set(verify_figures(data)) == {"verify_rate.png", "verify_coverage.png", "verify_emps.png",
                                         "verify_laplace.png", "verify_monotone.png"}


def test_check_headline_names_the_parts_that_failed(tiny):
    """What ``wlps verify --mutations`` prints as "how": the deciding figures, and for a failed
    check the sub-criteria that failed (nested ones included)."""
    from wlps.verify_report import check_headline

    data = json.loads(json.dumps(to_jsonable(tiny[1].to_dict())))["checks"]
    l2 = data["lemma2_rate"]
    assert "[failed" not in check_headline("lemma2_rate", {**l2, "passed": True})
    broken = {**l2, "passed": False, "far": {**l2["far"], "on_theta_bar": False}}
    assert check_headline("lemma2_rate", broken).endswith("[failed: far.on_theta_bar]")
    assert "mean - theta_bar" in check_headline("lemma2_rate", broken)
    lag = data["lemma3_coverage"]["lag"]
    assert "lag task (n=200)" in check_headline("lemma3_coverage", data["lemma3_coverage"]) and lag["n"] == 200
    # every deciding flag it names exists in the data, and a flag reported only (HC0's) is never named
    from wlps.verify_report import DECIDING, _flags

    assert set(DECIDING) == set(V.CHECKS)
    for name, paths in DECIDING.items():
        for path in paths:
            assert all(isinstance(v, bool) for _, v in _flags(data[name], path.split("."))), path
            assert list(_flags(data[name], path.split("."))), path
    l3 = data["lemma3_coverage"]
    by = {ct: {**v, "coverage_ok": False} for ct, v in l3["lag"]["by_cov_type"].items()}
    broken = {**l3, "passed": False, "lag": {**l3["lag"], "by_cov_type": by, "sd_ok": True}}
    assert check_headline("lemma3_coverage", broken).endswith("[failed: lag.by_cov_type.sandwich.coverage_ok]")


def test_verify_report_imports_matplotlib_only_when_drawing():
    code = "import sys, wlps.verify_report; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ------------------------------------------------------------------------ the configs
def test_config_round_trips_through_its_flat_dict():
    cfg = V.VerifyConfig.quick(seed=3)
    flat = cfg.to_dict()
    assert V.VerifyConfig.from_dict(flat) == cfg
    # JSON turns tuples into lists; the configs store tuples again (hashable, immutable)
    back = V.VerifyConfig.from_dict(json.loads(json.dumps(flat)))
    assert back == cfg and hash(back) == hash(cfg)
    assert cfg.replace(seed=4).setting.seed == 4 and cfg.setting.seed == 3
    assert V.VerifyConfig.default().to_dict() == V.VerifyConfig().to_dict()
    with pytest.raises(FrozenInstanceError):
        cfg.setting.seed = 1
    with pytest.raises(FrozenInstanceError):
        cfg.lemma2_rate = L2.Lemma2Config()


def test_config_rejects_unknown_keys_and_wrong_parts():
    with pytest.raises(ParameterTypeError, match="unexpected keyword argument 'rate_replication'.*Did you mean 'rate_replications'"):
        V.VerifyConfig.from_dict({"rate_replication": 10})
    with pytest.raises(ParameterTypeError, match="lemma2_rate must be a Lemma2Config"):
        V.VerifyConfig(lemma2_rate={"rate_ns": (100, 200)})


@pytest.mark.parametrize("cls, kwargs, match", [
    (V.Setting, {"seed": -1}, "seed must be"),
    (V.Setting, {"z": 0.0}, "z must be"),
    (V.Setting, {"chunk_elements": 10}, "chunk_elements must be"),
    (V.Lemma2Config, {"rate_ns": (5, 100)}, "rate_ns must be"),
    (V.Lemma2Config, {"rate_ns": ()}, "rate_ns must hold at least one value"),
    (V.Lemma3Config, {"coverage_level": 1.0}, "coverage_level must be"),
    (V.Lemma3Config, {"coverage_extra_ns": (5,)}, "coverage_extra_ns must be"),
    (V.Lemma3Config, {"coverage_contrast": (0.5,)}, "coverage_contrast must be"),
    (V.Lemma3Config, {"coverage_contrast": (1.0, 6.0)}, "coverage_contrast beta must be"),
    (V.Lemma3Config, {"sd_tolerance": 0.0}, "sd_tolerance must be"),
    (V.Lemma3Config, {"lag_setting": (-0.5, 0.8)}, "lag_setting must be"),
    (V.Lemma3Config, {"lag_setting": (1.0, 0.8, 2.0)}, "lag_setting a must be"),
    (V.Lemma3Config, {"lag_setting": (-0.5, 0.8, 0.0)}, "lag_setting c must be"),
    (V.Lemma3Config, {"lag_n": 5}, "lag_n must be"),
    (V.Theorem1Config, {"emps_betas": (0.9,)}, "emps_betas must be"),
    (V.Theorem1Config, {"emps_sequences": 1}, "emps_sequences must be"),
    (V.Theorem2Config, {"laplace_grid": 5}, "laplace_grid must be"),
    (V.Theorem2Config, {"laplace_scales": (-1.0,)}, "laplace_scales must be"),
    (V.MonotoneConfig, {"monotone_start": (0.0, 0.3)}, "monotone_start must be"),
    (V.MonotoneConfig, {"monotone_population_start": (0.0,)}, "monotone_population_start must be"),
    (V.MonotoneConfig, {"monotone_iterations": 0}, "monotone_iterations must be"),
])
def test_each_check_config_validates_its_own_values(cls, kwargs, match):
    with pytest.raises(ParameterError, match=match):
        cls(**kwargs)


@pytest.mark.parametrize("kwargs, match", [
    ({"beta": 1.0}, "beta must be"),
    ({"behaviour": (0.0, 0.5)}, "behaviour must be"),
    ({"laplace_orders": (2,)}, "laplace_orders must be"),
    ({"emps_betas": (0.99, 0.9)}, "emps_betas must be"),
    ({"rate_ns": (100,)}, "at least two lengths"),
    ({"reward_offset": -1.0}, "reward_offset must be"),
    ({"rate_replications": 1}, "rate_replications must be"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        V.VerifyConfig.from_dict(kwargs)


def test_run_verify_rejects_other_configs():
    with pytest.raises(ParameterError, match="config must be a VerifyConfig"):
        V.run_verify({"seed": 0})
