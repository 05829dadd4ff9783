"""Model selection: criteria as pure functions of a fit, and ``select_model``."""

from .criteria import CRITERIA, aic, criterion_from_llf, get_criterion, ic, wll
from .select import SelectionTable, select_model

__all__ = ["ic", "wll", "aic", "criterion_from_llf", "get_criterion", "CRITERIA",
           "select_model", "SelectionTable"]
