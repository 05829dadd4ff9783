"""Feature maps phi(x) for linear-in-features policies."""

from .maps import RBF, FeatureMap, Fourier, Identity, Polynomial, Standardized, TotalDegreePolynomial

__all__ = ["FeatureMap", "Identity", "Polynomial", "TotalDegreePolynomial", "RBF", "Fourier",
           "Standardized"]
