"""Every ```python block of the guides (docs/guides/*.md) runs as written.

The blocks of one page run in order in one namespace, in a fresh working directory (a block
may write files such as policy.json), so a later block can use what an earlier one defined. A
block preceded by the line ``<!-- no-test -->`` is not run; those are listed by
:func:`test_skipped_blocks_are_few_and_visible`. The README's blocks run in test_readme.py.
Keep the blocks' budgets tiny: this file should take well under a minute.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GUIDES = sorted((ROOT / "docs" / "guides").glob("*.md"))
NO_TEST = "<!-- no-test -->"
BLOCK = re.compile(r"(?P<before>[^\n]*)\n```python\n(?P<code>.*?)```", re.S)


def python_blocks(path: Path) -> list[tuple[int, str, bool]]:
    """(line number, code, run?) of every ```python block of ``path``; run is False after the
    ``<!-- no-test -->`` marker line."""
    text = "\n" + path.read_text()
    out = []
    for m in BLOCK.finditer(text):
        line = text.count("\n", 0, m.start("code"))
        out.append((line, m.group("code"), m.group("before").strip() != NO_TEST))
    return out


def test_the_guides_exist():
    names = {p.name for p in GUIDES}
    assert {"getting-started.md", "your-own-env.md", "choosing-models.md", "reading-results.md",
            "scaling.md"} <= names


@pytest.mark.parametrize("page", GUIDES, ids=lambda p: p.name)
def test_guide_python_blocks_run(page, tmp_path, monkeypatch, capsys):
    blocks = [b for b in python_blocks(page) if b[2]]
    if page.name != "scaling.md":  # every other guide shows Python
        assert blocks, f"{page.name} has no python block"
    monkeypatch.chdir(tmp_path)
    ns: dict = {"__name__": "__doc_example__"}
    for line, code, _ in blocks:
        # compile with the page's line numbers, so that a failure points into the page
        exec(compile("\n" * (line - 1) + code, str(page), "exec"), ns)  # noqa: S102 - our docs
    capsys.readouterr()


def test_skipped_blocks_are_few_and_visible():
    skipped = [f"{p.relative_to(ROOT)}:{line}" for p in [ROOT / "README.md", *GUIDES]
               for line, _, run in python_blocks(p) if not run]
    assert len(skipped) <= 3, f"too many python blocks marked {NO_TEST}: {skipped}"


def test_the_options_table_of_the_docs_is_generated():
    # docs/gymnasium.md carries wlps.training.options_table() between its markers, unedited
    from wlps.training import options_table

    text = (ROOT / "docs" / "gymnasium.md").read_text()
    m = re.search(r"<!-- options-table:[^\n]*-->\n(.*?)\n<!-- /options-table -->", text, re.S)
    assert m, "docs/gymnasium.md lost its options-table markers"
    assert m.group(1) == options_table(), (
        "docs/gymnasium.md's options table differs from wlps.training.options_table(); paste the "
        "output of: python -c 'from wlps.training import options_table as t; print(t())'")
