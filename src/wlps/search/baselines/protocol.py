"""The one protocol of a batched method, and the per-trial adapter over it.

Every baseline is written once, as a *batched method*: one method running ``B`` independent
trials at once, on arrays with a leading trial axis. :class:`BatchedMethod` declares what it
offers; the benchmarks drive it directly
(:func:`wlps.experiments.bench_learning.run_batched`), and its per-trial
:class:`~wlps.search.base.PolicySearch` class is :class:`BatchedSearch` over the same object
with ``B = 1``. So the math of each method lives in its batched class only.

Array conventions (``B`` trials, ``n`` samples per iteration, ``M`` episodes, ``p`` parameters):

- states ``X`` (B, n) for scalar states or (B, n, d_x); actions ``U`` (B, n) or (B, n, d_u);
  rewards ``R`` (B, n); episode boundaries ``terminated``, ``truncated`` (n,) shared by the
  trials (None: none);
- parameters (B, p) in the layout of the method's policy model.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..._validation import InvalidWeightsError, NonFiniteError, RankDeficientError, ShapeError
from ...features.maps import as_states
from ..base import PolicySearch
from ..weightings import _boundaries

__all__ = ["BatchedMethod", "BatchedSearch", "IterateState", "episode_returns", "trial_scores",
           "trial_arrays", "check_rng", "mean_episode_return"]


@runtime_checkable
class BatchedMethod(Protocol):
    """What every batched method offers (a structural type: no base class to inherit).

    Attributes
    ----------
    episodes : int
        ``M``, parameter vectors (episodes) per iteration: :meth:`propose` returns ``M`` rows.
    action_noise : bool
        True: sample with the policy's Gaussian action noise; False: act with the mean policy
        (the parameter-exploring methods).
    params : ndarray (B, p)
        The current iterate, around which :meth:`propose` samples (a read-only copy).
    info : dict of str -> ndarray (B, ...)
        Statistics of the last update, one entry per trial.
    reason : ndarray (B,) of str
        Why the last update of each trial failed: "" where ``ok``, else a stop reason of
        :data:`~wlps.search.base.STOP_REASONS` ("diverged", "negative_weights", "ill_conditioned").
    """

    episodes: int
    action_noise: bool
    info: dict
    reason: np.ndarray

    def propose(self) -> np.ndarray:
        """The parameters to act with: ``(B, M, p)``, one row per episode.

        Draws the exploration (if any) from each trial's own generator; :meth:`update` reads
        the rows of the last call.
        """

    def update(self, X, U, R, alive, *, terminated=None, truncated=None) -> np.ndarray:
        """Update every trial from its sample of the last :meth:`propose`; return ``ok`` (B,) bool.

        ``ok`` is False where the trial is not ``alive`` (its data are placeholders) or where its
        update is undefined or not finite (see :attr:`reason`); such a trial keeps its state.
        """

    def estimate(self) -> np.ndarray:
        """The reported estimate of every trial, (B, p) (the iterate, or an average of iterates)."""

    @property
    def params(self) -> np.ndarray:
        """The current iterate, (B, p)."""

    def set_params(self, params) -> None:
        """Move every trial's iterate to ``params`` (B, p), keeping the rest of its state."""


