"""Lazy package attributes (PEP 562), so that ``import wlps`` costs milliseconds.

A package lists its public names and the submodule each one lives in; the submodule is imported
on first access, and the value is cached in the package namespace. So ``import wlps`` imports
neither scipy nor matplotlib, numba or joblib; ``from wlps import WLPS`` imports exactly what
``WLPS`` needs. Static tools see the same names through an ``if TYPE_CHECKING:`` block in each
package.
"""

from __future__ import annotations

import importlib
import sys

__all__ = ["attach"]


def attach(package: str, exports: dict[str, tuple[str, ...]]):
    """Return ``(__getattr__, __dir__, __all__)`` for ``package``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    exports : dict
        Submodule (relative, e.g. ``".search.wlps"``) -> the public names it defines.
    """
    where = {name: mod for mod, names in exports.items() for name in names}
    names = list(where)

    def __getattr__(name: str):
        mod = where.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(mod, package), name)
        setattr(sys.modules[package], name, value)  # later accesses skip __getattr__
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(names))

    return __getattr__, __dir__, names

