"""Planted bugs guard the checks (``wlps.experiments.verify.mutations``).

The list of mutations is checked against the library at every run (each edit still applies,
exactly as often as it says), so a refactor that moves the code cannot leave a mutation testing
nothing. Running them (a fresh interpreter per mutation, a numba compile for the kernel ones:
about 5 minutes on 2 cores) is opt-in: ``WLPS_MUTATIONS=1 python -m pytest
tests/experiments/test_verify_mutations.py``.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import replace

import pytest

from wlps.experiments.verify import mutations as MU

RUN = os.environ.get("WLPS_MUTATIONS") == "1"


@pytest.mark.parametrize("mutation", MU.MUTATIONS, ids=lambda m: m.name)
def test_each_mutation_applies_to_the_library(mutation, tmp_path):
    shutil.copytree(MU.PACKAGE, tmp_path / "wlps", ignore=shutil.ignore_patterns("__pycache__"))
    f = tmp_path / "wlps" / mutation.path
    before = f.read_text()
    MU.apply_mutation(tmp_path, mutation)
    after = f.read_text()
    assert after != before and after.count(mutation.new) >= mutation.count
    assert (MU.PACKAGE / mutation.path).read_text() == before  # the working tree is untouched


def test_a_mutation_that_no_longer_matches_fails_loudly(tmp_path):
    shutil.copytree(MU.PACKAGE, tmp_path / "wlps", ignore=shutil.ignore_patterns("__pycache__"))
    stale = replace(MU.MUTATIONS[0], old="this text is not in the library")
    with pytest.raises(ValueError, match="expected 1 occurrence"):
        MU.apply_mutation(tmp_path, stale)


def test_the_list_covers_the_issue():
    """Issue 12's list (and the dropped lag terms): lag sign, zero bandwidth, uniform kernel, sqrt(w) scores, w in the fisher
    meat, Q over the past, no noise in the truth, doubled kernel IC penalty, unit kernel weights,
    theta' for theta_bar; every target is a check."""
    from wlps.experiments.verify import CHECKS

    assert {m.name for m in MU.MUTATIONS} == {
        "lag_sign", "no_lag_terms", "zero_bandwidth", "uniform_kernel", "sqrt_w_scores", "fisher_meat_w", "q_past",
        "truth_no_noise", "kernel_ic_penalty", "kernel_unit_weights", "theta_prime_for_bar",
        # issue 23: the criterion's penalty and weight normalisation, the discount of Q^beta
        "ic_penalty_plus_one", "ic_weights_sum_to_one", "q_discount_squared", "q_discount_off_by_one"}
    for m in MU.MUTATIONS:
        assert set(m.targets) <= set(CHECKS) and m.tests


@pytest.mark.skipif(not RUN, reason="slow (about 5 minutes): set WLPS_MUTATIONS=1 to run the planted bugs")
@pytest.mark.parametrize("mutation", MU.MUTATIONS, ids=lambda m: m.name)
def test_every_planted_bug_is_caught(mutation, tmp_path_factory):
    res = MU.run_mutation(mutation, tmp_path_factory.mktemp(mutation.name))
    assert res.caught, res
    assert res.caught_by_targets, res  # a check that claims the mutated code catches it


def _result(name, failed=(), figures=(), tests_failed=True, summary="1 failed, 9 passed in 2.0s", errors=()):
    return MU.MutationResult(
        name=name, what="a bug", targets=(), failed_checks=tuple(failed), failed_figures=tuple(figures),
        moved_verdicts=(), caught_by_verify=bool(failed), caught_by_targets=True,
        tests=("tests/estimation/test_covariance.py",), tests_failed=tests_failed, tests_summary=summary,
        caught=bool(failed) or tests_failed is True, seconds=1.0, errors=tuple(errors))


def test_mutation_rows_say_what_caught_each_and_how():
    rows = MU.mutation_rows([
        _result("a", ("lemma3_coverage",), ("lemma3_coverage: n=1000: coverage (0.07, 0.06)",)),
        _result("b", tests_failed=None, summary="", errors=("verify crashed (exit 1): NonFiniteError: scores",)),
        _result("c", tests_failed=False, summary="10 passed"),
    ])
    assert rows[0] == ("a", "verify: lemma3_coverage; tests: test_covariance.py",
                       "lemma3_coverage: n=1000: coverage (0.07, 0.06); pytest: 1 failed, 9 passed in 2.0s")
    assert rows[1] == ("b", "NOTHING", "HARNESS ERROR: verify crashed (exit 1): NonFiniteError: scores")
    assert rows[2] == ("c", "NOTHING", "-")


