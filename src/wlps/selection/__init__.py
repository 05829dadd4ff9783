"""Model selection: criteria as pure functions of a fit, and ``select_model``.

Names are imported on first use (PEP 562).
"""

from typing import TYPE_CHECKING

from .._lazy import attach

_EXPORTS = {
    ".criteria": ("ic", "wll", "aic", "criterion_from_llf", "get_criterion", "CRITERIA"),
    ".select": ("select_model", "SelectionTable"),
}

__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)

if TYPE_CHECKING:
    from .criteria import CRITERIA, aic, criterion_from_llf, get_criterion, ic, wll
    from .select import SelectionTable, select_model