def check_rng(rng) -> np.random.Generator:
    """The exploration generator, or a TypeError: randomness is passed, never fetched."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator; got {type(rng).__name__}.")
    return rng


def trial_arrays(X, U):
    """States and actions with explicit feature axes: (B, n[, d]) -> (B, n, d)."""
    X = np.asarray(X, dtype=float)
    U = np.asarray(U, dtype=float)
    if X.ndim == 2:
        X = X[..., None]
    if U.ndim == 2:
        U = U[..., None]
    if X.ndim != 3 or U.shape[:2] != X.shape[:2]:
        raise ShapeError(f"X must be (B, n[, d_x]) and U (B, n[, d_u]) with the same (B, n); "
                         f"got {np.shape(X)} and {np.shape(U)}.")
    return X, U


def trial_scores(model, theta, X, U) -> np.ndarray:
    """``psi_theta_b(x_bi, u_bi)`` of every trial b, (B, n, p): ``model.score`` per trial."""
    X, U = trial_arrays(X, U)
    return np.stack([model.score(theta[b], X[b], U[b]) for b in range(theta.shape[0])])


def episode_returns(rewards, beta: float, ends=None) -> np.ndarray:
    """Discounted return of each episode from its start, ``sum_t beta^t r_t``: (..., M, H) -> (..., M).

    ``ends`` (..., M, H) bool marks episode ends (e.g. :func:`~wlps.search.weightings.segment_ends`
    of a batch's flags): the return of row ``m`` then stops at its first end, the rows after it
    (an autoreset's next episode, acted by the same parameters) left out.
    """
    r = np.asarray(rewards, dtype=float)
    if ends is not None:
        ends = np.asarray(ends, dtype=bool)
        r = np.where(np.cumsum(ends, axis=-1) - ends == 0, r, 0.0)  # up to and with the first end
    return r @ (beta ** np.arange(r.shape[-1]))


def mean_episode_return(rewards, beta: float, ends) -> np.ndarray:
    """Mean discounted return of the episodes of each segment, each from its own start:
    (M, H) -> (M,).

    ``ends`` (M, H) marks episode ends, the segment's last row included (as
    :func:`episode_ends` gives them). The first episode of a segment always counts (up to its
    first end, as :func:`episode_returns`); a later one counts when it ends before the
    segment's last row (one cut there by the segment, not by the env, is left out). So a
    segment of one controller that holds several whole episodes (a task whose episodes end
    early) is scored on all of them, not on its first alone.
    """
    r = np.asarray(rewards, dtype=float)
    ends = np.asarray(ends, dtype=bool).copy()
    M, H = r.shape
    ends[:, -1] = True
    out = np.empty(M)
    for m in range(M):
        stops = np.flatnonzero(ends[m])
        starts = np.concatenate([[0], stops[:-1] + 1])
        t = np.arange(H)
        start_of = starts[np.searchsorted(stops, t)]          # each row's episode start
        disc = r[m] * beta ** (t - start_of)
        rets = np.add.reduceat(disc, starts)
        keep = np.ones(rets.size, dtype=bool)
        keep[1:] = stops[1:] < H - 1                            # whole episodes after the first
        out[m] = rets[keep].mean()
    return out


def episode_ends(n: int, episodes: int, terminated=None, truncated=None):
    """The episode ends of a batch's ``episodes`` equal segments, (episodes, n / episodes), or
    None without flags: for :func:`episode_returns`, whose rows then stop at their first end."""
    from ..weightings import segment_ends

    if terminated is None and truncated is None:
        return None
    return segment_ends(n, terminated, truncated).reshape(episodes, n // episodes)


class IterateState:
    """The state handling shared by batched methods whose state is an iterate ``theta`` (B, p).

    Provides :attr:`params`, :meth:`set_params`, :meth:`estimate` (the iterate) and
    :meth:`_accept`, which commits an update where it is valid and finite and records why not
    elsewhere.
    """

    #: The stop reason of an update that the method's own rule refuses (``valid`` False).
    failure = "diverged"

    def _init_state(self, start):
        theta = np.array(start, dtype=float)
        if theta.ndim != 2:
            raise ShapeError(f"start must be (B, p), one parameter vector per trial; got {theta.shape}.")
        self.theta = theta
        self.info = {}
        self.reason = np.full(theta.shape[0], "", dtype=object)

    @property
    def params(self) -> np.ndarray:
        return self.theta.copy()

    def set_params(self, params) -> None:
        p = np.array(params, dtype=float)
        if p.shape != self.theta.shape:
            raise ShapeError(f"params must have shape {self.theta.shape}; got {p.shape}.")
        self.theta = p

    def estimate(self) -> np.ndarray:
        return self.theta.copy()

    def _accept(self, new, alive, valid=None, failure=None) -> np.ndarray:
        """Keep ``new`` (B, p) where the trial is alive, the update valid and finite; return ok.

        ``failure`` (str or (B,) str) is the stop reason where ``valid`` is False (default
        :attr:`failure`).
        """
        failure = self.failure if failure is None else failure
        finite = np.all(np.isfinite(new), axis=-1)
        valid = np.ones_like(finite) if valid is None else np.asarray(valid, dtype=bool)
        ok = np.asarray(alive, dtype=bool) & valid & finite
        self.reason = np.where(~alive | ok, "", np.where(valid, "diverged", failure)).astype(object)
        self.theta = np.where(ok[:, None], new, self.theta)
        return ok


_ERRORS = {"diverged": NonFiniteError, "negative_weights": InvalidWeightsError,
           "ill_conditioned": RankDeficientError}


class BatchedSearch(PolicySearch):
    """A per-trial :class:`~wlps.search.base.PolicySearch` over a batched method with ``B = 1``.

    ``ask()`` returns the parameter vector (methods with action noise) or the table ``(M, p)``
    of one vector per episode (parameter-exploring methods), drawn once per iteration: asking
    again before ``tell`` returns the same. ``tell(batch)`` passes the batch to the batched
    method; a failed update becomes the stop reason the method reports (its ``hints`` say how
    to fix it). Subclasses build the method in ``_make_method(start (1, p))``.
    """

    hints: dict = {}

    def __init__(self, model, start, *, max_iter: int = 200, tol: float = 0.0):
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        self._method = self._make_method(self._params[None, :])
        self._pending = None

    def _make_method(self, start) -> BatchedMethod:  # pragma: no cover - interface
        raise NotImplementedError

    def _table(self) -> np.ndarray:
        if self._pending is None:
            self._pending = self._method.propose()[0]
        return self._pending

    def ask(self) -> np.ndarray:
        if self._method.action_noise:
            return self._params.copy()
        return self._table().copy()

    def tell(self, batch):
        if not self._method.action_noise and self._pending is None:
            raise RuntimeError("tell() needs the table of the last ask(); sample with ask() first.")
        try:
            return super().tell(batch)
        finally:
            self._pending = None

    def update(self, params, batch):
        self._table()
        te, tr = _boundaries(batch)
        X = as_states(batch.X)[None]
        U = np.asarray(batch.U, dtype=float).reshape(batch.n, -1)[None]
        ok = self._method.update(X, U, batch.rewards[None], np.ones(1, dtype=bool),
                                 terminated=te, truncated=tr)
        if not ok[0]:
            why = str(self._method.reason[0]) or "diverged"
            raise _ERRORS[why](self.hints.get(why, "the update is not finite"))
        info = {k: (float(v[0]) if np.ndim(v[0]) == 0 else np.array(v[0]))
                for k, v in self._method.info.items()}
        return self._method.params[0], info
