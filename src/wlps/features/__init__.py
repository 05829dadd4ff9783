"""Feature maps phi(x) for linear-in-features policies."""

from .maps import (
    RBF,
    Columns,
    FeatureMap,
    Fourier,
    Identity,
    Polynomial,
    Standardized,
    TotalDegreePolynomial,
    drop_dependent_columns,
    feature_families,
)

__all__ = ["FeatureMap", "Identity", "Polynomial", "TotalDegreePolynomial", "RBF", "Fourier",
           "Standardized", "feature_families", "Columns", "drop_dependent_columns"]
