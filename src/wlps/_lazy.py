"""Lazy package attributes (PEP 562), so that ``import wlps`` costs milliseconds.

A package lists its public names and the submodule each one lives in; the submodule is imported
on first access, and the value is cached in the package namespace. So ``import wlps`` imports
neither scipy nor matplotlib, numba or joblib; ``from wlps import WLPS`` imports exactly what
``WLPS`` needs. Static tools see the same names through an ``if TYPE_CHECKING:`` block in each
package.

:func:`on_import` runs a callback once another package has been imported, without importing
it: ``import wlps`` registers the Gymnasium ids this way (see :mod:`wlps.envs.registration`).
"""

from __future__ import annotations

import importlib
import sys

__all__ = ["attach", "on_import"]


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


def on_import(name: str, callback) -> None:
    """Call ``callback()`` once the top-level package ``name`` is imported, without importing it.

    Now if ``name`` is imported already; else right after its import completes, through a
    :data:`sys.meta_path` finder that finds ``name`` with the other finders, runs its loader
    unchanged and then the callback, and removes itself (the module keeps its own loader). An
    exception of the callback becomes a warning: it never breaks the import of ``name``.
    """
    if name in sys.modules:
        _call(name, callback)
    else:
        sys.meta_path.insert(0, _AfterImport(name, callback))


def _call(name, callback) -> None:
    try:
        callback()
    except Exception as e:  # noqa: BLE001 - the import of `name` must not fail because of us
        import warnings

        warnings.warn(f"wlps: the hook run after importing {name} failed: {type(e).__name__}: {e}",
                      RuntimeWarning, stacklevel=2)


class _AfterImport:
    """A meta path finder for one module name: its spec (found by the other finders), with a
    loader that calls back after executing the module. It stays in place until the module is
    executed, so a mere ``importlib.util.find_spec`` probe does not disarm it."""

    def __init__(self, name, callback):
        self.name, self.callback, self._finding = name, callback, False

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name or self._finding:
            return None
        import importlib.util  # here, not at `import wlps`: it costs ~1 ms there

        self._finding = True
        try:
            spec = importlib.util.find_spec(fullname)  # the other finders: this one answers None
        finally:
            self._finding = False
        if spec is not None and hasattr(spec.loader, "exec_module"):
            spec.loader = _ThenCall(spec.loader, self)
        return spec


class _ThenCall:
    """A loader that executes the module with ``loader`` (restored as the module's own loader),
    removes the finder, then calls back; every other attribute is ``loader``'s."""

    def __init__(self, loader, finder):
        self._loader, self._finder = loader, finder

    def __getattr__(self, attr):
        return getattr(self._loader, attr)

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        module.__loader__ = module.__spec__.loader = self._loader
        self._loader.exec_module(module)
        if self._finder in sys.meta_path:
            sys.meta_path.remove(self._finder)
        _call(self._finder.name, self._finder.callback)
