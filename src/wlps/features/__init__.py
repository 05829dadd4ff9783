"""Feature maps phi(x) for linear-in-features policies."""

from .maps import FeatureMap, Identity, Polynomial

__all__ = ["FeatureMap", "Identity", "Polynomial"]
