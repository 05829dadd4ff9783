"""The API reference (docs/api) builds with warnings as errors, and the docs' links resolve."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"


def test_api_reference_builds_without_warnings(tmp_path):
    # sphinx and numpydoc are in the test extra; a missing one fails here, never skips
    import numpydoc  # noqa: F401
    import sphinx  # noqa: F401

    out = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(API),
         str(tmp_path / "html")],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )
    assert out.returncode == 0, f"sphinx-build failed:\n{out.stdout}\n{out.stderr}"
    # every module the index lists was documented (autodoc warns on an import error, but check)
    pages = {p.stem for p in (tmp_path / "html").glob("*.html")}
    for name in ("toplevel", "estimation", "selection", "policy_search", "policies", "features",
                 "envs", "rollout"):
        assert name in pages, f"docs/api built no {name}.html"
    search = (tmp_path / "html" / "policy_search.html").read_text()
    for anchor in ("wlps.search.race.Race", "wlps.search.driver.drive", "wlps.search.wlps.WLPS"):
        assert f'id="{anchor}"' in search, f"{anchor} is not in the API reference"


# [text](target) outside code; images too. Absolute URLs and pure #anchors are not checked.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def _strip_code(text: str) -> str:
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return re.sub(r"`[^`\n]*`", "", text)


def _anchors(md: Path) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces to '-',
    a repeated heading suffixed -1, -2, ..."""
    seen: dict[str, int] = {}
    out = set()
    for heading in re.findall(r"^#{1,6} +(.+?) *$", re.sub(r"```.*?```", "", md.read_text(), flags=re.S), re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_every_relative_markdown_link_resolves():
    broken = []
    for md in _markdown_files():
        for target in LINK.findall(_strip_code(md.read_text())):
            if re.match(r"[a-z][a-z0-9+.-]*:", target):
                continue  # http(s):, mailto:
            path, _, anchor = target.partition("#")
            dest = (md.parent / path) if path else md
            if not dest.exists():
                broken.append(f"{md.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                broken.append(f"{md.relative_to(ROOT)}: {target} (no such heading)")
    assert not broken, "links that do not resolve:\n" + "\n".join(broken)


def test_the_link_check_sees_links():
    # the test above cannot pass vacuously: the README links into docs/
    assert len(LINK.findall(_strip_code((ROOT / "README.md").read_text()))) >= 5
