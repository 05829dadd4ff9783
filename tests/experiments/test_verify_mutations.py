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
    """Issue 12's list: lag sign, zero bandwidth, uniform kernel, sqrt(w) scores, w in the fisher
    meat, Q over the past, no noise in the truth, doubled kernel IC penalty, unit kernel weights,
    theta' for theta_bar; every target is a check."""
    from wlps.experiments.verify import CHECKS

    assert {m.name for m in MU.MUTATIONS} == {
        "lag_sign", "zero_bandwidth", "uniform_kernel", "sqrt_w_scores", "fisher_meat_w", "q_past",
        "truth_no_noise", "kernel_ic_penalty", "kernel_unit_weights", "theta_prime_for_bar"}
    for m in MU.MUTATIONS:
        assert set(m.targets) <= set(CHECKS) and m.tests


@pytest.mark.skipif(not RUN, reason="slow (about 5 minutes): set WLPS_MUTATIONS=1 to run the planted bugs")
@pytest.mark.parametrize("mutation", MU.MUTATIONS, ids=lambda m: m.name)
def test_every_planted_bug_is_caught(mutation, tmp_path_factory):
    res = MU.run_mutation(mutation, tmp_path_factory.mktemp(mutation.name))
    assert res.caught, res
    assert res.caught_by_targets, res  # a check that claims the mutated code catches it
