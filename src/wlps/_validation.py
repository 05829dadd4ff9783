"""Typed errors and declarative parameter constraints.

Every public constructor and CLI flag checks its arguments through :func:`check`, so a
bad value gets one wording everywhere: ``"<name> must be <constraint>; got <value>. <fix>"``.
The exceptions subclass the builtin a caller would expect (``ValueError``/``TypeError``),
so ``except ValueError`` keeps working.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

__all__ = [
    "WlpsError",
    "ParameterError",
    "ParameterTypeError",
    "ShapeError",
    "NonFiniteError",
    "InvalidWeightsError",
    "RankDeficientError",
    "WlpsWarning",
    "DefaultsAdjustedWarning",
    "UnidentifiedCandidateWarning",
    "caller_stacklevel",
    "Interval",
    "OneOf",
    "check",
    "check_finite",
    "check_kwargs",
    "as_real",
    "check_beta",
    "parse_int_list",
    "BETA",
    "EPISODE_BETA",
]


class WlpsError(Exception):
    """Base class of every error wlps raises on purpose."""


class ParameterError(WlpsError, ValueError):
    """A parameter value is outside its documented domain."""


class ParameterTypeError(WlpsError, TypeError):
    """A parameter has the wrong type (e.g. a string where a number is needed)."""


class ShapeError(ParameterError):
    """Array shapes do not match."""


class NonFiniteError(ParameterError):
    """An input array holds NaN or inf."""


class InvalidWeightsError(ParameterError):
    """Reward weights cannot define a weighted likelihood (negative, non-finite or all zero)."""


class RankDeficientError(ParameterError):
    """The weighted design matrix does not have full column rank."""


class WlpsWarning(UserWarning):
    """Base class of every warning wlps issues on purpose (``wlps`` commands print it in one line)."""


class DefaultsAdjustedWarning(WlpsWarning):
    """A default was adjusted to the task (e.g. candidates left out of the default set); the
    run goes on with the adjusted setting, which its record shows."""


class UnidentifiedCandidateWarning(WlpsWarning):
    """A candidate you named has more free parameters than a batch has samples, so its weighted
    MLE is not identified by a batch; the run goes on with it, as asked."""


def caller_stacklevel() -> int:
    """The ``stacklevel`` that points a warning at the first frame outside the wlps package, the
    user's line, however deep in wlps it is issued (through ``Agent``, ``for_task`` or the CLI):
    as pandas' ``find_stack_level``. Call it in the ``warnings.warn(...)`` call itself."""
    import inspect
    import os

    package = os.path.dirname(os.path.abspath(__file__)) + os.sep
    frame, level = inspect.currentframe(), 0
    try:
        frame = frame.f_back  # the function issuing the warning is level 1
        while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(package):
            frame, level = frame.f_back, level + 1
        outside = frame is not None
    finally:
        del frame
    return level + 1 if outside else 1  # every frame in wlps (e.g. `python -m wlps`): the issuer


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return repr(value)
    return str(value)


@dataclass(frozen=True)
class Interval:
    """A numeric constraint ``low <(=) value <(=) high``; ``integer=True`` also requires an int."""

    low: float | None = None
    high: float | None = None
    closed: str = "both"  # "both", "left", "right", "neither"
    integer: bool = False
    allow_inf: bool = False

    def describe(self) -> str:
        kind = "an integer" if self.integer else ("a number" if self.allow_inf else "a finite number")
        if self.low is None and self.high is None:
            return f"{kind}"
        if self.high is None:
            op = ">=" if self.closed in ("both", "left") else ">"
            return f"{kind} {op} {self.low:g}"
        if self.low is None:
            op = "<=" if self.closed in ("both", "right") else "<"
            return f"{kind} {op} {self.high:g}"
        lb = "[" if self.closed in ("both", "left") else "("
        rb = "]" if self.closed in ("both", "right") else ")"
        return f"{kind} in {lb}{self.low:g}, {self.high:g}{rb}"

    def accepts(self, value: Any) -> bool:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return False
        if self.integer and not isinstance(value, numbers.Integral):
            return False
        v = float(value)
        if math.isnan(v):
            return False
        if self.low is not None:
            if self.closed in ("both", "left"):
                if v < self.low:
                    return False
            elif v <= self.low:
                return False
        if self.high is not None:
            if self.closed in ("both", "right"):
                if v > self.high:
                    return False
            elif v >= self.high:
                return False
        if not self.allow_inf and not math.isfinite(v):
            return False
        return True


@dataclass(frozen=True)
class OneOf:
    """A value from a fixed set of options."""

    options: tuple

    def describe(self) -> str:
        return "one of " + ", ".join(_fmt(o) for o in self.options)

    def accepts(self, value: Any) -> bool:
        try:
            return value in self.options
        except TypeError:
            return False


def _suggest(value: Any, options: Iterable[Any]) -> str:
    import difflib

    if not isinstance(value, str):
        return ""
    # always offer the closest option: a wrong name is better answered with a guess
    close = difflib.get_close_matches(value, [str(o) for o in options], n=1, cutoff=0.0)
    return f" Did you mean {close[0]!r}?" if close else ""


