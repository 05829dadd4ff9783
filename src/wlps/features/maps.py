"""Feature maps: ``transform(X) -> Phi`` with ``X`` of shape (n, d_x) and ``Phi`` (n, m)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import Interval, ShapeError, check

__all__ = ["FeatureMap", "Polynomial", "Identity", "poly_features"]


def poly_features(X, order: int) -> np.ndarray:
    """Monomials ``(1, x, x^2, ..., x^k)`` of scalar states along a new last axis.

    ``X`` (...,) -> (..., k+1). The array core of :class:`Polynomial` (which applies it per state
    dimension) and of every batched path, so the paper's basis is computed in one place. Powers
    are running products ``x^j = x^(j-1) * x``, as in the fused kernel (and ~10x faster than
    ``pow``).
    """
    X = np.asarray(X, dtype=float)
    out = np.empty(X.shape + (order + 1,))
    out[..., 0] = 1.0
    for j in range(1, order + 1):
        np.multiply(out[..., j - 1], X, out=out[..., j])
    return out


def as_states(X, d_x: int | None = None) -> np.ndarray:
    """Return states as a float array of shape (n, d_x); a 1-D input is n scalar states."""
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    if X.ndim != 2:
        raise ShapeError(f"X must have shape (n, d_x) or (n,); got {X.shape}.")
    if d_x is not None and X.shape[1] != d_x:
        raise ShapeError(f"X must have {d_x} state column(s); got shape {X.shape}.")
    return X


class FeatureMap:
    """Base class: a fixed map from states to features. Subclasses define ``n_features``."""

    n_features: int
    d_x: int

    def transform(self, X) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def names(self) -> list[str]:
        return [f"phi{j}" for j in range(self.n_features)]


@dataclass(frozen=True)
class Polynomial(FeatureMap):
    """Monomials ``(1, x, x^2, ..., x^k)`` of each state dimension (no cross terms).

    For a scalar state this is the paper's basis: ``mean(x) = theta_0 + sum_j theta_j x^j``.
    The bias comes first, so the order-k design is the leading block of the order-(k+1) one.

    Parameters
    ----------
    order : int >= 0
        Highest power ``k``.
    d_x : int >= 1
        State dimension. Features are ``1`` then ``x_d^j`` for ``j = 1..k``, dimension-major.
    """

    order: int = 1
    d_x: int = 1

    def __post_init__(self):
        check("order", self.order, Interval(0, None, integer=True))
        check("d_x", self.d_x, Interval(1, None, integer=True))

    @property
    def n_features(self) -> int:
        return 1 + self.order * self.d_x

    def transform(self, X) -> np.ndarray:
        X = as_states(X, self.d_x)
        if self.d_x == 1:
            return poly_features(X[:, 0], self.order)
        powers = poly_features(X, self.order)[..., 1:]  # (n, d_x, k)
        return np.concatenate([np.ones((X.shape[0], 1)), powers.reshape(X.shape[0], -1)], axis=1)

    def names(self) -> list[str]:
        if self.d_x == 1:
            return ["1"] + [("x" if j == 1 else f"x^{j}") for j in range(1, self.order + 1)]
        return ["1"] + [f"x{d}^{j}" for d in range(self.d_x) for j in range(1, self.order + 1)]


@dataclass(frozen=True)
class Identity(FeatureMap):
    """``phi(x) = (1, x)`` if ``bias`` else ``x``."""

    d_x: int = 1
    bias: bool = True

    def __post_init__(self):
        check("d_x", self.d_x, Interval(1, None, integer=True))

    @property
    def n_features(self) -> int:
        return self.d_x + int(self.bias)

    def transform(self, X) -> np.ndarray:
        X = as_states(X, self.d_x)
        if self.bias:
            return np.concatenate([np.ones((X.shape[0], 1)), X], axis=1)
        return X.copy()

    def names(self) -> list[str]:
        cols = [f"x{d}" for d in range(self.d_x)] if self.d_x > 1 else ["x"]
        return (["1"] if self.bias else []) + cols
