"""Transition models ``p_kappa(x' | x, u)`` fitted by maximum likelihood (eq. 13)."""

from .dynamics import (
    DYNAMICS_COV_TYPES,
    DynamicsFitResult,
    GaussianDynamics,
    LinearDynamics,
    PolynomialDynamics,
    transitions,
)

__all__ = ["DYNAMICS_COV_TYPES", "DynamicsFitResult", "GaussianDynamics", "LinearDynamics",
           "PolynomialDynamics", "transitions"]
