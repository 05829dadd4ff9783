"""Feature maps phi(x) for linear-in-features policies."""

from .maps import (
    RBF,
    FeatureMap,
    Fourier,
    Identity,
    Polynomial,
    Standardized,
    TotalDegreePolynomial,
    feature_families,
)

__all__ = ["FeatureMap", "Identity", "Polynomial", "TotalDegreePolynomial", "RBF", "Fourier",
           "Standardized", "feature_families"]
