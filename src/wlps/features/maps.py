"""Feature maps: ``transform(X) -> Phi`` with ``X`` of shape (n, d_x) and ``Phi`` (n, m).

Families: :class:`Polynomial` (the paper's per-dimension powers), :class:`Identity`,
:class:`TotalDegreePolynomial` (every monomial of total degree <= k), :class:`RBF` (Gaussian
bumps on a grid or at seeded random centres), :class:`Fourier` (cosines of grid or seeded random
frequencies), :class:`Standardized` (any map applied to states standardized by a mean and scale
estimated from data) and :class:`Columns` (the columns of a map that are linearly independent on
data, :func:`drop_dependent_columns`).

Every map is a frozen value: what the data determine (an RBF bandwidth, a standardization) is
estimated by a ``fit`` that returns a new map, never stored as hidden state. The array math
lives in functions with a leading axis (``poly_features``, ``total_degree_features``,
``rbf_features``, ``fourier_features``), so batched paths can share it.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from .._validation import (Interval, OneOf, ParameterError, ParameterTypeError, ShapeError, as_real, check,
                           check_finite)

__all__ = ["FeatureMap", "Polynomial", "Identity", "TotalDegreePolynomial", "RBF", "Fourier",
           "Standardized", "poly_features", "monomial_exponents", "total_degree_features",
           "rbf_features", "fourier_features", "median_distance", "feature_families", "Columns",
           "independent_columns", "drop_dependent_columns", "DEPENDENCE_RTOL", "family_sizes",
           "identified_candidates", "MAX_FEATURES", "MAX_TOTAL_FEATURES"]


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
    if not (isinstance(X, np.ndarray) and X.dtype == np.float64):  # the hot path: no copy, no check
        X = as_real("X", X)  # complex states are refused, not cut to their real part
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
        if self.bias:  # filled in place: ~1/3 the time of concatenating a column of ones at 16 rows
            out = np.empty((X.shape[0], self.d_x + 1))
            out[:, 0] = 1.0
            out[:, 1:] = X
            return out
        return X.copy()

    def names(self) -> list[str]:
        cols = [f"x{d}" for d in range(self.d_x)] if self.d_x > 1 else ["x"]
        return (["1"] if self.bias else []) + cols


# ------------------------------------------------------------------ array cores of the families
def monomial_exponents(d_x: int, degree: int) -> np.ndarray:
    """Exponents ``alpha`` (m, d_x) of every monomial ``x^alpha`` with ``|alpha| <= degree``.

    Graded order: total degree 0, 1, ..., k, and within one degree lexicographic with ``x_0``
    highest first (``x0^2, x0*x1, x1^2``). So the degree-k list is the leading block of the
    degree-(k+1) one, and ``m = C(d_x + k, k)``.
    """
    check("d_x", d_x, Interval(1, None, integer=True))
    check("degree", degree, Interval(0, None, integer=True))
    return _exponents(int(d_x), int(degree)).copy()


@functools.lru_cache(maxsize=64)
def _exponents(d_x: int, degree: int) -> np.ndarray:
    """:func:`monomial_exponents`, computed once per ``(d_x, degree)`` and kept read-only: a
    policy's features are built on every step of an evaluation or a ``predict``."""
    rows = []
    for t in range(degree + 1):
        for combo in itertools.combinations_with_replacement(range(d_x), t):
            rows.append(np.bincount(np.asarray(combo, dtype=np.int64), minlength=d_x))
    out = np.array(rows, dtype=np.int64).reshape(-1, d_x)
    out.setflags(write=False)
    return out


def total_degree_features(X, degree: int) -> np.ndarray:
    """Every monomial ``prod_d x_d^alpha_d`` with ``|alpha| <= degree``: (..., d_x) -> (..., m).

    Columns in the order of :func:`monomial_exponents`; built from the running powers of
    :func:`poly_features`, so for ``d_x = 1`` it is exactly ``poly_features(X[..., 0], degree)``.
    """
    X = np.asarray(X, dtype=float)
    d = X.shape[-1]
    check("d_x", d, Interval(1, None, integer=True))
    check("degree", degree, Interval(0, None, integer=True))
    E = _exponents(d, int(degree))  # once per (d_x, degree): the same exponents as monomial_exponents
    P = poly_features(X, degree)  # (..., d, k+1)
    return np.prod(P[..., np.arange(d)[None, :], E], axis=-1)


