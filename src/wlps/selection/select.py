"""``select_model``: score every candidate policy model on one batch (Algorithm 2, step 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import (
    InvalidWeightsError,
    NonFiniteError,
    OneOf,
    ParameterError,
    RankDeficientError,
    check,
)
from ..estimation.mle import weighted_mle
from .criteria import get_criterion

__all__ = ["select_model", "SelectionTable"]


@dataclass(frozen=True)
class SelectionTable:
    """Scores of every candidate on one batch, and the winner (the largest score).

    A candidate without a maximiser on the batch (``on_error="skip"``) has score ``-inf``, fit
    None and its error text in ``errors``.
    """

    names: tuple
    scores: np.ndarray
    n_params: tuple
    fits: tuple
    best: int
    errors: tuple = ()

    @property
    def best_fit(self):
        return self.fits[self.best]

    def as_rows(self) -> list[dict]:
        return [{"model": nm, "n_params": m, "score": float(s),
                 "llf": (f.llf if f is not None else float("nan")), "best": i == self.best}
                for i, (nm, m, s, f) in enumerate(zip(self.names, self.n_params, self.scores, self.fits))]

    def __str__(self) -> str:
        lines = [f"{'model':>14s} {'m':>3s} {'llf':>14s} {'score':>14s}"]
        for r in self.as_rows():
            mark = "  <- best" if r["best"] else ""
            lines.append(f"{r['model']:>14s} {r['n_params']:3d} {r['llf']:14.4f} {r['score']:14.4f}{mark}")
        return "\n".join(lines)


def select_model(models, X, U, weights, criterion="ic", *, names=None,
                 negative_weights: str = "raise", on_error: str = "raise") -> SelectionTable:
    """Fit every candidate to the same weighted batch and score it (Algorithm 2, step 2).

    Parameters
    ----------
    models : sequence of policy models
        Candidate policy models (e.g. polynomial orders 1..5, or different feature maps).
    X, U, weights : the batch and its reward weights (Q^beta, eq. 7).
    criterion : str or callable(fit) -> float
        "ic" (eq. 12, normalised weights), "wll", "aic", or e.g.
        ``functools.partial(wlps.selection.ic, weights="raw")``.
    names : sequence of str, optional
        One label per model (default: "order k" for polynomial features, else "model i").
    negative_weights : {"raise", "allow", "solve"}
        Passed to :func:`~wlps.estimation.weighted_mle`.
    on_error : {"raise", "skip"}
        What a candidate whose fit has no solution on this batch does (negative weights without
        a maximum, a rank-deficient design): raise, or drop out of this selection with score
        ``-inf``. If every candidate fails, the first error is raised either way.

    Returns
    -------
    SelectionTable
    """
    models = list(models)
    if not models:
        raise ParameterError("models must hold at least one candidate; got none.")
    check("on_error", on_error, OneOf(("raise", "skip")))
    if names is not None:
        names = tuple(names)
        if len(names) != len(models):
            raise ParameterError(f"names must have one entry per model ({len(models)}); got {len(names)}.")
    crit = get_criterion(criterion)
    fits, errors = [], []
    for m in models:
        try:
            fits.append(weighted_mle(m, X, U, weights, negative_weights=negative_weights))
            errors.append(None)
        except (InvalidWeightsError, RankDeficientError, NonFiniteError) as e:
            if on_error == "raise":
                raise
            fits.append(None)
            errors.append(e)
    if all(f is None for f in fits):
        raise next(e for e in errors if e is not None)
    scores = np.array([crit(f) if f is not None else -np.inf for f in fits], dtype=float)
    if not np.all(np.isfinite(scores[[f is not None for f in fits]])):
        raise ParameterError("criterion returned a non-finite score; check the weights and the models.")
    if names is None:
        names = tuple(getattr(m.features, "order", None) is not None and f"order {m.features.order}"
                      or f"model {i}" for i, m in enumerate(models))
    return SelectionTable(names=names, scores=scores,
                          n_params=tuple(m.n_params for m in models), fits=tuple(fits),
                          best=int(np.argmax(scores)),
                          errors=tuple(None if e is None else str(e) for e in errors))
