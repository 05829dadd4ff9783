r"""Planted bugs that guard the checks: does ``wlps verify`` (or the test suite) catch each one?

A :class:`Mutation` is one small, realistic edit of one library file (an exact text replaced a
given number of times). :func:`run_mutation` copies the package to a work folder, applies the
edit there (the working tree is never touched), and runs, against the copy, the quick
``run_verify`` and the test files that own the mutated code, each in a fresh interpreter. The
result says which checks stopped passing (their library part), which verdicts moved, and
whether the tests failed.

``targets`` names the checks whose library part claims to test what the mutation touches: the
report says whether each such check caught it. A mutation outside every check (the kernel shape,
which the lag task's short memory cannot tell; the fisher covariance, which is only reported)
must be caught by the tests.

This is slow (a fresh interpreter, and a numba compile when the kernel is mutated: about a
minute per mutation on 2 cores), so it is never part of the default ``wlps verify``. Run it with
``wlps verify --mutations`` (a table: mutation | caught by | how), from
``tests/experiments/test_verify_mutations.py`` when ``WLPS_MUTATIONS=1`` is set, or by hand::

    python -m wlps.experiments.verify.mutations [NAME ...]
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .shared import Record

__all__ = ["MUTATIONS", "PYTEST_EXIT", "Mutation", "MutationResult", "apply_mutation", "mutation_rows",
           "mutations_markdown", "require_checkout", "run_all", "run_mutation", "tests_outcome", "verify_outcome"]

#: The package folder (src/wlps) and the repository root (for the tests).
PACKAGE = Path(__file__).resolve().parents[2]
REPO = PACKAGE.parents[1]


@dataclass(frozen=True)
class Mutation:
    """One planted bug: replace ``old`` by ``new`` exactly ``count`` times in ``path``.

    Parameters
    ----------
    name : str
    what : str
        The bug in words.
    path : str
        File, relative to the package folder ``src/wlps``.
    old, new : str
    count : int
        Occurrences of ``old`` there must be exactly this many (so an edit of the library that
        moves the code makes the mutation fail loudly instead of testing nothing).
    targets : tuple of str
        Checks whose library part claims to test the mutated code.
    tests : tuple of str
        Test files (relative to the repository) that own the mutated code.
    """

    name: str
    what: str
    path: str
    old: str
    new: str
    count: int = 1
    targets: tuple = ()
    tests: tuple = ()


MUTATIONS = (
    Mutation("lag_sign", "the lag terms of the HAC meat enter with a minus sign",
             "estimation/covariance.py",
             "omega = omega + k[lag] * (gam + np.swapaxes(gam, -1, -2))",
             "omega = omega - k[lag] * (gam + np.swapaxes(gam, -1, -2))",
             targets=("lemma3_coverage",), tests=("tests/estimation/test_covariance.py",)),
    Mutation("no_lag_terms", "the HAC meat drops its lag terms (HC0 at every bandwidth)",
             "estimation/covariance.py",
             "for lag in range(1, L + 1):", "for lag in range(1, 1):",
             targets=("lemma3_coverage",), tests=("tests/estimation/test_covariance.py",)),
    Mutation("zero_bandwidth", "the bandwidth rule returns 0 (HC0 under the sandwich's name)",
             "estimation/covariance.py",
             "return int(min(math.floor(4.0 * (nobs / 100.0) ** (2.0 / 9.0)), nobs - 1))",
             "return 0",
             targets=("lemma3_coverage",), tests=("tests/estimation/test_covariance.py",)),
    Mutation("uniform_kernel", "the Bartlett weights are replaced by a flat kernel",
             "estimation/covariance.py",
             "return 1.0 - lags / (maxlags + 1.0)", "return np.ones(maxlags + 1)",
             targets=(), tests=("tests/estimation/test_covariance.py",)),
    Mutation("sqrt_w_scores", "the weighted scores use sqrt(w) instead of w",
             "estimation/covariance.py",
             "return fit.weights[:, None] * fit.model.score(p, fit.X, fit.U)",
             "return np.sqrt(fit.weights)[:, None] * fit.model.score(p, fit.X, fit.U)",
             targets=("lemma3_coverage",), tests=("tests/estimation/test_covariance.py",)),
    Mutation("fisher_meat_w", "the model-based (fisher) meat uses w instead of w^2",
             "estimation/covariance.py",
             "I2 = weighted_information(fit.model, fit.params, fit.X, fit.weights**2)",
             "I2 = weighted_information(fit.model, fit.params, fit.X, fit.weights)",
             targets=(), tests=("tests/estimation/test_covariance.py",)),
    Mutation("q_past", "Q sums the past rewards instead of the future ones",
             "returns.py",
             "q = lfilter([1.0], [1.0, -beta], r[..., ::-1], axis=-1)[..., ::-1]",
             "q = lfilter([1.0], [1.0, -beta], r, axis=-1)",
             targets=("lemma2_rate", "theorem1_emps"), tests=("tests/test_returns.py",)),
    Mutation("truth_no_noise", "the closed-form moments behind theta_bar drop the transition noise",
             "envs/lqg_truth.py",
             "    sw2 = _sigma_w2(sigma_w2)\n    s2 = su2 + sw2\n",
             "    sw2 = _sigma_w2(sigma_w2)\n    s2 = su2\n",
             targets=("lemma2_rate", "monotone_improvement"), tests=("tests/envs/test_lqg_truth.py",)),
    Mutation("kernel_ic_penalty", "the fused kernel doubles the IC penalty",
             "search/_fused.py", "0.5 * m * ln_n", "1.0 * m * ln_n", count=2,
             targets=("monotone_improvement",), tests=("tests/search/test_batched.py",)),
    Mutation("kernel_unit_weights", "the fused kernel fits with unit weights instead of Q",
             "search/_fused.py",
             "suu = _moments(R[l], X[l], U[l], kl, M, bb)",
             "suu = _moments(np.ones_like(R[l]), X[l], U[l], kl, M, bb)",
             targets=("monotone_improvement",), tests=("tests/search/test_batched.py",)),
    Mutation("theta_prime_for_bar", "the population update theta_bar is replaced by theta'",
             "envs/lqg_truth.py",
             "return np.linalg.solve(A, m.q_u_phi)", "return np.asarray(behaviour, dtype=float)",
             targets=("lemma2_rate", "monotone_improvement"), tests=("tests/envs/test_lqg_truth.py",)),
    # the information criterion and its weights: a penalty off by one parameter shifts every
    # candidate alike (no ranking can see it), so verify checks eq. 12's value, not a choice
    Mutation("ic_penalty_plus_one", "the IC penalty counts one parameter more: (m + 1)/2 ln n",
             "selection/criteria.py",
             "out = fit - 0.5 * m * math.log(n)", "out = fit - 0.5 * (m + 1) * math.log(n)",
             targets=("theorem2_laplace",), tests=("tests/selection/test_criteria.py",)),
    Mutation("ic_weights_sum_to_one", "the normalised IC weights sum to 1 instead of n (mean 1)",
             "selection/criteria.py",
             "return np.asarray(n, dtype=float) / ws", "return 1.0 / ws",
             targets=("theorem2_laplace",), tests=("tests/selection/test_criteria.py",)),
    Mutation("q_discount_squared", "Q^beta is discounted by beta^2 per step instead of beta",
             "returns.py",
             "q = lfilter([1.0], [1.0, -beta], r[..., ::-1], axis=-1)[..., ::-1]",
             "q = lfilter([1.0], [1.0, -beta * beta], r[..., ::-1], axis=-1)[..., ::-1]",
             targets=("theorem2_laplace",), tests=("tests/test_returns.py",)),
    Mutation("q_discount_off_by_one", "Q^beta weights r_j by beta^(j-i+1) instead of beta^(j-i)",
             "returns.py",
             "q = lfilter([1.0], [1.0, -beta], r[..., ::-1], axis=-1)[..., ::-1]",
             "q = beta * lfilter([1.0], [1.0, -beta], r[..., ::-1], axis=-1)[..., ::-1]",
             targets=("theorem2_laplace",), tests=("tests/test_returns.py",)),
)


@dataclass(frozen=True)
class MutationResult(Record):
    """What caught one mutation."""

    name: str
    what: str
    targets: tuple
    failed_checks: tuple  #: checks whose library part stopped passing
    failed_figures: tuple  #: "check: the figures that decide it" for each failed check
    moved_verdicts: tuple  #: "claim: before -> after"
    caught_by_verify: bool
    caught_by_targets: bool  #: every target check failed (True if there are none)
    tests: tuple
    tests_failed: bool | None  #: pytest exited 1; None if the tests were not run or pytest erred
    tests_summary: str
    caught: bool  #: a check of verify failed, or pytest exited 1 (tests failed)
    seconds: float
    errors: tuple = ()  #: the harness's own failures (verify crashed, pytest exited 2-5): never a catch


def apply_mutation(root: Path, mutation: Mutation) -> None:
    """Apply ``mutation`` to the package copy under ``root`` (the folder holding ``wlps``)."""
    f = Path(root) / "wlps" / mutation.path
    text = f.read_text()
    found = text.count(mutation.old)
    if found != mutation.count:
        raise ValueError(f"mutation {mutation.name!r}: expected {mutation.count} occurrence(s) of its text in "
                         f"{mutation.path}, found {found}; update the mutation to the library's code.")
    f.write_text(text.replace(mutation.old, mutation.new))


_VERIFY = """
import json, sys
from wlps.experiments.verify import VerifyConfig, run_verify
from wlps.store import to_jsonable
import wlps
assert wlps.__file__.startswith(sys.argv[1]), wlps.__file__
r = run_verify(VerifyConfig.quick(seed=int(sys.argv[2])))  # a crash exits 1: the harness reports it
d = r.to_dict()["checks"]
print(json.dumps({"passed": {k: v.passed for k, v in r.checks.items()}, "verdicts": dict(r.verdicts),
                  "failed": to_jsonable({k: v for k, v in d.items() if not v["passed"]})}))
