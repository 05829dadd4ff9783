"""wlps: Weighted Likelihood Policy Search with model selection.

Ueno, Hayashi, Washio and Kawahara, "Weighted Likelihood Policy Search with Model Selection",
NIPS 2012. Data flows one way: env -> rollout -> returns -> estimation -> selection -> search.

The public names below are imported on first use (PEP 562): ``import wlps`` imports neither
gymnasium, scipy, matplotlib, numba nor joblib, and changes nothing outside its own namespace
(no import hook, no environment variable). The Gymnasium ids ``wlps/LQG-v0`` and ``wlps/LQR-v0``
are registered by an explicit call, ``wlps.register_envs()``, or by importing ``wlps.envs``
(:mod:`wlps.envs.registration`).

>>> from wlps import Agent, WLPS, SelectingWLPS, LQGEnv, LinearGaussianPolicy, Polynomial
>>> agent = Agent("CartPole-v1").learn(48_000)  # doctest: +SKIP
"""

from typing import TYPE_CHECKING

from ._lazy import attach

__version__ = "0.1.0"

_EXPORTS = {
    # the estimator: an env in, learn / predict / save / load / evaluate
    ".agent": ("Agent", "NotTrainedError", "register_feature_map"),
    # search: Algorithms 1 and 2 and their relatives, on one ask/tell loop
    ".search.base": ("PolicySearch", "SearchResult", "IterationRecord"),
    ".search.wlps": ("WLPS", "DiscountedReturns"),
    ".search.proximal": ("ProximalWLPS",),
    ".search.selecting": ("SelectingWLPS", "compare_chains"),
    ".search.emps": ("EMPS",),
    # selection (eq. 12) and estimation (eq. 7, Lemma 3)
    ".selection.select": ("select_model", "SelectionTable"),
    ".selection.criteria": ("ic", "wll", "aic"),
    ".estimation.mle": ("weighted_mle", "WeightedFitResult"),
    ".linalg": ("weighted_solve",),
    ".returns": ("discounted_returns",),
    # models, features, environments, sampling
    ".policies.linear_gaussian": ("LinearGaussianPolicy", "BoundPolicy"),
    ".policies.softmax": ("SoftmaxPolicy",),
    ".features.maps": ("FeatureMap", "Polynomial", "Identity", "poly_features", "TotalDegreePolynomial",
                       "RBF", "Fourier", "Standardized", "feature_families"),
    ".envs.lqg": ("LQGEnv", "LQGTask"),
    ".envs.lqr": ("LQREnv", "LQRTask"),
    ".envs.spaces": ("UnsupportedSpaceError",),
    ".envs.registration": ("register_envs",),
    # (the function wlps.rollout.rollout is not re-exported: its name is that of the submodule,
    # which the import system binds on the package and would shadow it)
    ".rollout": ("Batch", "EnvSampler", "LQGSampler", "VectorEnvSampler", "make_vector_env"),
    # errors
    "._validation": ("WlpsError", "ParameterError", "ParameterTypeError", "ShapeError",
                     "NonFiniteError", "InvalidWeightsError", "RankDeficientError"),
}

__getattr__, __dir__, _names = attach(__name__, _EXPORTS)
__all__ = ["__version__", *_names]

if TYPE_CHECKING:  # what static tools and IDEs see; at run time __getattr__ imports on demand
    from .agent import Agent, NotTrainedError, register_feature_map
    from ._validation import (
        InvalidWeightsError,
        NonFiniteError,
        ParameterError,
        ParameterTypeError,
        RankDeficientError,
        ShapeError,
        WlpsError,
    )
    from .envs.lqg import LQGEnv, LQGTask
    from .estimation.mle import WeightedFitResult, weighted_mle
    from .envs.lqr import LQREnv, LQRTask
    from .envs.registration import register_envs
    from .envs.spaces import UnsupportedSpaceError
    from .features.maps import (
        RBF,
        FeatureMap,
        Fourier,
        Identity,
        Polynomial,
        Standardized,
        TotalDegreePolynomial,
        feature_families,
        poly_features,
    )
    from .policies.softmax import SoftmaxPolicy
    from .linalg import weighted_solve
    from .policies.linear_gaussian import BoundPolicy, LinearGaussianPolicy
    from .returns import discounted_returns
    from .rollout import Batch, EnvSampler, LQGSampler, VectorEnvSampler, make_vector_env
    from .search.base import IterationRecord, PolicySearch, SearchResult
    from .search.emps import EMPS
    from .search.proximal import ProximalWLPS
    from .search.selecting import SelectingWLPS, compare_chains
    from .search.wlps import WLPS, DiscountedReturns
    from .selection.criteria import aic, ic, wll
    from .selection.select import SelectionTable, select_model