def check(name: str, value: Any, constraint: Interval | OneOf, fix: str = "") -> Any:
    """Return ``value`` if it satisfies ``constraint``, else raise a one-line typed error.

    Raises
    ------
    ParameterTypeError
        When a numeric constraint gets a non-number.
    ParameterError
        When the value is outside the constraint.
    """
    if constraint.accepts(value):
        return value
    tail = f" {fix}" if fix else ""
    if isinstance(constraint, Interval):
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ParameterTypeError(
                f"{name} must be {constraint.describe()}; got {_fmt(value)} "
                f"of type {type(value).__name__}.{tail}"
            )
        if constraint.integer and not isinstance(value, numbers.Integral):
            raise ParameterTypeError(f"{name} must be {constraint.describe()}; got {_fmt(value)}.{tail}")
    elif isinstance(constraint, OneOf):
        tail = _suggest(value, constraint.options) + tail
    raise ParameterError(f"{name} must be {constraint.describe()}; got {_fmt(value)}.{tail}")


#: The discount of ``Q^beta`` (eq. 7), and of an episode's return where 1 (undiscounted) is allowed:
#: one constraint and one fix text each, for every ``beta`` of the library.
BETA = Interval(0.0, 1.0, closed="left")
BETA_FIX = "Use 0 <= beta < 1 (paper: 0.99)."
EPISODE_BETA = Interval(0.0, 1.0)
EPISODE_BETA_FIX = "Use 0 <= beta <= 1 (1: undiscounted returns)."


def check_beta(value, *, episodic: bool = False, name: str = "beta"):
    """``value`` if it is a valid discount (:data:`BETA`; with ``episodic`` the discount of a
    whole episode's return, where 1 is allowed: :data:`EPISODE_BETA`), else the one-line error
    of :func:`check` with the one fix text."""
    if episodic:
        return check(name, value, EPISODE_BETA, EPISODE_BETA_FIX)
    return check(name, value, BETA, BETA_FIX)


def parse_int_list(name: str, text: str, *, example: str, list_example: str, limit: int | None = None,
                   limit_why: str = "") -> tuple:
    """The one parser of integer-list flags (``--seeds``, ``--orders``): ``"a-b"`` ->
    ``(a, ..., b)``, ``"a,b,c"`` -> ``(a, b, c)``. A one-line ParameterError for anything else, an
    empty range, or more than ``limit`` values (checked before the tuple is built)."""
    try:
        body = text.strip()
        if "-" in body.lstrip("-"):
            lo, hi = (int(v) for v in body.split("-", 1))
            values = range(lo, hi + 1)
        else:
            values = [int(v) for v in body.split(",")]
    except ValueError:
        raise ParameterError(f"{name} must be a range such as {example} or a list such as "
                             f"{list_example}; got {text!r}.") from None
    if limit is not None and len(values) > limit:
        raise ParameterError(f"{name}: {text} lists {len(values):,} values, more than the limit of {limit:,}"
                             f"{limit_why}; use e.g. {example}.")
    if not len(values):
        raise ParameterError(f"{name}: the range {text!r} is empty; write it low-high, e.g. {example}.")
    return tuple(values)


def as_real(name: str, value, fix: str = "") -> np.ndarray:
    """``value`` as a float array; complex values (whose imaginary part a cast to float drops
    with only a warning) and non-numbers raise :class:`ParameterTypeError`."""
    a = np.asarray(value)
    tail = f" {fix}" if fix else ""
    if np.iscomplexobj(a) or (a.dtype.kind == "O" and any(isinstance(v, complex) for v in a.flat)):
        raise ParameterTypeError(
            f"{name} must be real; got complex values (a cast to float would drop their imaginary "
            f"part). Pass {name}.real if that is what you mean.{tail}")
    try:
        if a.dtype.kind in "biufO":  # object: Python numbers such as Fraction or Decimal
            return a.astype(float, copy=False)
    except (TypeError, ValueError):
        pass
    raise ParameterTypeError(f"{name} must be an array of numbers; got dtype {a.dtype}.{tail}")


def check_finite(name: str, array: np.ndarray, fix: str = "") -> np.ndarray:
    """Raise :class:`NonFiniteError` naming how many entries of ``array`` are NaN/inf and where
    (and :class:`ParameterTypeError` for complex values, see :func:`as_real`)."""
    array = np.asarray(array)
    if np.iscomplexobj(array):
        as_real(name, array, fix)
    bad = ~np.isfinite(array)
    if bad.any():
        flat = np.flatnonzero(bad.ravel())
        first = np.unravel_index(flat[0], array.shape)
        where = first[0] if len(first) == 1 else tuple(int(i) for i in first)
        tail = f" {fix}" if fix else ""
        raise NonFiniteError(
            f"{name} must be finite; {flat.size} of {array.size} are nan or inf "
            f"(first at index {where}).{tail}"
        )
    return array


def check_kwargs(owner: str, kwargs: dict, allowed: Iterable[str]) -> None:
    """Raise ``TypeError`` for unknown keyword arguments, with a 'did you mean'."""
    allowed = list(allowed)
    for key in kwargs:
        if key not in allowed:
            raise ParameterTypeError(
                f"{owner} got an unexpected keyword argument {key!r}.{_suggest(key, allowed)}"
            )