"""

#: pytest's exit codes: only 1 says that tests ran and failed.
PYTEST_EXIT = {0: "all passed", 1: "tests failed", 2: "interrupted", 3: "internal error", 4: "usage error",
               5: "no tests collected"}


def require_checkout(mutations=MUTATIONS) -> None:
    """Raise :class:`~wlps.ParameterError` unless the test files of ``mutations`` and pytest are
    there: a mutation is caught by a test only in a source checkout, where ``tests/`` stands
    next to ``src/wlps`` (an installed wheel has no tests, and pytest would exit 4, not 1)."""
    import importlib.util

    from ..._validation import ParameterError

    missing = sorted({t for m in mutations for t in m.tests if not (REPO / t).is_file()})
    if missing or importlib.util.find_spec("pytest") is None:
        what = f"its test files ({missing[0]} is not in {REPO})" if missing else "pytest"
        raise ParameterError(f"--mutations needs a source checkout with {what}: run it from a git clone "
                             f"installed with pip install -e '.[test]'.")


def verify_outcome(done) -> tuple[dict, str | None]:
    """``(check name -> passed, None)`` from the quick verify's completed process, or ``({}, error)``
    when it crashed: a crash is the harness's error, never a failed check."""
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        return {}, f"verify crashed (exit {done.returncode}): {_last_line(done.stderr)}"
    return json.loads(lines[-1])["passed"], None


