"""Sphinx configuration of the wlps API reference (``sphinx-build -W -b html docs/api OUT``).

The reference is generated from the numpydoc docstrings of ``src/wlps``; ``tests/test_docs.py``
builds it with warnings as errors. The page of the top-level names, ``toplevel.rst``, is written
here at every build from ``wlps._EXPORTS``, so a name exported from ``wlps`` is listed without
editing this folder.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "src"))

import wlps  # noqa: E402

project = "wlps"
author = "wlps developers"
release = version = wlps.__version__

extensions = ["sphinx.ext.autodoc", "numpydoc"]
root_doc = "index"
exclude_patterns = ["_build"]
html_theme = "alabaster"
html_static_path: list[str] = []

autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "none"  # the numpydoc Parameters sections carry the types
numpydoc_show_class_members = False  # autodoc :members: lists them once
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

nitpicky = False

# A numpydoc "Unknown section" (or any other numpydoc warning) fails the build as -W does for
# Sphinx's own warnings: numpydoc warns through Python's warnings and would drop the section.
warnings.filterwarnings("error", module=r"numpydoc(\..*)?")


def _accept_weights_section() -> None:
    """Render the docstrings' "Weights" section (STYLE habit 7) as a rubric before "Notes".

    numpydoc knows a fixed list of sections and would drop this one with a warning.
    """
    from numpydoc import docscrape, docscrape_sphinx

    docscrape.NumpyDocString.sections = {**docscrape.NumpyDocString.sections, "Weights": []}
    plain = docscrape_sphinx.SphinxDocString._str_section

    def _str_section(self, name):
        if name == "Notes":
            return plain(self, "Weights") + plain(self, "Notes")
        return plain(self, name)

    docscrape_sphinx.SphinxDocString._str_section = _str_section


_accept_weights_section()


def _drop_foreign_docstrings(app, what, name, obj, options, lines):
    """Leave out a docstring a method inherits from outside wlps (gymnasium's ``Env.step``).

    Those are not numpydoc; the method is still listed, with its signature.
    """
    if what != "method" or getattr(obj, "__doc__", "") is not None:
        return
    owner_path, _, attr = name.rpartition(".")
    module_name, _, cls_name = owner_path.rpartition(".")
    owner = getattr(sys.modules.get(module_name), cls_name, None)
    for base in getattr(owner, "__mro__", ())[1:]:
        member = base.__dict__.get(attr)
        if member is not None and getattr(member, "__doc__", None):
            if not base.__module__.startswith("wlps"):
                lines[:] = []
            return


def setup(app):
    app.connect("autodoc-process-docstring", _drop_foreign_docstrings, priority=100)


def _write_toplevel() -> None:
    lines = [
        "Top-level names (``import wlps``)",
        "=================================",
        "",
        "``wlps`` exports these names lazily (PEP 562: a name's submodule is imported on first",
        "use). Each links to its documentation in the module that defines it.",
        "",
    ]
    for module, names in wlps._EXPORTS.items():
        full = "wlps" + module
        refs = []
        for n in names:  # link to where the object is defined (e.g. a re-exported class)
            home = getattr(getattr(wlps, n), "__module__", None) or full
            refs.append(f":obj:`~{home}.{n}`")
        lines.append(f"- :mod:`{full}`: " + ", ".join(refs))
    # an exported module that no page documents yet (a new one) is documented here
    documented = {
        line.split("::", 1)[1].strip()
        for page in HERE.glob("*.rst")
        if page.name != "toplevel.rst"
        for line in page.read_text().splitlines()
        if line.startswith(".. automodule::")
    }
    for module in wlps._EXPORTS:
        if "wlps" + module not in documented:
            lines += ["", f".. automodule:: wlps{module}"]
    text = "\n".join(lines) + "\n"
    out = HERE / "toplevel.rst"
    if not out.exists() or out.read_text() != text:
        out.write_text(text)


_write_toplevel()