def _done(returncode, stdout="", stderr=""):
    import subprocess

    return subprocess.CompletedProcess([], returncode, stdout, stderr)


@pytest.mark.parametrize("code,failed,error", [
    (0, False, None), (1, True, None), (2, None, "pytest exited 2 (interrupted)"),
    (3, None, "pytest exited 3 (internal error)"), (4, None, "pytest exited 4 (usage error)"),
    (5, None, "pytest exited 5 (no tests collected)")])
def test_only_pytest_exit_1_counts_as_caught(code, failed, error):
    tests_failed, _, err = MU.tests_outcome(_done(code, "x\n"))
    assert tests_failed is failed
    assert (err is None) if error is None else err.startswith(error)


def test_a_missing_test_path_is_the_harness_error_not_a_catch(tmp_path):
    """As from an installed wheel, where the tests are not there: pytest exits 4."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path / "tests" / "x.py")],
                         capture_output=True, text=True, cwd=str(tmp_path))
    tests_failed, _, err = MU.tests_outcome(res)
    assert res.returncode == 4 and tests_failed is None and err.startswith("pytest exited 4 (usage error)")


def test_a_verify_crash_is_the_harness_error_not_a_failed_check():
    passed, err = MU.verify_outcome(_done(1, "", "Traceback ...\nNonFiniteError: llf must be finite\n"))
    assert passed == {} and err == "verify crashed (exit 1): NonFiniteError: llf must be finite"
    passed, err = MU.verify_outcome(_done(0, '{"passed": {"lemma2_rate": false}}\n'))
    assert passed == {"lemma2_rate": False} and err is None


def test_mutations_refuse_to_run_without_the_test_suite(tmp_path, monkeypatch, capsys):
    """From an installed wheel (no tests/ next to the package) ``--mutations`` refuses in one
    line, exit 2, before any work."""
    from wlps import cli

    monkeypatch.setattr(MU, "REPO", tmp_path)
    monkeypatch.setattr(MU, "_baseline_verdicts", lambda *a, **k: pytest.fail("the harness started"))
    with pytest.raises(ValueError, match="needs a source checkout"):
        MU.run_all()
    code = cli.main(["verify", "--mutations", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("wlps verify: error: --mutations needs a source checkout with its test files"), err


def test_verify_mutations_flag_prints_one_row_per_mutation(tmp_path, monkeypatch, capsys):
    """``wlps verify --mutations`` runs the list (here a stand-in for MU.run_all, which takes
    ~10 minutes), prints mutation | caught by | how, writes both reports, and exits 1 if one is missed."""
    from wlps import cli
    from wlps.store import read_json

    calls = []

    def fake(names=(), *, seed=0, progress=None, run_tests=True):
        calls.append(seed)
        for _ in range(2):
            progress(1)
        return (_result("a", ("lemma3_coverage",), ("lemma3_coverage: coverage (0.07, 0.06)",)),
                _result("c", tests_failed=False, summary="10 passed"))

    monkeypatch.setattr(MU, "run_all", fake)
    code = cli.main(["verify", "--mutations", "--seed", "3", "--out", str(tmp_path)])
    out = capsys.readouterr().out.splitlines()
    assert code == 1 and calls == [3]
    assert out[0] == "| mutation | caught by | how |"
    assert out[1].startswith("| a | verify: lemma3_coverage; tests: test_covariance.py | lemma3_coverage: coverage")
    assert out[2] == "| c | NOTHING | - |"
    assert out[3].startswith("wlps verify --mutations: 1/2 caught")
    assert [r["name"] for r in read_json(tmp_path / "mutations.json")] == ["a", "c"]
    assert "| a |" in (tmp_path / "mutations.md").read_text() and not (tmp_path / "verify.json").exists()


def test_run_all_refuses_unknown_names():
    with pytest.raises(ValueError, match="unknown mutation"):
        MU.run_all(["no_such_bug"])
