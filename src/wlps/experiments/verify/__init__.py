r"""The paper's theory as executable checks on its LQG (``wlps verify``).

One module per check, each with a frozen config (``...Config``), a frozen result
(``...Result``, ``to_dict()`` as written to ``verify.json``) and ``run(setting, config)``. Every
target is closed-form truth from :mod:`wlps.envs.lqg_truth` (and, for the lag task of
``lemma3_coverage``, 0 by symmetry), never a stored number.

Each result carries two kinds of outcome, kept apart:

``passed``
    The library computes the check's part correctly (a closed-form target met within its
    standard error). A failure is a bug; ``wlps verify`` exits 1.
``claims``
    One :class:`Claim` per statement of the paper the check tests: the statement quoted with
    its section, the figure that decides it with its standard error and target, and the
    verdict ``holds``, ``holds in part`` (with the condition) or ``refuted``. A refuted claim
    is a finding about the paper, not a failure of the library.

The checks:

:mod:`~wlps.experiments.verify.lemma2_rate`
    At a fixed behaviour policy, the WLPS estimate :math:`\hat\theta_n` (eq. 7) tends to
    :math:`\bar\theta_n`, the root of the closed-form expected estimating function of a
    length-n sequence (``wlps_root(..., horizon=n)``); the log-log slope of the RMSE against n
    is about -1/2 (Lemmas 2-3). Far from the fixed point it lands on :math:`\bar\theta`, many
    SEs from :math:`\theta'` (where the unweighted MLE, its control, lands).
:mod:`~wlps.experiments.verify.lemma3_coverage`
    Wald intervals from the default sandwich of :func:`wlps.estimation.weighted_mle` results
    (Lemma 3) cover :math:`\bar\theta_n` at the nominal rate, within a binomial tolerance, and
    the sandwich sd matches the Monte Carlo sd; in a second task, where the scores are serially
    correlated (the lag task, an LQR with an oscillating state), the sandwich covers and HC0,
    without the lag terms of Sigma, does not.
:mod:`~wlps.experiments.verify.theorem1_emps`
    WLPS and EMPS (eq. 4) on the same samples, as beta -> 1 at large n (Theorem 1), including
    the normalised steps that make the comparison non-trivial.
:mod:`~wlps.experiments.verify.theorem2_laplace`
    The log marginal weighted likelihood (eq. 10), integrated numerically, against
    :math:`L(\hat\theta) - (m/2)\ln n` (Theorem 2), and two variants.
:mod:`~wlps.experiments.verify.monotone_improvement`
    The kernel's first update is the closed-form expected update; the monotone-improvement
    statement read in expectation (the population map: holds outside the band between the
    two optima) and per sampled step (refuted: 35-45 % of steps lower eta).

:mod:`~wlps.experiments.verify.mutations` plants small bugs in a copy of the library and reports
which check (or test file) catches each.

:func:`run_verify` runs them all and returns a :class:`VerifyResult`; it writes nothing (the
CLI, ``wlps verify``, writes ``verify.json``, the report of :mod:`wlps.verify_report` and a
manifest). Shared pieces (the :class:`Setting`, the random streams, the batched fits) are in
:mod:`~wlps.experiments.verify.shared`. All replications of a setting are simulated at once
(``LQGTask.rollout`` on a (B, 2n+1) noise block); the batched checks fit them with
:func:`wlps.linalg.weighted_solve`.
"""

from .lemma2_rate import Lemma2Config, Lemma2Result
from .lemma3_coverage import Lemma3Config, Lemma3Result
from .monotone_improvement import MonotoneConfig, MonotoneResult
from .shared import HOLDS, HOLDS_IN_PART, REFUTED, VERDICTS, Claim, Setting
from .suite import CHECKS, VerifyConfig, VerifyResult, run_verify
from .theorem1_emps import Theorem1Config, Theorem1Result
from .theorem2_laplace import Theorem2Config, Theorem2Result

__all__ = [
    "CHECKS",
    "HOLDS",
    "HOLDS_IN_PART",
    "REFUTED",
    "VERDICTS",
    "Claim",
    "Lemma2Config",
    "Lemma2Result",
    "Lemma3Config",
    "Lemma3Result",
    "MonotoneConfig",
    "MonotoneResult",
    "Setting",
    "Theorem1Config",
    "Theorem1Result",
    "Theorem2Config",
    "Theorem2Result",
    "VerifyConfig",
    "VerifyResult",
    "run_verify",
]