def rbf_features(X, centres, bandwidth) -> np.ndarray:
    r"""Gaussian bumps :math:`\exp(-\lVert x - c_j \rVert^2 / (2 h^2))`: (..., n, d) -> (..., n, m).

    ``centres`` (m, d); ``bandwidth`` h > 0 (a scalar, or (...,) broadcast against the leading axes).
    """
    X = np.asarray(X, dtype=float)
    C = np.asarray(centres, dtype=float)
    h = np.asarray(bandwidth, dtype=float)[..., None, None]
    sq = np.sum((X[..., :, None, :] - C) ** 2, axis=-1)
    return np.exp(-0.5 * sq / h**2)


def fourier_features(X, frequencies, phases, bandwidth=1.0) -> np.ndarray:
    r"""Cosines :math:`\cos(\omega_j^\top x / h + b_j)`: (..., n, d) -> (..., n, m).

    ``frequencies`` (m, d), ``phases`` (m,), ``bandwidth`` h > 0.
    """
    X = np.asarray(X, dtype=float)
    W = np.asarray(frequencies, dtype=float)
    h = np.asarray(bandwidth, dtype=float)[..., None, None]
    return np.cos((X @ W.T) / h + np.asarray(phases, dtype=float))


def median_distance(X, max_rows: int = 1000) -> float:
    r"""The median heuristic: median of :math:`\lVert x_i - x_j \rVert` over pairs ``i < j``.

    Over at most ``max_rows`` evenly spaced rows of ``X`` (n, d), so it is deterministic and
    costs O(max_rows^2). Raises if the median is 0 (more than half the pairs coincide), where
    no bandwidth follows from the data.
    """
    X = as_states(X)
    check_finite("X", X)
    n = X.shape[0]
    if n < 2:
        raise ShapeError(f"the median heuristic needs at least 2 states; got {n}.")
    if n > max_rows:
        X = X[np.linspace(0, n - 1, max_rows).round().astype(np.int64)]
    iu = np.triu_indices(X.shape[0], k=1)
    D = np.sqrt(np.sum((X[:, None, :] - X[None, :, :]) ** 2, axis=-1))[iu]
    med = float(np.median(D))
    if not med > 0:
        raise ParameterError(
            "the median distance between states is 0 (most states coincide), so the data give no "
            "bandwidth; pass bandwidth= explicitly or collect more varied states."
        )
    return med


# ------------------------------------------------------------------------- helpers
def _matrix(name, value, d_x=None) -> tuple:
    """A finite (m, d) array as a hashable tuple of tuples (the frozen field of a map)."""
    A = _floats(name, value, "an (m, d_x) array")
    if A.ndim == 1 and d_x == 1:
        A = A[:, None]
    if A.ndim != 2 or A.shape[0] < 1 or A.shape[1] < 1:
        raise ShapeError(f"{name} must have shape (m, d_x) with m, d_x >= 1; got {A.shape}.")
    check_finite(name, A)
    return tuple(tuple(float(v) for v in row) for row in A)


def _floats(name, value, what) -> np.ndarray:
    """``value`` as a float array, or a one-line error for ragged rows or values that are not
    numbers (a hand-edited policy.json), instead of numpy's."""
    try:
        return np.asarray(value, dtype=float)
    except (ValueError, TypeError):
        raise ShapeError(f"{name} must be {what} of numbers; got ragged rows or a value that is not a "
                         f"number ({type(value).__name__}).") from None


def _vector(name, value, size=None) -> tuple:
    a = _floats(name, value, "a vector").ravel()
    if size is not None and a.size != size:
        raise ShapeError(f"{name} must have {size} entries; got {a.size}.")
    check_finite(name, a)
    return tuple(float(v) for v in a)


def _box(d_x, low, high) -> tuple[np.ndarray, np.ndarray]:
    """``low``, ``high`` broadcast to (d_x,); every ``high_d > low_d``."""
    lo = np.broadcast_to(np.asarray(low, dtype=float), (d_x,)).copy()
    hi = np.broadcast_to(np.asarray(high, dtype=float), (d_x,)).copy()
    check_finite("low", lo)
    check_finite("high", hi)
    if np.any(hi <= lo):
        raise ParameterError(f"high must exceed low in every state dimension; got low={lo}, high={hi}.")
    return lo, hi


def _rng(seed) -> np.random.Generator:
    if seed is None:
        raise ParameterError("seed must be an int, a SeedSequence or a Generator; got None. "
                             "Pass a seed so that the map is reproducible.")
    return np.random.default_rng(seed)


def _check_bandwidth(bandwidth):
    if bandwidth is not None:
        check("bandwidth", bandwidth, Interval(0.0, None, closed="neither"),
              "Pass None and call fit(X) to take it from the data (median heuristic).")