def tests_outcome(done) -> tuple[bool | None, str, str | None]:
    """``(tests_failed, summary, error)`` from pytest's completed process: exit 1 is a failed
    test (a catch), exit 0 none; any other exit (2 interrupted, 3 internal error, 4 usage error
    such as a missing test path, 5 nothing collected) is the harness's error, not a verdict."""
    counts = [ln.strip(" =") for ln in done.stdout.splitlines() if re.search(r"\b\d+ (failed|passed|errors?)\b", ln)]
    summary = counts[-1] if counts else (done.stdout.strip() or done.stderr.strip())[-200:]
    if done.returncode in (0, 1):
        return done.returncode == 1, summary, None
    return None, summary, (f"pytest exited {done.returncode} ({PYTEST_EXIT.get(done.returncode, 'unknown')}): "
                           f"{_last_line(done.stdout + done.stderr)}")


def _last_line(text: str) -> str:
    return (text.strip().splitlines() or ["no output"])[-1][:300]


def _baseline_verdicts(env, seed: int = 0) -> dict:
    """The verdicts of the unmutated library; it must pass every check (else a failed check
    would say nothing about a mutation)."""
    out = subprocess.run([sys.executable, "-c", _VERIFY, str(PACKAGE.parent), str(seed)], capture_output=True,
                         text=True, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"verify crashed on the unmutated library: {_last_line(out.stderr)}")
    data = json.loads(out.stdout.strip().splitlines()[-1])
    failing = sorted(k for k, ok in data["passed"].items() if not ok)
    if failing:
        raise RuntimeError(f"the unmutated library fails the checks {failing} at seed {seed}; a mutation "
                           f"could not be told apart from that.")
    return data["verdicts"]


