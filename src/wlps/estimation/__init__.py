"""Weighted maximum likelihood (eq. 7) and its inference (Lemma 3).

Names are imported on first use (PEP 562); the covariance estimators need scipy.
"""

from typing import TYPE_CHECKING

from .._lazy import attach

_EXPORTS = {
    ".mle": ("weighted_mle", "WeightedFitResult", "check_weights"),
    ".covariance": ("COV_TYPES", "SingularBreadError", "cov_sandwich", "cov_hc0", "cov_fisher",
                    "cov_replicates", "replicate_sd", "default_maxlags", "long_run_variance",
                    "sandwich"),
}

__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)

if TYPE_CHECKING:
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
