"""wlps: Weighted Likelihood Policy Search with model selection.

Ueno, Hayashi, Washio and Kawahara, "Weighted Likelihood Policy Search with Model Selection",
NIPS 2012. Data flows one way: env -> rollout -> returns -> estimation -> selection -> search.
"""

__version__ = "0.1.0"

from ._validation import (  # noqa: E402
    InvalidWeightsError,
    NonFiniteError,
    ParameterError,
    ParameterTypeError,
    RankDeficientError,
    ShapeError,
    WlpsError,
)
from .estimation import WeightedFitResult, weighted_mle  # noqa: E402
from .features import Identity, Polynomial  # noqa: E402
from .policies import LinearGaussianPolicy  # noqa: E402
from .returns import discounted_returns  # noqa: E402

__all__ = [
    "__version__",
    "discounted_returns",
    "weighted_mle",
    "WeightedFitResult",
    "LinearGaussianPolicy",
    "Polynomial",
    "Identity",
    "WlpsError",
    "ParameterError",
    "ParameterTypeError",
    "ShapeError",
    "NonFiniteError",
    "InvalidWeightsError",
    "RankDeficientError",
]