def run_mutation(mutation: Mutation, workdir: Path, *, baseline: dict | None = None, run_tests: bool = True,
                 seed: int = 0, timeout: float = 900.0) -> MutationResult:
    """Copy the package to ``workdir``, plant ``mutation``, and run the quick verify (at ``seed``)
    and the mutation's test files against the copy. ``baseline`` is the verdict map of the
    unmutated library (for ``moved_verdicts``)."""
    from ...verify_report import check_headline  # the unmutated report reads the mutated figures

    import time

    t0 = time.perf_counter()
    workdir = Path(workdir)
    src = workdir / "src"
    if src.exists():
        shutil.rmtree(src)
    # the same path every time, mtimes kept: numba's cache of an unmutated kernel stays valid
    shutil.copytree(PACKAGE, src / "wlps", ignore=shutil.ignore_patterns("__pycache__"))
    apply_mutation(src, mutation)
    env = {**os.environ, "PYTHONPATH": str(src), "NUMBA_CACHE_DIR": str(workdir / "numba-cache"),
           "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", _VERIFY, str(src), str(seed)], capture_output=True, text=True,
                         env=env, timeout=timeout)
    errors, failed, figures, moved = [], (), (), ()
    by_check, error = verify_outcome(out)
    if error:
        errors.append(error)
    else:
        data = json.loads(out.stdout.strip().splitlines()[-1])
        failed = tuple(k for k, ok in by_check.items() if not ok)
        figures = tuple(f"{k}: {check_headline(k, v)}" for k, v in data["failed"].items())
        base = baseline or {}
        moved = tuple(f"{k}: {base[k]} -> {v}" for k, v in data["verdicts"].items() if k in base and base[k] != v)
    caught_verify = bool(failed)
    caught_targets = bool(by_check) and all(not by_check.get(t, False) for t in mutation.targets)
    tests_failed, summary = None, ""
    if run_tests and mutation.tests:
        # -o addopts=: the project's own -q would make this -qq, which drops the pass/fail counts
        res = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-o", "addopts=", "-p", "no:cacheprovider",
                              *[str(REPO / t) for t in mutation.tests]],
                             capture_output=True, text=True, env=env, cwd=str(workdir), timeout=timeout)
        tests_failed, summary, error = tests_outcome(res)
        if error:
            errors.append(error)
    return MutationResult(
        name=mutation.name, what=mutation.what, targets=mutation.targets, failed_checks=failed,
        failed_figures=figures, moved_verdicts=moved, caught_by_verify=caught_verify, caught_by_targets=caught_targets,
        tests=mutation.tests, tests_failed=tests_failed, tests_summary=summary,
        caught=bool(caught_verify or tests_failed is True), seconds=time.perf_counter() - t0, errors=tuple(errors),
    )


def mutations_markdown(results) -> str:
    """The mutation report as a markdown table."""
    lines = ["| mutation | what | checks that failed | its target checks caught it | tests | caught |",
             "|---|---|---|---|---|---|"]
    for r in results:
        tgt = ", ".join(r.targets) if r.targets else "(none claim it)"
        tests = ("not run" if r.tests_failed is None else ("**fail**" if r.tests_failed else "pass")) + \
            f" ({', '.join(Path(t).name for t in r.tests)})"
        caught = "yes" if r.caught else "**NO**"
        if r.errors:
            caught += " (harness error: " + "; ".join(r.errors).replace("|", "\\|") + ")"
        lines.append(f"| {r.name} | {r.what} | {', '.join(r.failed_checks) or 'none'} | "
                     f"{tgt}: {'yes' if r.caught_by_targets else '**no**'} | {tests} | {caught} |")
    return "\n".join(lines) + "\n"


def mutation_rows(results) -> list[tuple[str, str, str]]:
    """``(mutation, caught by, how)`` per result: the checks that failed and the figures that
    moved out of their tolerance (or the error that stopped verify), then the failing tests."""
    rows = []
    for r in results:
        by, how = [], []
        if r.caught_by_verify:
            by.append("verify: " + ", ".join(r.failed_checks))
            how.extend(r.failed_figures)
        if r.tests_failed:
            by.append("tests: " + ", ".join(Path(t).name for t in r.tests))
            how.append(f"pytest: {r.tests_summary}")
        for e in r.errors:  # the harness's failure: reported, never counted as a catch
            how.append(f"HARNESS ERROR: {e}")
        rows.append((r.name, "; ".join(by) or "NOTHING", "; ".join(how) or "-"))
    return rows


def run_all(names=(), *, seed: int = 0, progress=None, run_tests: bool = True) -> tuple:
    """Run the mutations named in ``names`` (all if empty), each on its own copy of the package;
    ``progress``, if given, is called with 1 after each. Returns their :class:`MutationResult`."""
    unknown = sorted(set(names) - {m.name for m in MUTATIONS})
    if unknown:
        raise ValueError(f"unknown mutation(s) {unknown}; the list is {[m.name for m in MUTATIONS]}.")
    chosen = [m for m in MUTATIONS if not names or m.name in names]
    if run_tests:
        require_checkout(chosen)
    results = []
    with tempfile.TemporaryDirectory(prefix="wlps-mutations-") as tmp:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
        base = _baseline_verdicts(env, seed)
        for m in chosen:
            results.append(run_mutation(m, Path(tmp), baseline=base, run_tests=run_tests, seed=seed))
            if progress is not None:
                progress(1)
    return tuple(results)


def main(argv=None) -> int:
    results = run_all(list(argv if argv is not None else sys.argv[1:]))
    for r in results:
        print(f"{r.name}: verify {'caught' if r.caught_by_verify else 'missed'} {list(r.failed_checks)}, "
              f"tests {'failed' if r.tests_failed else 'passed'} ({r.seconds:.0f} s)")
    print(mutations_markdown(results))
    return 0 if all(r.caught and not r.errors for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
