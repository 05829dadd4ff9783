"""Policy search: one ask/tell loop base; WLPS, EMPS and baselines as configurations of it."""

from .base import IterationRecord, PolicySearch, SearchResult
from .emps import EMPS
from .proximal import ProximalWLPS
from .weightings import Advantages, ExponentialReturns, RankReturns, ShiftedReturns
from .wlps import WLPS, DiscountedReturns

__all__ = ["PolicySearch", "IterationRecord", "SearchResult", "WLPS", "DiscountedReturns", "EMPS",
           "ProximalWLPS", "Advantages", "ExponentialReturns", "RankReturns", "ShiftedReturns"]