def _bias(Phi, bias: bool) -> np.ndarray:
    if not bias:
        return Phi
    return np.concatenate([np.ones(Phi.shape[:-1] + (1,)), Phi], axis=-1)


# ------------------------------------------------------------------------- the families
@dataclass(frozen=True)
class TotalDegreePolynomial(FeatureMap):
    """Every monomial of the state of total degree <= ``degree``, cross terms included.

    ``phi(x) = (x^alpha)_{|alpha| <= k}`` in the graded order of :func:`monomial_exponents`:
    ``1``, then ``x_0, ..., x_{d-1}``, then the degree-2 terms, ... The degree-k design is the
    leading block of the degree-(k+1) one (nested models), and for ``d_x = 1`` the map equals
    ``Polynomial(order=degree)``. ``n_features = C(d_x + k, k)``.

    Parameters
    ----------
    degree : int >= 0
    d_x : int >= 1
    """

    degree: int = 1
    d_x: int = 1

    def __post_init__(self):
        check("degree", self.degree, Interval(0, None, integer=True))
        check("d_x", self.d_x, Interval(1, None, integer=True))

    @property
    def n_features(self) -> int:
        return math.comb(self.d_x + self.degree, self.degree)

    def transform(self, X) -> np.ndarray:
        return total_degree_features(as_states(X, self.d_x), self.degree)

    def names(self) -> list[str]:
        out = []
        for alpha in monomial_exponents(self.d_x, self.degree):
            if not alpha.any():
                out.append("1")
                continue
            var = (lambda d: "x") if self.d_x == 1 else (lambda d: f"x{d}")  # noqa: E731
            out.append("*".join(var(d) if a == 1 else f"{var(d)}^{a}" for d, a in enumerate(alpha) if a))
        return out


class _BandwidthMap(FeatureMap):
    """What RBF and Fourier share: ``m`` points (centres or frequencies) of ``d_x`` coordinates in
    the field named by ``_points``, an optional bias, and a bandwidth that :meth:`fit` can take
    from the states."""

    _points = ""

    @property
    def d_x(self) -> int:
        return len(getattr(self, self._points)[0])

    @property
    def n_features(self) -> int:
        return len(getattr(self, self._points)) + int(self.bias)

    def fit(self, X):
        """A copy whose bandwidth is the median distance between the states ``X`` (the median
        heuristic, :func:`median_distance`) if it is None; a set bandwidth is kept, so ``fit`` is
        idempotent (refit with ``dataclasses.replace(m, bandwidth=None).fit(X)``)."""
        if self.bandwidth is not None:
            return self
        return replace(self, bandwidth=median_distance(as_states(X, self.d_x)))

    def _states(self, X) -> np.ndarray:
        if self.bandwidth is None:
            raise ParameterError(f"the {type(self).__name__} bandwidth is not set; use .fit(X) (median "
                                 "heuristic) or pass bandwidth=.")
        return as_states(X, self.d_x)


@dataclass(frozen=True, repr=False)
class RBF(_BandwidthMap):
    r"""Gaussian radial basis functions :math:`\phi_j(x) = \exp(-\lVert x - c_j\rVert^2 / (2h^2))`.

    Build the centres with :meth:`grid` or :meth:`random`; take the bandwidth from the states by
    :meth:`fit` (the median heuristic) or pass it.

    Parameters
    ----------
    centres : array_like (m, d_x)
        Stored as a tuple of tuples (the map is a hashable value).
    bandwidth : float > 0 or None
        h. None: not yet estimated; :meth:`transform` then raises and :meth:`fit` sets it.
    bias : bool
        Prepend the constant feature ``1``.
    """

    centres: tuple
    bandwidth: float | None = None
    bias: bool = True

    def __post_init__(self):
        object.__setattr__(self, "centres", _matrix("centres", self.centres))
        _check_bandwidth(self.bandwidth)

    @classmethod
    def grid(cls, d_x: int, per_dim: int, low=-1.0, high=1.0, *, bandwidth=None, bias: bool = True) -> "RBF":
        """Centres on the regular grid of ``per_dim`` points per dimension spanning [low, high]
        (``per_dim ** d_x`` centres, the first dimension varying slowest; one point is the midpoint)."""
        check("d_x", d_x, Interval(1, None, integer=True))
        check("per_dim", per_dim, Interval(1, None, integer=True))
        lo, hi = _box(d_x, low, high)
        axes = [np.linspace(a, b, per_dim) if per_dim > 1 else np.array([0.5 * (a + b)])
                for a, b in zip(lo, hi)]
        C = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d_x)
        return cls(C, bandwidth, bias)

    @classmethod
    def random(cls, d_x: int, n_centres: int, seed, low=-1.0, high=1.0, *, bandwidth=None,
               bias: bool = True) -> "RBF":
        """``n_centres`` centres uniform in the box [low, high] drawn from ``seed`` (an int,
        SeedSequence or Generator; the same seed gives the same map)."""
        check("d_x", d_x, Interval(1, None, integer=True))
        check("n_centres", n_centres, Interval(1, None, integer=True))
        lo, hi = _box(d_x, low, high)
        C = lo + (hi - lo) * _rng(seed).random((n_centres, d_x))
        return cls(C, bandwidth, bias)

    _points = "centres"

    @property
    def n_centres(self) -> int:
        return len(self.centres)

    def transform(self, X) -> np.ndarray:
        return _bias(rbf_features(self._states(X), self.centres, self.bandwidth), self.bias)

    def names(self) -> list[str]:
        return (["1"] if self.bias else []) + [f"rbf{j}" for j in range(self.n_centres)]

    def __repr__(self) -> str:
        return (f"RBF(n_centres={self.n_centres}, d_x={self.d_x}, bandwidth={self.bandwidth!r}, "
                f"bias={self.bias})")


