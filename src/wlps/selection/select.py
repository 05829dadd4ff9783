"""``select_model``: score every candidate policy model on one batch (Algorithm 2, step 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import ParameterError
from ..estimation.mle import weighted_mle
from .criteria import get_criterion

__all__ = ["select_model", "SelectionTable"]


@dataclass(frozen=True)
class SelectionTable:
    """Scores of every candidate on one batch, and the winner (the largest score)."""

    names: tuple
    scores: np.ndarray
    n_params: tuple
    fits: tuple
    best: int

    @property
    def best_fit(self):
        return self.fits[self.best]

    def as_rows(self) -> list[dict]:
        return [{"model": nm, "n_params": m, "score": float(s), "llf": f.llf, "best": i == self.best}
                for i, (nm, m, s, f) in enumerate(zip(self.names, self.n_params, self.scores, self.fits))]

    def __str__(self) -> str:
        lines = [f"{'model':>14s} {'m':>3s} {'llf':>14s} {'score':>14s}"]
        for r in self.as_rows():
            mark = "  <- best" if r["best"] else ""
            lines.append(f"{r['model']:>14s} {r['n_params']:3d} {r['llf']:14.4f} {r['score']:14.4f}{mark}")
        return "\n".join(lines)


def select_model(models, X, U, weights, criterion="ic", *, names=None,
                 negative_weights: str = "raise") -> SelectionTable:
    """Fit every candidate to the same weighted batch and score it.

    Parameters
    ----------
    models : sequence of LinearGaussianPolicy
        Candidate policy models (e.g. polynomial orders 1..5).
    X, U, weights : the batch and its reward weights (Q^beta).
    criterion : str or callable(fit) -> float
        "ic" (eq. 12, normalised weights), "wll", "aic", or e.g.
        ``functools.partial(wlps.selection.ic, weights="raw")``.

    Returns
    -------
    SelectionTable
    """
    models = list(models)
    if not models:
        raise ParameterError("models must hold at least one candidate; got none.")
    crit = get_criterion(criterion)
    fits = tuple(weighted_mle(m, X, U, weights, negative_weights=negative_weights) for m in models)
    scores = np.array([crit(f) for f in fits], dtype=float)
    if not np.all(np.isfinite(scores)):
        raise ParameterError("criterion returned a non-finite score; check the weights and the models.")
    if names is None:
        names = tuple(getattr(m.features, "order", None) is not None and f"order {m.features.order}"
                      or f"model {i}" for i, m in enumerate(models))
    return SelectionTable(names=tuple(names), scores=scores,
                          n_params=tuple(m.n_params for m in models), fits=fits,
                          best=int(np.argmax(scores)))
