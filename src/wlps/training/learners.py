"""What a config builds from the first batch: the zero policy, the candidate models (one per
feature family and size), the weighting of ``Q^beta`` and the learner of the selected model."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from .options import _option

if TYPE_CHECKING:  # annotations only
    from .config import GymRunConfig


def action_variance(cfg: GymRunConfig, act) -> tuple:
    """``(variance, variance_floor)`` of the Gaussian's action noise in the env's action units:
    the options as given (``variance_unit="action"``), or with ``variance_unit="range"`` times
    ``s^2``, ``s`` half the action range (the mean of ``(high - low) / 2`` over the dimensions
    whose bounds are finite; 1 where none is), so that the noise is the same share of the range
    on every task."""
    variance, floor = _option(cfg, "variance"), _option(cfg, "variance_floor")
    if _option(cfg, "variance_unit") == "action" or not hasattr(act, "low"):
        return variance, floor
    half = (np.asarray(act.high, dtype=float) - np.asarray(act.low, dtype=float)).ravel() / 2.0
    half = half[np.isfinite(half)]
    s2 = float(np.mean(half)) ** 2 if half.size else 1.0
    return variance * s2, floor * s2


def _zero_model(cfg: GymRunConfig, kind, obs, act):
    """The zero policy of the first batch, on raw features: uniform actions, or mean-0 actions
    with the candidates' variance (the same draws as their ``ask()`` at zero parameters)."""
    from ..features.maps import Identity
    from ..policies.linear_gaussian import LinearGaussianPolicy
    from ..policies.softmax import SoftmaxPolicy

    d_x = int(np.prod(obs.shape))
    if kind == "softmax":
        return SoftmaxPolicy(Identity(d_x=d_x), int(act.n))
    return LinearGaussianPolicy(Identity(d_x=d_x), variance=action_variance(cfg, act)[0],
                                d_u=int(np.prod(act.shape)))


def candidate_models(cfg: GymRunConfig, X, kind: str, act, *, keep_all: bool = False) -> tuple:
    """``(names, models)``: one policy model per feature family and size of ``cfg.features``,
    the features fitted on the states ``X`` with the run's seed (without the columns that are
    linearly dependent on ``X``, unless ``keep_all``: :func:`~wlps.features.feature_families`)."""
    from ..features.maps import feature_families
    from ..policies.linear_gaussian import LinearGaussianPolicy
    from ..policies.softmax import SoftmaxPolicy

    fams = feature_families(cfg.features, X, cfg.seed, **({"rtol": None} if keep_all else {}))
    if kind == "softmax":
        models = [SoftmaxPolicy(f, int(act.n)) for _, f in fams]
    else:
        variance, floor = action_variance(cfg, act)
        models = [LinearGaussianPolicy(f, variance=variance, learn_variance=_option(cfg, "learn_variance"),
                                       variance_floor=floor, d_u=int(np.prod(act.shape))) for _, f in fams]
    return tuple(nm for nm, _ in fams), tuple(models)


def controller_models(models) -> tuple:
    """The candidates as the controllers of a search that explores by its own rule (parameter
    perturbations, or a baseline's fixed action noise): a learned variance is WLPS's in action
    space, not theirs, so it is switched off (the parameters are the mean's alone)."""
    return tuple(dataclasses.replace(m, learn_variance=False) if getattr(m, "learn_variance", False) else m
                 for m in models)


def _weighting(cfg):
    from ..search.weightings import (
        DiscountedReturns,
        ExponentialReturns,
        RankReturns,
        ShiftedReturns,
    )

    kind = _option(cfg, "weighting")
    if kind == "exp":
        return ExponentialReturns(cfg.beta, rule="ess", target=_option(cfg, "ess_target"))
    return {"rank": RankReturns, "shift": ShiftedReturns, "discounted": DiscountedReturns}[kind](cfg.beta)


def _learner(cfg, X=None):
    """The learner of the selected model (``learner(model, start, max_iter=...)``, as
    :class:`~wlps.search.selecting.SelectingWLPS` calls it), or None for the paper's. With
    ``value_features='policy'`` the value is fitted on that model's own features."""
    if cfg.learner == "paper":
        return None
    from ..features.maps import feature_families
    from ..search.proximal import ProximalWLPS
    from ..search.weightings import Advantages

    spec = _option(cfg, "value_features")
    fixed = feature_families(spec, X, cfg.seed)[0][1] if spec not in ("", "policy") else None

    def learner(model, start, **kwargs):
        vmap = model.features if spec == "policy" else fixed
        adv = Advantages(cfg.beta, _option(cfg, "lam"), value_order=_option(cfg, "value_order"),
                         horizon_terms=_option(cfg, "horizon_terms"), value_map=vmap)
        return ProximalWLPS(model, start, weighting=adv, kappa=_option(cfg, "kappa"),
                            average_from=_option(cfg, "average_from"), kl=_option(cfg, "kl") or None,
                            kl_end=_option(cfg, "kl_end") or None, **kwargs)

    return learner