@dataclass(frozen=True, repr=False)
class Fourier(_BandwidthMap):
    r"""Cosine features :math:`\phi_j(x) = \cos(\omega_j^\top x / h + b_j)`.

    :meth:`grid` gives the Fourier basis of Konidaris et al. (2011) on a box, :meth:`random` the
    random Fourier features of Rahimi & Recht (2007) of a Gaussian kernel of width h, whose
    bandwidth :meth:`fit` takes from the states.

    Parameters
    ----------
    frequencies : array_like (m, d_x)
        :math:`\omega_j`.
    phases : array_like (m,)
        :math:`b_j`.
    bandwidth : float > 0 or None
        h. None: not yet estimated; :meth:`transform` then raises and :meth:`fit` sets it.
    bias : bool
        Prepend the constant feature ``1``.
    """

    frequencies: tuple
    phases: tuple
    bandwidth: float | None = 1.0
    bias: bool = True

    def __post_init__(self):
        object.__setattr__(self, "frequencies", _matrix("frequencies", self.frequencies))
        object.__setattr__(self, "phases", _vector("phases", self.phases, len(self.frequencies)))
        _check_bandwidth(self.bandwidth)

    @classmethod
    def grid(cls, d_x: int, order: int, low=-1.0, high=1.0, *, bias: bool = True) -> "Fourier":
        r"""The Fourier (cosine) basis on the box [low, high]:
        :math:`\cos(\pi\, c^\top (x - \text{low}) / (\text{high} - \text{low}))` for every integer
        vector ``c`` in ``{0..order}^d_x`` except 0 (the constant is ``bias``);
        ``(order + 1)^d_x - 1`` cosines, the first dimension of ``c`` varying slowest."""
        check("d_x", d_x, Interval(1, None, integer=True))
        check("order", order, Interval(1, None, integer=True))
        lo, hi = _box(d_x, low, high)
        c = np.array(list(itertools.product(range(order + 1), repeat=d_x))[1:], dtype=float)
        W = np.pi * c / (hi - lo)
        return cls(W, -(W @ lo), 1.0, bias)

    @classmethod
    def random(cls, d_x: int, n_frequencies: int, seed, *, bandwidth=None, bias: bool = True) -> "Fourier":
        r"""Random Fourier features: :math:`\omega_j \sim N(0, I)`, :math:`b_j \sim U[0, 2\pi)` from
        ``seed`` (an int, SeedSequence or Generator); with bandwidth h they span an approximation
        of the Gaussian kernel :math:`\exp(-\lVert x - x'\rVert^2 / (2h^2))`."""
        check("d_x", d_x, Interval(1, None, integer=True))
        check("n_frequencies", n_frequencies, Interval(1, None, integer=True))
        rng = _rng(seed)
        W = rng.standard_normal((n_frequencies, d_x))
        b = rng.uniform(0.0, 2.0 * np.pi, n_frequencies)
        return cls(W, b, bandwidth, bias)

    _points = "frequencies"

    @property
    def n_frequencies(self) -> int:
        return len(self.frequencies)

    def transform(self, X) -> np.ndarray:
        Phi = fourier_features(self._states(X), self.frequencies, self.phases, self.bandwidth)
        return _bias(Phi, self.bias)

    def names(self) -> list[str]:
        return (["1"] if self.bias else []) + [f"cos{j}" for j in range(self.n_frequencies)]

    def __repr__(self) -> str:
        return (f"Fourier(n_frequencies={self.n_frequencies}, d_x={self.d_x}, "
                f"bandwidth={self.bandwidth!r}, bias={self.bias})")


