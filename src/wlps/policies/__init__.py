"""Policy models: specifications whose math takes parameters explicitly."""

from .linear_gaussian import BoundPolicy, LinearGaussianPolicy

__all__ = ["LinearGaussianPolicy", "BoundPolicy"]
