"""Policy search: one ask/tell loop base; WLPS, EMPS and baselines as configurations of it.

Names are imported on first use (PEP 562), so importing this package costs nothing until a
method is used (the weightings need scipy; the batched kernel needs numba).
"""

from typing import TYPE_CHECKING

from .._lazy import attach

_EXPORTS = {
    ".base": ("PolicySearch", "IterationRecord", "SearchResult"),
    ".wlps": ("WLPS", "DiscountedReturns"),
    ".emps": ("EMPS",),
    ".proximal": ("ProximalWLPS",),
    ".parameter": ("ParameterWLPS",),
    ".selecting": ("SelectingWLPS", "compare_chains"),
    ".weightings": ("Advantages", "ExponentialReturns", "RankReturns", "ShiftedReturns"),
}

__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)

if TYPE_CHECKING:
    from .base import IterationRecord, PolicySearch, SearchResult
    from .emps import EMPS
    from .parameter import ParameterWLPS
    from .proximal import ProximalWLPS
    from .selecting import SelectingWLPS, compare_chains
    from .weightings import Advantages, ExponentialReturns, RankReturns, ShiftedReturns
    from .wlps import WLPS, DiscountedReturns