@dataclass(frozen=True, repr=False)
class Standardized(FeatureMap):
    """``base`` applied to standardized states: ``phi(x) = base((x - mean) / scale)``.

    Build it from data with :meth:`fit`. The policy is then linear in features of states on a
    common scale, which a grid of RBF centres or Fourier frequencies on [-1, 1]-like boxes needs.

    Parameters
    ----------
    base : FeatureMap
        Of ``d_x = len(mean)`` states.
    mean, scale : array_like (d_x,)
        ``scale > 0``.
    """

    base: FeatureMap
    mean: tuple
    scale: tuple

    def __post_init__(self):
        if not isinstance(self.base, FeatureMap):
            raise ParameterError(f"base must be a FeatureMap such as RBF.grid(2, 5); got "
                                 f"{type(self.base).__name__}.")
        d = getattr(self.base, "d_x", None)
        # each against the base map's d_x, so a short mean is named as the mean, not the scale
        object.__setattr__(self, "mean", _vector("mean", self.mean, d))
        object.__setattr__(self, "scale", _vector("scale", self.scale, len(self.mean)))
        if any(not s > 0 for s in self.scale):
            raise ParameterError(f"scale must be > 0 in every state dimension; got {self.scale}.")

    @classmethod
    def fit(cls, base: FeatureMap, X) -> "Standardized":
        """Standardize by the mean and standard deviation of the states ``X`` (n, d_x).

        A state dimension that is constant in ``X`` keeps scale 1 (it is only centred). If
        ``base`` has a ``fit`` (an RBF or random-Fourier bandwidth still None), it is fitted to the
        standardized states.
        """
        X = as_states(X, getattr(base, "d_x", None))
        check_finite("X", X)
        if X.shape[0] < 2:
            raise ShapeError(f"standardizing needs at least 2 states; got {X.shape[0]}.")
        mean = X.mean(axis=0)
        sd = X.std(axis=0)
        scale = np.where(sd > 0, sd, 1.0)
        if hasattr(base, "fit") and not isinstance(base, Standardized):
            base = base.fit((X - mean) / scale)
        return cls(base, mean, scale)

    @property
    def d_x(self) -> int:
        return len(self.mean)

    @property
    def n_features(self) -> int:
        return self.base.n_features

    def standardize(self, X) -> np.ndarray:
        """``(x - mean) / scale``, shape (n, d_x)."""
        return (as_states(X, self.d_x) - np.asarray(self.mean)) / np.asarray(self.scale)

    def transform(self, X) -> np.ndarray:
        return self.base.transform(self.standardize(X))

    def names(self) -> list[str]:
        return self.base.names()

    def __repr__(self) -> str:
        return f"Standardized({self.base!r}, d_x={self.d_x})"


# ------------------------------------------------------------------ columns independent on data
#: Relative tolerance of :func:`independent_columns`: a column whose distance to the span of the
#: columns kept before it is at most this fraction of its norm is dropped. Gymnasium's classic
#: control observations are float32 (unit roundoff 2^-24 = 6.0e-8), so an identity that holds
#: exactly in the env (Pendulum's cos^2 + sin^2 = 1) leaves residuals at the rounding of the
#: observations: at most 9.6e-8 for Pendulum's poly:2-3 over the first batches of seeds 150-170,
#: against at least 0.18 for every independent polynomial column. A component below ~16
#: roundoffs is not determined by float32 observations, so fitting a coefficient on it fits
#: their rounding. (Smooth RBFs have no such gap: their distances decay continuously, and the
#: tolerance drops the ones below it, e.g. up to 19 of rbf:64 on those Pendulum batches.)
DEPENDENCE_RTOL = 1e-6


