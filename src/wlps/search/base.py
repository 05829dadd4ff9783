"""One ask/tell loop for every policy-search method.

A method is a configuration of :class:`PolicySearch`: it supplies ``update(params, batch)``.
The loop owns the bookkeeping that every method shares: iteration records, stop reasons and
divergence handling (a failed update stops the search with a reason; no NaN is passed on).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .._validation import Interval, InvalidWeightsError, NonFiniteError, RankDeficientError, check
from ..rollout import Batch

__all__ = ["PolicySearch", "IterationRecord", "SearchResult", "STOP_REASONS"]

STOP_REASONS = ("max_iter", "converged", "diverged", "negative_weights", "ill_conditioned")


@dataclass(frozen=True)
class IterationRecord:
    """What one iteration saw and did."""

    iteration: int
    params: np.ndarray  # the parameters that generated the sample
    new_params: np.ndarray  # the update (equal to params if the update failed)
    mean_reward: float
    q_mean: float
    q_min: float
    n_negative: int
    n_eff: float
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SearchResult:
    params: np.ndarray
    history: tuple
    stop_reason: str
    n_iter: int

    def params_path(self) -> np.ndarray:
        """(n_iter + 1, n_params): the start, then every update."""
        if not self.history:
            return self.params[None, :]
        return np.vstack([self.history[0].params] + [h.new_params for h in self.history])


class PolicySearch:
    """Ask/tell base: ``ask()`` gives the parameters to sample with, ``tell(batch)`` updates.

    Parameters
    ----------
    model : policy specification (e.g. LinearGaussianPolicy)
    start : array_like (n_params,)
    max_iter : int >= 1
    tol : float >= 0
        Stop with reason "converged" when ``max |theta_new - theta| <= tol`` (0: never).
    """

    def __init__(self, model, start, *, max_iter: int = 200, tol: float = 0.0):
        check("max_iter", max_iter, Interval(1, None, integer=True))
        check("tol", tol, Interval(0.0, None))
        self.model = model
        p = np.array(start, dtype=float)
        model.split(p)
        self.max_iter = max_iter
        self.tol = tol
        self._params = p
        self._history: list[IterationRecord] = []
        self.stop_reason: str | None = None
        self.stop_detail: str = ""

    def update(self, params, batch: Batch) -> tuple[np.ndarray, dict]:  # pragma: no cover
        """Return ``(new_params, stats)``; raise a wlps error when the update is undefined."""
        raise NotImplementedError

    def weight_stats(self, batch: Batch) -> dict:
        """Statistics of the weights this method puts on ``batch`` (recorded even when the
        update fails); methods without sample weights return {}."""
        return {}

    def _failed(self, batch, error) -> dict:
        try:
            stats = dict(self.weight_stats(batch))
        except Exception:  # the weights themselves may be what failed
            stats = {}
        stats["error"] = str(error)
        return stats

    def ask(self) -> np.ndarray:
        return self._params.copy()

    @property
    def done(self) -> bool:
        return self.stop_reason is not None

    def tell(self, batch: Batch) -> IterationRecord:
        if self.done:
            raise RuntimeError(f"the search has stopped ({self.stop_reason}); start a new one.")
        t = len(self._history)
        old = self._params
        try:
            new, stats = self.update(old, batch)
            if not np.all(np.isfinite(new)):
                raise NonFiniteError("the update is not finite")
        except InvalidWeightsError as e:
            new, stats, self.stop_reason = old, self._failed(batch, e), "negative_weights"
        except RankDeficientError as e:
            new, stats, self.stop_reason = old, self._failed(batch, e), "ill_conditioned"
        except NonFiniteError as e:
            new, stats, self.stop_reason = old, self._failed(batch, e), "diverged"
        rec = IterationRecord(
            iteration=t, params=old, new_params=np.asarray(new, dtype=float),
            mean_reward=float(np.mean(batch.rewards)),
            # NaN marks "not applicable": methods without sample weights report no Q statistics
            q_mean=float(stats.pop("q_mean", np.nan)),
            q_min=float(stats.pop("q_min", np.nan)),
            n_negative=int(stats.pop("n_negative", 0)),
            n_eff=float(stats.pop("n_eff", np.nan)),
            info=stats,
        )
        self._history.append(rec)
        self._params = rec.new_params
        if self.stop_reason is None:
            if self.tol > 0 and self._converged(old, rec.new_params):
                self.stop_reason = "converged"
            elif len(self._history) >= self.max_iter:
                self.stop_reason = "max_iter"
        return rec

    def _converged(self, old, new) -> bool:
        """``max |theta_new - theta| <= tol``."""
        return bool(np.max(np.abs(new - old)) <= self.tol)

    def stop_diverged(self, why: str) -> None:
        """Called by a driver when the environment diverged while sampling; ``why`` is kept in
        ``stop_detail``."""
        self.stop_reason = "diverged"
        self.stop_detail = why

    def result(self) -> SearchResult:
        return SearchResult(self._params.copy(), tuple(self._history), self.stop_reason or "running",
                            len(self._history))

    def run(self, sample: Callable[[np.ndarray], Batch | None]) -> SearchResult:
        """Drive the loop: ``sample(params)`` returns a Batch, or None if the env diverged
        (a Batch with a ``diverged`` step counts as None: the search is not updated on it).
        The loop is :func:`~wlps.search.driver.drive`."""
        from .driver import drive

        def checked(params):
            batch = sample(params)
            return None if batch is None or np.any(getattr(batch, "diverged", False)) else batch

        return drive(self, checked)
