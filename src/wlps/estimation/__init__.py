"""Weighted maximum likelihood (eq. 7) and its inference."""

from .mle import WeightedFitResult, check_weights, weighted_mle

__all__ = ["weighted_mle", "WeightedFitResult", "check_weights"]
