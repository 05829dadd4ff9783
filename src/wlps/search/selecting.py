r"""Algorithm 2 of the paper: WLPS with model selection, for any environment and any models.

Reading (a), the paper's text (:class:`SelectingWLPS`)::

    1. sample {x_1:n, u_1:n} with the current policy                  (Algorithm 2, step 1)
    2. for every model M_j: theta_j = root of sum_i Q_i psi = 0       (eq. 7)
                            IC_j = sum_i Q_i ln pi_theta_j - m_j/2 ln n  (eq. 12)
    3. j* = argmax_j IC_j; the policy of model j* generates the next sample (step 3)

Reading (b), independent chains (:func:`compare_chains`): every model runs its own search and
the criterion compares the chains, each scored on its own sample.

The candidates are any policy models (different feature maps, sizes, families); a criterion is
a name ("ic", "wll", "aic") or a callable of a :class:`~wlps.estimation.WeightedFitResult`.

With ``learner=None`` the winner's fit is the new policy (the paper). With a ``learner`` (for
example :class:`~wlps.search.proximal.ProximalWLPS`) the criterion still scores every candidate
with the paper's ``Q^beta`` fits on the batch, and the selected model is then updated by the
learner's own rule; when the selection changes model, the current policy is carried into the
new model by :func:`transfer_params` and a new learner starts from there. A learner that
averages its iterates (``ProximalWLPS``) continues the run's average: the previous average is
carried by the same :func:`transfer_params`, with its count, and the averaging window stays
that of the whole run (:meth:`~wlps.search.proximal.ProximalWLPS.continue_average`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .._validation import (
    Interval,
    InvalidWeightsError,
    NonFiniteError,
    OneOf,
    ParameterError,
    RankDeficientError,
    check,
    check_kwargs,
)
from ..features.maps import as_states, poly_features
from ..linalg import nested_weighted_solve, weighted_solve
from ..selection.criteria import CRITERIA, criterion_from_llf, get_criterion
from ..selection.select import select_model
from .base import PolicySearch, SearchResult
from .wlps import DiscountedReturns

__all__ = ["SelectingWLPS", "SelectionResult", "compare_chains", "ChainComparison",
           "transfer_params", "project_mean", "chain_scores", "chain_winner",
           "BatchedSelectingWLPS"]

#: What a learner's stop reason means as an error of the selecting search.
_STOP_ERRORS = {"negative_weights": InvalidWeightsError, "ill_conditioned": RankDeficientError,
                "diverged": NonFiniteError}


def project_mean(Phi_from, coef_from, Phi_to):
    """Coefficients on ``Phi_to`` (..., n, g) of the mean actions ``Phi_from @ coef_from``
    ((..., n, f) @ (..., f, d_u)), by least squares with unit weights. Returns
    ``(coef (..., g, d_u), ok (...,))``; the array core of :func:`transfer_params`."""
    mu = np.asarray(Phi_from, dtype=float) @ np.asarray(coef_from, dtype=float)
    coef, ok, _ = weighted_solve(Phi_to, mu, np.ones(np.shape(Phi_to)[:-1]))
    return coef, ok


def transfer_params(from_model, params, to_model, X) -> np.ndarray:
    r"""Parameters of ``to_model`` whose mean action is closest to that of ``from_model``.

    Least squares of the current mean actions ``mu(x_i)`` on ``to_model``'s features over the
    states ``X`` (unweighted): exact whenever the current mean lies in the new model's span
    (nested polynomial models: the coefficients are padded with zeros or, going down, the
    projection keeps the best lower-order fit). A learned Gaussian variance is carried over when
    both models learn it (exploration does not restart at a model switch); otherwise the
    variance of ``to_model`` is its own.

    For softmax policies (:class:`~wlps.policies.softmax.SoftmaxPolicy`) the projected "mean"
    is the logits relative to ``to_model``'s reference action, ``eta_a(x) - eta_ref(x)`` for its
    free actions: the policy itself wherever the logits lie in the new model's span.
    """
    design = lambda m: m.features.transform(as_states(X, getattr(m.features, "d_x", None)))  # noqa: E731
    if hasattr(from_model, "n_actions") != hasattr(to_model, "n_actions") or (
            getattr(from_model, "n_actions", None) != getattr(to_model, "n_actions", None)):
        raise ParameterError(
            f"cannot carry a policy of {from_model!r} into {to_model!r}: the candidates must share "
            "one action space (all Gaussian with one d_u, or all softmax with one n_actions).")
    if hasattr(from_model, "n_actions"):  # softmax: logits relative to the new reference
        T = from_model.split(params)
        Theta = (T - T[:, [to_model.reference]])[:, list(to_model.free_actions)]
    else:
        Theta, _ = from_model.split(params)
    coef, ok = project_mean(design(from_model), Theta, design(to_model))  # (f, d_u or K - 1)
    if not ok:
        raise RankDeficientError(
            f"the states of the batch do not determine {to_model!r}; collect more varied states.")
    new = to_model.initial_params(coef.T.ravel())
    if getattr(from_model, "learn_variance", False) and getattr(to_model, "learn_variance", False):
        new[-to_model.d_u:] = from_model.split(params)[1]
    return new


@dataclass(frozen=True)
class SelectionResult(SearchResult):
    """A :class:`~wlps.search.base.SearchResult` of a selecting search, with what it chose.

    Attributes
    ----------
    model_index : int
        The model of ``params`` (the last winner).
    model : the policy model of ``params``.
    winners : ndarray (n_iter,) of int
        The model chosen at each iteration (-1 where the update failed).
    scores : ndarray (n_iter, n_models)
        The criterion of every candidate on each iteration's batch (-inf: no fit on that
        sample; NaN: the update failed).
    """

    model_index: int = 0
    model: object = None
    winners: np.ndarray = None
    scores: np.ndarray = None

    def params_path(self):
        """The start, then every update: a tuple of arrays (models may differ in size)."""
        if not self.history:
            return (self.params,)
        return (self.history[0].params,) + tuple(h.new_params for h in self.history)


class SelectingWLPS(PolicySearch):
    """WLPS with model selection (Algorithm 2, reading (a): all candidates on the shared sample).

    Parameters
    ----------
    models : sequence of policy models
        The candidates ``M_1..M_K`` (e.g. ``LinearGaussianPolicy(Polynomial(k))``, or feature maps
        of different families).
    start : array_like
        Initial parameters of ``models[initial]``.
    initial : int
        The model that generates the first sample.
    weighting : callable(batch) -> weights, optional
        The weights of eq. 7 that fit and score the candidates; default
        ``DiscountedReturns(beta, reward_offset)`` (``Q_i^beta``).
    beta, reward_offset : float
        Of the default weighting.
    criterion : {"ic", "wll", "aic"} or callable(fit) -> float
        The model-selection criterion (eq. 12 is "ic"); larger is better.
    weights : {"normalized", "raw"}
        For a named criterion: eq. 12 on ``n Q / sum Q`` or literally on ``Q``
        (:mod:`wlps.selection.criteria`).
    negative_weights : {"allow", "solve", "stop"}
        A sample with some ``Q_i < 0``: fit the candidates whose weighted likelihood still has
        a maximum (allow), take the root of eq. 7 whenever it exists (solve), or stop (stop). A
        candidate without a fit drops out of that iteration's selection; with none left the
        search stops.
    learner : callable(model, start, max_iter=...) -> PolicySearch, optional
        None: the winner's weighted MLE is the new policy (the paper). Otherwise the update rule
        of the selected model, e.g. ``functools.partial(ProximalWLPS, kappa=3.5)``; it is
        rebuilt, from the transferred policy (and, if it has ``continue_average``, the
        transferred iterate average), whenever the selection changes model.
    select_every : int >= 1
        Choose the model every ``select_every`` iterations, by the criterion summed over the
        ``select_every`` batches since the last choice (1: every iteration on its own batch, the
        paper). Every candidate is fitted and scored on every batch; in between choices the
        current model is kept. Summing is the log posterior of the model given all the window's
        batches (each batch with its own parameter, as each WLPS fit has its own limit
        theta_bar); it averages the noise of the per-batch criterion down without changing its
        fit/penalty balance.
    max_iter, tol : see :class:`~wlps.search.base.PolicySearch`.

    Notes
    -----
    ``ask()`` returns the current policy (a bound model), not a parameter vector, since the
    candidates' parameters have different sizes; samplers such as
    :class:`~wlps.envs.lqg.LQGSampler` and :func:`~wlps.rollout.rollout` take it directly.
    """

    def __init__(self, models, start, *, initial: int = 0, weighting=None, beta: float = 0.99,
                 reward_offset: float = 0.0, criterion="ic", weights: str = "normalized",
                 negative_weights: str = "allow", learner=None, select_every: int = 1,
                 names=None, max_iter: int = 200, tol: float = 0.0, **kwargs):
        check_kwargs("SelectingWLPS", kwargs, [])
        self.models = tuple(models)
        if not self.models:
            raise ParameterError("models must hold at least one candidate policy model; got none.")
        check("initial", initial, Interval(0, len(self.models) - 1, integer=True),
              f"Pass the index of the starting model among the {len(self.models)} candidates.")
        super().__init__(self.models[initial], start, max_iter=max_iter, tol=tol)
        check("negative_weights", negative_weights, OneOf(("allow", "solve", "stop")))
        check("weights", weights, OneOf(("normalized", "raw")))
        check("select_every", select_every, Interval(1, None, integer=True))
        if not callable(criterion):
            check("criterion", criterion, OneOf(tuple(CRITERIA)))
            criterion = functools.partial(get_criterion(criterion), weights=weights)
        if learner is not None and not callable(learner):
            raise ParameterError(
                "learner must be None (the paper's update) or a callable (model, start, max_iter=...) "
                "-> PolicySearch, e.g. functools.partial(ProximalWLPS, kappa=3.5)."
            )
        self.weighting = weighting if weighting is not None else DiscountedReturns(beta, reward_offset)
        self.criterion = criterion
        self.negative_weights = negative_weights
        # "stop" is checked on the weights before any fit; the fits themselves then see none
        self._mle_negative = "raise" if negative_weights == "stop" else negative_weights
        self.learner = learner
        self.select_every = select_every
        self.names = names
        self.current = initial
        self._learner = None if learner is None else learner(self.model, self._params, max_iter=max_iter)
        self._winners: list[int] = []
        self._scores: list[np.ndarray] = []
        self._window = np.zeros(len(self.models))

    # ------------------------------------------------------------------ ask/tell
    def ask(self):
        """The policy that generates the next sample: the current model bound to its parameters."""
        return self.model.bind(self._params)

    def _select(self, batch, Q):
        """Step 2 of Algorithm 2: fit every candidate to the batch (eq. 7), score it (eq. 12)."""
        return select_model(self.models, batch.X, batch.U, Q, self.criterion, names=self.names,
                            negative_weights=self._mle_negative, on_error="skip")

    def update(self, params, batch):
        Q = np.asarray(self.weighting(batch), dtype=float)             # Q_i^beta, eq. 7
        if self.negative_weights == "stop" and Q.min() < 0:
            raise InvalidWeightsError(
                f"{int((Q < 0).sum())} of {Q.size} weights are negative (negative_weights='stop'); "
                "raise reward_offset or use negative_weights='allow'."
            )
        t = len(self._history)
        try:
            table = self._select(batch, Q)                            # eq. 7 and eq. 12, all models
            scores = table.scores
        except (RankDeficientError, NonFiniteError):
            if Q.min() < 0:  # no candidate has a maximum: the weights are what failed
                raise InvalidWeightsError(
                    "no candidate's weighted likelihood has a maximum on this sample (some "
                    "weights are negative); raise reward_offset.") from None
            raise
        self._window = self._window + scores                           # log posterior of the window
        if (t + 1) % self.select_every == 0:
            best = int(np.argmax(self._window))                        # Algorithm 2, step 3
            self._window = np.zeros(len(self.models))
        else:
            best = self.current
        fit = table.fits[best]
        if fit is None:
            raise InvalidWeightsError(table.errors[best]) if Q.min() < 0 else RankDeficientError(
                table.errors[best])
        stats = {"q_mean": float(Q.mean()), "q_min": float(Q.min()), "n_negative": int((Q < 0).sum()),
                 "n_eff": fit.n_eff, "winner": int(best), "scores": scores.tolist(),
                 "llf": fit.llf, "weight_sum": fit.weight_sum, "nobs": fit.nobs}
        if self.learner is None:
            new = np.array(fit.params)                                 # the winner's root of eq. 7
        else:
            if best != self.current:                                   # carry the policy over
                old, to = self._learner, self.models[best]
                start = transfer_params(self.model, params, to, batch.X)
                self._learner = self.learner(to, start, max_iter=self.max_iter - t)
                if hasattr(self._learner, "continue_average"):         # and its iterate average
                    count = old.n_averaged
                    avg = transfer_params(self.model, old.averaged_params, to, batch.X) if count else start
                    self._learner.continue_average(avg, count, done=t)
            rec = self._learner.tell(batch)                            # the learner's own rule
            if self._learner.stop_reason in _STOP_ERRORS:
                raise _STOP_ERRORS[self._learner.stop_reason](
                    rec.info.get("error", f"the learner stopped: {self._learner.stop_reason}"))
            new = np.asarray(self._learner.ask(), dtype=float)        # it samples with its iterate
            stats.update({f"learner_{k}": v for k, v in rec.info.items()
                          if isinstance(v, (int, float))})
        self.current = int(best)
        self.model = self.models[best]
        self._winners.append(int(best))
        self._scores.append(scores)
        return new, stats

    def _failed(self, batch, error) -> dict:
        self._winners.append(-1)
        self._scores.append(np.full(len(self.models), np.nan))
        return super()._failed(batch, error)

    def weight_stats(self, batch):
        Q = np.asarray(self.weighting(batch), dtype=float)
        return {"q_mean": float(Q.mean()), "q_min": float(Q.min()), "n_negative": int((Q < 0).sum())}

    def _converged(self, old, new) -> bool:
        return old.shape == new.shape and super()._converged(old, new)

    @property
    def estimate(self) -> np.ndarray:
        """The reported parameters of the current model (the learner's, e.g. averaged)."""
        if self._learner is None:
            return self._params.copy()
        return np.asarray(self._learner.result().params, dtype=float)

    def result(self) -> SelectionResult:
        r = super().result()
        return SelectionResult(self.estimate, r.history, r.stop_reason, r.n_iter,
                               model_index=self.current, model=self.model,
                               winners=np.array(self._winners, dtype=np.int64),
                               scores=(np.array(self._scores) if self._scores
                                       else np.empty((0, len(self.models)))))


# ---------------------------------------------------------------------- reading (b)
def chain_scores(llf, n_params, nobs, weight_sum, alive, criterion: str = "ic",
                 weights: str = "normalized") -> np.ndarray:
    """Reading (b) on arrays: the criterion of each chain on its own sample.

    ``llf``, ``weight_sum``, ``alive`` (..., C): each chain's raw weighted log-likelihood of its
    own ``Q^beta`` fit on its own sample, ``sum Q`` and whether it is still running;
    ``n_params`` (C,). Returns (..., C) scores, ``-inf`` for a stopped chain. The winner is
    :func:`chain_winner` of them.
    """
    alive = np.asarray(alive, dtype=bool)
    score = criterion_from_llf(criterion, np.where(alive, llf, 0.0), np.asarray(n_params), nobs,
                               np.where(alive, weight_sum, 1.0), weights)
    return np.where(alive, score, -np.inf)


def chain_winner(scores) -> np.ndarray:
    """The best chain per leading index, -1 where some chain has stopped (score ``-inf``): the
    comparison would no longer be over all candidates."""
    scores = np.asarray(scores, dtype=float)
    return np.where(np.isfinite(scores).all(axis=-1), np.argmax(scores, axis=-1), -1)


@dataclass(frozen=True)
class ChainComparison:
    """Reading (b): the criterion of every chain at every iteration, and the winner."""

    scores: np.ndarray  # (n_iter, C), -inf for a stopped chain
    winners: np.ndarray  # (n_iter,), -1 once a chain has stopped
    final: int  # the winner at the last iteration (-1 if a chain stopped)


def compare_chains(results, criterion: str = "ic", weights: str = "normalized") -> ChainComparison:
    """Algorithm 2, reading (b): compare independent chains, each scored on its own sample.

    Parameters
    ----------
    results : sequence of SelectionResult
        One single-model :class:`SelectingWLPS` run per candidate (it records, every iteration,
        the weighted log-likelihood of its model's ``Q^beta`` fit on its own sample).
    criterion : {"ic", "wll", "aic"}
    weights : {"normalized", "raw"}
    """
    results = list(results)
    if not results:
        raise ParameterError("results must hold one run per candidate model; got none.")
    check("criterion", criterion, OneOf(tuple(CRITERIA)))
    n_iter = max(r.n_iter for r in results)
    C = len(results)
    llf, wsum, alive = np.zeros((n_iter, C)), np.ones((n_iter, C)), np.zeros((n_iter, C), bool)
    nobs = None
    for j, r in enumerate(results):
        for t, h in enumerate(r.history):
            if "llf" in h.info:
                llf[t, j], wsum[t, j], alive[t, j] = h.info["llf"], h.info["weight_sum"], True
                nobs = h.info["nobs"] if nobs is None else nobs
                if h.info["nobs"] != nobs:
                    raise ParameterError("the chains must use samples of one size n to be compared.")
    m = np.array([r.model.n_params for r in results])
    if nobs is None:
        return ChainComparison(np.full((n_iter, C), -np.inf), np.full(n_iter, -1), -1)
    scores = chain_scores(llf, m, nobs, wsum, alive, criterion, weights)
    winners = chain_winner(scores)
    return ChainComparison(scores, winners, int(winners[-1]) if n_iter else -1)


# ------------------------------------------------------------- the batched accelerator
class BatchedSelectingWLPS:
    """:class:`SelectingWLPS` on ``B`` independent LQG trials at once: nested polynomial models
    of one scalar state and action, ``Q^beta`` weights, the paper's learner (``learner=None``) or
    the proximal one (``learner="proximal"``, :class:`~wlps.search.proximal.ProximalWLPS`).

    The same computation as the per-trial search through the same primitives
    (:func:`~wlps.linalg.weighted_solve`, :func:`~wlps.features.maps.poly_features`,
    :func:`~wlps.selection.criteria.criterion_from_llf`,
    :func:`~wlps.search.proximal.proximal_update`), vectorised over trials; the tests run both.
    Batched-method protocol: ``propose() -> coef (B, 1, K+1)``, ``update(X, U, R, alive) -> ok``,
    ``estimate() -> (B, K+1)`` (coefficients padded with zeros to the largest order).

    Records per iteration: ``winners`` (index into ``orders``, -1 once stopped), ``llf`` and
    ``qsum`` of the current model's ``Q^beta`` fit (what reading (b) compares), ``qmin``.
    """

    episodes = 1
    action_noise = True

    def __init__(self, start, orders, *, n_iter: int, beta: float = 0.99, offset: float = 0.0,
                 variance: float = 0.5, criterion: str = "ic", weights: str = "normalized",
                 negative_weights: str = "allow", learner=None, select_every: int = 1,
                 kappa: float | None = None, lam: float | None = None,
                 average_from: float | None = None):
        from ..policies.linear_gaussian import gaussian_log_prob
        from .proximal import RECOMMENDED, averaging_start
        from .weightings import Advantages

        check("criterion", criterion, OneOf(tuple(CRITERIA)))
        check("negative_weights", negative_weights, OneOf(("allow", "solve", "stop")))
        check("learner", learner, OneOf((None, "proximal")))
        check("select_every", select_every, Interval(1, None, integer=True))
        self.orders = np.asarray(orders, dtype=np.int64)
        K = int(self.orders.max())
        start = np.asarray(start, dtype=float)
        self.theta = np.zeros((start.shape[0], K + 1))
        self.theta[:, : start.shape[1]] = start
        B = self.theta.shape[0]
        self.cur = np.zeros(B, dtype=np.int64)  # index into orders; start in orders[0]
        self.n_iter, self.beta, self.offset, self.var = n_iter, beta, offset, variance
        self.criterion, self.weights, self.negative = criterion, weights, negative_weights
        self.learner, self.select_every = learner, select_every
        self.window = np.zeros((len(self.orders), start.shape[0]))
        self._log_prob = gaussian_log_prob
        self.t = 0
        self.winners, self.llf, self.qsum, self.qmin = [], [], [], []
        if learner == "proximal":
            self.kappa = RECOMMENDED["kappa"] if kappa is None else float(kappa)
            self.average_from = RECOMMENDED["average_from"] if average_from is None else average_from
            self.adv = Advantages(beta, RECOMMENDED["lam"] if lam is None else lam)
            self.has_ref = np.zeros(B, dtype=bool)
            self.ref_Phi = None
            self.ref_scale = np.ones(B)
            self.steps = np.zeros(B, dtype=np.int64)  # updates of the run, across switches
            self.avg_start = averaging_start(n_iter, self.average_from)
            self.avg_sum = np.zeros_like(self.theta)
            self.avg_count = np.zeros(B, dtype=np.int64)

    def propose(self):
        return self.theta[:, None, :]

    def _fits(self, Phi, U, Q):
        """Fit every order on every trial (eq. 7) and score it
        (eq. 12), as :func:`~wlps.selection.select_model` does on one trial. Returns theta
        (C, B, K+1), llf (C, B), score (C, B) (-inf: no fit)."""
        B, n = U.shape
        K = Phi.shape[-1] - 1
        theta = np.zeros((len(self.orders), B, K + 1))
        llf = np.zeros((len(self.orders), B))
        score = np.full((len(self.orders), B), -np.inf)
        qs = Q.sum(axis=-1)
        neg = "allow" if self.negative == "stop" else self.negative
        sols = nested_weighted_solve(Phi, U, Q, [int(k) + 1 for k in self.orders],
                                     negative=neg)                                  # eq. 7
        for c, (th, ok, _) in enumerate(sols):
            k = int(self.orders[c])
            th = np.where(ok[:, None], th, 0.0)
            E = U - (Phi[..., : k + 1] @ th[..., None])[..., 0]
            ll = np.einsum("bn,bn->b", Q, self._log_prob(E[..., None], self.var))
            good = ok & np.isfinite(ll)
            theta[c, :, : k + 1] = th
            llf[c] = np.where(good, ll, 0.0)
            s = criterion_from_llf(self.criterion, llf[c], k + 1, n,                # eq. 12
                                   np.where(qs > 0, qs, 1.0), self.weights)
            score[c] = np.where(good & (qs > 0), s, -np.inf)
        return theta, llf, score

    def update(self, X, U, R, alive):
        from ..returns import discounted_returns

        B, n = X.shape
        K = self.theta.shape[1] - 1
        Phi = poly_features(X, K)
        Q = discounted_returns(R + self.offset, self.beta)                          # eq. 7
        alive = np.asarray(alive, dtype=bool).copy()
        if self.negative == "stop":
            alive &= Q.min(axis=-1) >= 0
        theta, llf, score = self._fits(Phi, U, Q)
        self.window = self.window + score                           # log posterior of the window
        if (self.t + 1) % self.select_every == 0:
            best = np.argmax(self.window, axis=0)                                  # step 3
            self.window = np.zeros_like(self.window)
        else:
            best = self.cur
        alive &= np.isfinite(score[best, np.arange(B)])
        if self.learner is None:
            new = theta[best, np.arange(B)]
            ok = alive
        else:
            new, ok = self._proximal(X, U, R, Phi, best, alive)
        self.theta = np.where(ok[:, None], new, self.theta)
        self.cur = np.where(ok, best, self.cur)
        self.winners.append(np.where(ok, best, -1))
        self.llf.append(np.where(ok, llf[best, np.arange(B)], 0.0))
        self.qsum.append(Q.sum(axis=-1))
        self.qmin.append(Q.min(axis=-1))
        self.t += 1
        return ok

    def _proximal(self, X, U, R, Phi, best, alive):
        from .proximal import proximal_update, weight_scale

        B = X.shape[0]
        theta = self.theta.copy()
        switch = alive & (best != self.cur)
        for kc, kb in {(int(self.cur[b]), int(best[b])) for b in np.flatnonzero(switch)}:
            # carry the policy into the new model: transfer_params, for every trial of this switch
            g = np.flatnonzero(switch & (self.cur == kc) & (best == kb))
            oc, ob = int(self.orders[kc]), int(self.orders[kb])
            coef, ok = project_mean(Phi[g, :, : oc + 1], theta[g, : oc + 1, None], Phi[g, :, : ob + 1])
            theta[g] = 0.0
            theta[g, : ob + 1] = np.where(ok[:, None], coef[..., 0], 0.0)
            alive[g] &= ok
            # and the iterate average, with its count (ProximalWLPS.continue_average)
            cnt = self.avg_count[g]
            avg = self.avg_sum[g, : oc + 1] / np.maximum(cnt, 1)[:, None]
            coef, _ = project_mean(Phi[g, :, : oc + 1], avg[..., None], Phi[g, :, : ob + 1])
            self.avg_sum[g] = 0.0
            self.avg_sum[g, : ob + 1] = np.where(ok[:, None], cnt[:, None] * coef[..., 0], 0.0)
        self.has_ref &= ~switch
        A = self.adv.from_arrays(X[..., None], R)
        scale_now = weight_scale(A)
        Pref = Phi if self.ref_Phi is None else np.where(self.has_ref[:, None, None], self.ref_Phi, Phi)
        scale = np.where(self.has_ref, self.ref_scale, scale_now)
        new = theta.copy()
        ok = alive.copy()
        for c in np.unique(best[alive]):
            g = np.flatnonzero(alive & (best == c))
            k = int(self.orders[c])
            P = Pref[g, :, : k + 1]
            mean_ref = P @ theta[g, : k + 1, None]
            th, okg, _, _ = proximal_update(Phi[g, :, : k + 1], U[g, :, None], A[g], P, mean_ref,
                                            scale[g], self.kappa)
            new[g, : k + 1] = np.where(okg[:, None], th[..., 0], theta[g, : k + 1])
            ok[g] &= okg
        self.ref_Phi = Phi
        self.ref_scale = scale_now
        self.has_ref = self.has_ref | ok
        self.steps = self.steps + ok
        avg = ok & (self.steps >= self.avg_start)
        self.avg_sum = np.where(avg[:, None], self.avg_sum + new, self.avg_sum)
        self.avg_count = self.avg_count + avg
        return new, ok

    def estimate(self):
        if self.learner is None:
            return self.theta.copy()
        cnt = np.maximum(self.avg_count, 1)[:, None]
        return np.where(self.avg_count[:, None] > 0, self.avg_sum / cnt, self.theta)
