"""Policy models: specifications whose math takes parameters explicitly."""

from .linear_gaussian import BoundPolicy, LinearGaussianPolicy
from .softmax import BoundSoftmaxPolicy, NotConvergedError, SoftmaxPolicy

__all__ = ["LinearGaussianPolicy", "BoundPolicy", "SoftmaxPolicy", "BoundSoftmaxPolicy",
           "NotConvergedError"]
