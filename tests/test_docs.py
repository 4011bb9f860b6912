"""The documentation site's own pages (docs/*.md): every Python block on them runs, in page order, each page in one
namespace, and every page the site's navigation names exists (the build itself: `make docs`, mkdocs --strict)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").rglob("*.md"))
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


#: pages whose examples compile solves of their own (~40 s on a cold cache): `make examples` (marker long) runs them
SLOW_PAGES = {"models.md"}


@pytest.mark.parametrize("page", [pytest.param(p, marks=pytest.mark.long) if p.name in SLOW_PAGES else p
                                  for p in PAGES if BLOCK.search(p.read_text())], ids=lambda p: p.name)
def test_code_on_the_page_runs(page):
    ns: dict = {}
    for i, code in enumerate(BLOCK.findall(page.read_text())):
        exec(compile(code, f"{page.name}[block {i}]", "exec"), ns)  # noqa: S102  (the page's own example)


def test_navigation_names_existing_pages():
    nav = re.findall(r":\s*([\w/]+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(), re.M)
    assert nav and all((ROOT / "docs" / p).is_file() for p in nav), nav
    listed = {ROOT / "docs" / p for p in nav}
    assert set(PAGES) <= listed, sorted(str(p) for p in set(PAGES) - listed)