def independent_columns(Phi, rtol: float = DEPENDENCE_RTOL) -> tuple:
    r"""Indices of the columns of ``Phi`` (n, m) that are not linearly dependent on earlier ones.

    Greedy in the columns' order: column ``j`` is kept iff its distance to the span of the kept
    columns ``< j`` exceeds ``rtol`` times its norm, i.e. the sine of its angle to that span is
    ``> rtol`` (a zero column is never kept). The distance is the residual of the unit-norm
    column after projecting out an orthonormal basis of the kept columns (classical Gram-Schmidt
    with one reorthogonalisation, "twice is enough", so the residual is orthogonal to the basis
    to working precision); it is the column's diagonal entry of the QR factor of the kept
    columns and itself. The kept columns
    span the columns of ``Phi`` to within ``rtol`` (relative), and the earlier columns are
    preferred, so the bias and the low-order terms of a graded family are kept and nested
    families stay nested (the kept columns of the degree-k polynomial are the leading ones of
    the degree-(k+1) one).

    Unlike a column-pivoted QR, the choice does not depend on the columns' scale or on the
    round-off of near ties: a dependent set loses its *last* member, so the result is a
    deterministic function of ``Phi`` and the column order.

    Parameters
    ----------
    Phi : array_like (n, m)
    rtol : float in (0, 1)

    Returns
    -------
    tuple of int
        The kept column indices, increasing.
    """
    Phi = np.asarray(Phi, dtype=float)
    if Phi.ndim != 2:
        raise ShapeError(f"Phi must have shape (n, m); got {Phi.shape}.")
    check("rtol", rtol, Interval(0.0, 1.0, closed="neither"), "Use e.g. 1e-6 (DEPENDENCE_RTOL).")
    check_finite("Phi", Phi)
    norms = np.linalg.norm(Phi, axis=0)
    basis = np.empty((Phi.shape[0], min(Phi.shape)))
    keep = []
    for j in range(Phi.shape[1]):
        if not norms[j] > 0 or len(keep) == basis.shape[1]:
            continue
        r = Phi[:, j] / norms[j]
        B = basis[:, : len(keep)]
        for _ in range(2):
            r = r - B @ (B.T @ r)
        dist = float(np.linalg.norm(r))
        if dist > rtol:
            basis[:, len(keep)] = r / dist
            keep.append(j)
    return tuple(keep)


def drop_dependent_columns(fmap: FeatureMap, X, rtol: float = DEPENDENCE_RTOL) -> FeatureMap:
    """``fmap`` without the columns that are linearly dependent on the others on the states ``X``.

    Returns ``fmap`` itself if every column is kept (a full-rank family is unchanged: the same
    value, the same output bit for bit), else ``Columns(fmap, keep)`` with ``keep`` from
    :func:`independent_columns` of ``fmap.transform(X)``. A policy linear in the result has the
    same mean functions on ``X`` as one linear in ``fmap`` (the span is kept to within ``rtol``),
    with identifiable parameters: its weighted fits are full rank and its parameter count (the
    ``m`` of the IC, eq. 12) is the number of kept columns, the dimension of the model.

    The dependence is that of ``X`` (e.g. the first batch): an identity of the env's states
    (Pendulum's ``cos^2 + sin^2 = 1``) holds on every later batch too; a dependence of this
    sample only (a state dimension that is constant on it) removes those features for good.
    """
    if not isinstance(fmap, FeatureMap):
        raise ParameterTypeError(f"fmap must be a FeatureMap such as TotalDegreePolynomial(3, d_x=3); "
                                 f"got {type(fmap).__name__}.")
    keep = independent_columns(fmap.transform(X), rtol)
    if len(keep) == fmap.n_features:
        return fmap
    if not keep:
        raise ParameterError(f"every feature of {fmap!r} is 0 on the states X; collect more varied states.")
    return Columns(fmap, keep)


@dataclass(frozen=True, repr=False)
class Columns(FeatureMap):
    """The columns ``keep`` of ``base``: ``phi(x) = base(x)[keep]``.

    Built by :func:`drop_dependent_columns` (the columns of a family that are linearly
    independent on data); a frozen value like every map, so it is saved in policy.json by its
    fields.

    Parameters
    ----------
    base : FeatureMap
    keep : sequence of int
        Strictly increasing indices into ``base``'s columns, at least one.
    """

    base: FeatureMap
    keep: tuple

    def __post_init__(self):
        if not isinstance(self.base, FeatureMap):
            raise ParameterTypeError(f"base must be a FeatureMap; got {type(self.base).__name__}.")
        keep = np.asarray(self.keep)
        if keep.ndim != 1 or keep.size < 1 or not np.issubdtype(keep.dtype, np.integer):
            raise ParameterError(f"keep must be a non-empty sequence of column indices; got {self.keep!r}.")
        if np.any(np.diff(keep) <= 0) or keep[0] < 0 or keep[-1] >= self.base.n_features:
            raise ParameterError(
                f"keep must be strictly increasing indices in [0, {self.base.n_features}) (the base "
                f"map's columns); got {self.keep!r}.")
        object.__setattr__(self, "keep", tuple(int(j) for j in keep))

    @property
    def d_x(self) -> int:
        return self.base.d_x

    @property
    def n_features(self) -> int:
        return len(self.keep)

    def transform(self, X) -> np.ndarray:
        return self.base.transform(X)[:, self.keep]

    def names(self) -> list[str]:
        names = self.base.names()
        return [names[j] for j in self.keep]

    def __repr__(self) -> str:
        return f"Columns({self.base!r}, {self.n_features} of {self.base.n_features} columns)"


