"""Weighted maximum likelihood (eq. 7) and its inference (Lemma 3)."""

from .covariance import (
    COV_TYPES,
    SingularBreadError,
    cov_fisher,
    cov_hc0,
    cov_replicates,
    cov_sandwich,
    default_maxlags,
    long_run_variance,
    replicate_sd,
    sandwich,
)
from .mle import WeightedFitResult, check_weights, weighted_mle

__all__ = [
    "weighted_mle",
    "WeightedFitResult",
    "check_weights",
    "COV_TYPES",
    "SingularBreadError",
    "cov_sandwich",
    "cov_hc0",
    "cov_fisher",
    "cov_replicates",
    "replicate_sd",
    "default_maxlags",
    "long_run_variance",
    "sandwich",
]