# ------------------------------------------------------------------ families and sizes by name
#: Family names of :func:`feature_families`, with the stable code that seeds their random parts.
FAMILY_CODES = {"poly": 0, "rbf": 1, "fourier": 2}


#: The most features one candidate of :func:`feature_families` may have, and all candidates
#: together: a design matrix of ``samples x features`` floats per candidate is fitted on every
#: batch, so a spec such as ``fourier:1000000000`` (24 GB before the kernel killed it) or
#: ``poly:200`` on 4 state dimensions (70 million monomials) is refused before anything is built.
MAX_FEATURES = 10_000
MAX_TOTAL_FEATURES = 50_000


def _family_features(family: str, m: int, d_x: int) -> int:
    """The number of features of ``family:m`` on ``d_x`` state dimensions (before any column
    is dropped): ``C(d_x + m, m)`` monomials, or ``m`` centres / frequencies and the bias."""
    return math.comb(d_x + m, m) if family == "poly" else m + 1


def _spec_items(spec: str, d_x: int) -> list:
    """``[(family, size, n_features), ...]`` of ``spec`` on ``d_x`` state dimensions, parsed
    without any limit (``n_features`` is ``math.inf`` for a degree past :data:`MAX_FEATURES`,
    whose count is not computed); a one-line ParameterError for a malformed spec."""
    check("d_x", d_x, Interval(1, None, integer=True))
    items = [t.strip() for t in str(spec).split(",") if t.strip()]
    if not items:
        raise ParameterError(f"spec must list at least one family:sizes item; got {spec!r}.")
    out = []
    for item in items:
        family, sep, sizes = item.partition(":")
        family = family.strip()
        if family not in FAMILY_CODES and family.lower() in FAMILY_CODES:
            raise ParameterError(f"family names are lower case: write {family.lower()!r}, not {family!r}.")
        check("family", family, OneOf(tuple(FAMILY_CODES)), "Write e.g. 'poly:1-3,rbf:10-50,fourier:8-64'.")
        if not sep:
            raise ParameterError(f"each item must be family:sizes, e.g. 'rbf:10-50'; got {item!r}.")
        for m in _sizes(family, sizes.strip()):
            n = _family_features(family, m, d_x) if family != "poly" or m <= MAX_FEATURES else math.inf
            out.append((family, m, n))
    return out


def family_sizes(spec: str, d_x: int | None) -> tuple:
    """``((name, n_features), ...)`` of ``spec`` (see :func:`feature_families`) on ``d_x`` state
    dimensions, parsed without building anything; raises a one-line ParameterError for a
    malformed spec or one above :data:`MAX_FEATURES` per candidate or :data:`MAX_TOTAL_FEATURES`
    in all. ``d_x=None`` (not known yet) counts the polynomials at one dimension, the fewest."""
    known = d_x is not None
    d_x = d_x if known else 1
    out = []
    for family, m, n in _spec_items(spec, d_x):
        if n > MAX_FEATURES:
            shown = f"{n:,}" if n < 10**15 else "more than 10^15"
            largest = min(m, MAX_FEATURES)
            while largest > 0 and _family_features(family, largest, d_x) > MAX_FEATURES:
                largest = largest - 1 if family == "poly" else min(largest - 1, MAX_FEATURES - 1)
            on = (f" on {d_x} state dimension{'s' if d_x > 1 else ''}" if known and family == "poly"
                  else "")
            at_least = "" if known or family != "poly" else "at least "
            raise ParameterError(
                f"{family}:{m} has {at_least}{shown} features{on}, more than the limit of "
                f"{MAX_FEATURES:,} per candidate; use at most {family}:{largest}.")
        out.append((f"{family}:{m}", int(n)))
    total = sum(n for _, n in out)
    if total > MAX_TOTAL_FEATURES:
        raise ParameterError(f"spec lists {total:,} features in all, more than the limit of "
                             f"{MAX_TOTAL_FEATURES:,} across the candidates; list fewer or smaller sizes.")
    names = [nm for nm, _ in out]
    if len(set(names)) != len(names):
        dup = next(nm for nm in names if names.count(nm) > 1)
        raise ParameterError(f"spec lists {dup!r} twice; give each family:size once.")
    return tuple(out)


def identified_candidates(spec: str, d_x: int, per_feature: int, samples: int) -> tuple:
    """``(kept, left_out)``: the family:size names of ``spec`` whose mean, ``n_features x
    per_feature`` parameters on ``d_x`` state dimensions, a batch of ``samples`` state-action
    pairs identifies (at most ``samples`` parameters: the weighted MLE's design matrix has rank
    at most ``samples``), and ``((name, n_params), ...)`` of the others, in spec order."""
    kept, left = [], []
    for family, m, n in _spec_items(spec, d_x):
        p = n * per_feature
        if p <= samples:
            kept.append(f"{family}:{m}")
        else:
            left.append((f"{family}:{m}", p))
    return tuple(kept), tuple(left)


def _sizes(family: str, text: str) -> list[int]:
    """``"3"``, ``"1-3"`` or ``"10/25/50"`` as a list of sizes (see :func:`feature_families`)."""
    try:
        if "/" in text:
            sizes = [int(t) for t in text.split("/")]
        elif "-" in text:
            lo, hi = (int(t) for t in text.split("-"))
            if hi < lo:
                raise ValueError
            if family == "poly":
                # each degree is a candidate: past the limit on features in all, never listed
                sizes = list(range(lo, hi + 1)) if hi - lo < MAX_FEATURES else None
            else:
                sizes, k = [], lo
                while k < hi:
                    sizes.append(k)
                    k *= 2
                sizes.append(hi)
        else:
            sizes = [int(text)]
    except ValueError:
        raise ParameterError(
            f"sizes of {family!r} must be 'k', 'a-b' (a <= b) or 'a/b/c' with integers; got {text!r}."
        ) from None
    if sizes is None:
        raise ParameterError(f"poly:{text} lists {hi - lo + 1:,} degrees, more candidates than the limit "
                             f"of {MAX_TOTAL_FEATURES:,} features in all allows; use e.g. poly:1-3.")
    low = 0 if family == "poly" else 1
    if min(sizes) < low:
        raise ParameterError(f"sizes of {family!r} must be >= {low}; got {text!r}.")
    return sizes


def feature_families(spec: str, X, seed: int = 0, rtol: float | None = DEPENDENCE_RTOL) -> tuple:
    """Candidate feature maps across families and sizes from one string, fitted to states ``X``.

    ``spec`` is a comma-separated list of ``family:sizes``, e.g. ``"poly:1-3,rbf:10-50,fourier:8-64"``:

    - ``poly:k`` -- :class:`TotalDegreePolynomial` of degree k;
    - ``rbf:m`` -- :class:`RBF` with m centres uniform in [-2, 2]^d_x (standardized units);
    - ``fourier:m`` -- :class:`Fourier` with m random frequencies.

    Sizes are ``k``, a list ``a/b/c``, or a range ``a-b``: every degree for ``poly``, and
    ``a, 2a, 4a, ... < b`` then ``b`` for ``rbf`` and ``fourier`` (``8-64`` is 8, 16, 32, 64).
    Every map is :meth:`Standardized.fit` on ``X``, so the RBF and Fourier bandwidths are the
    median distance of the standardized states, then :func:`drop_dependent_columns` on ``X``
    with ``rtol`` (None: keep every column): a family that is rank deficient on the states
    (polynomials of Pendulum's ``(cos th, sin th, thdot)``, where ``cos^2 + sin^2 = 1``) becomes
    the :class:`Columns` that span it, so its fits are full rank and its parameter count is
    the model's dimension; a full-rank family is the same map with or without it. The random centres and frequencies of family f
    and size m are drawn from ``default_rng([seed, code(f), m])``: a candidate is the same map
    whatever else the spec lists.

    Parameters
    ----------
    spec : str
    X : array_like (n, d_x)
        States to standardize by and to fit the bandwidths on (e.g. a first batch).
    seed : int >= 0
    rtol : float in (0, 1) or None
        Of :func:`independent_columns` (default :data:`DEPENDENCE_RTOL`).

    Returns
    -------
    tuple of (name, FeatureMap)
        ``name`` is ``"family:size"``, in the order of the spec.
    """
    check("seed", seed, Interval(0, None, integer=True))
    X = as_states(X)
    check_finite("X", X)
    d_x = X.shape[1]
    out = []
    for name, _ in family_sizes(spec, d_x):  # the spec parsed and its sizes bounded first
        family, m = name.split(":")[0], int(name.split(":")[1])
        rng = np.random.default_rng([seed, FAMILY_CODES[family], m])
        if family == "poly":
            base = TotalDegreePolynomial(m, d_x=d_x)
        elif family == "rbf":
            base = RBF.random(d_x, m, rng, low=-2.0, high=2.0)
        else:
            base = Fourier.random(d_x, m, rng)
        fmap = Standardized.fit(base, X)
        out.append((name, fmap if rtol is None else drop_dependent_columns(fmap, X, rtol)))
    return tuple(out)
