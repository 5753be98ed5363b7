"""MkDocs hooks: the README is the site's home page and ``benchmarks/RESULTS.md`` a page of it, from their one copy.

Links are written for GitHub, relative to the file that holds them
(``docs/search.md`` in the README, ``../benchmarks/RESULTS.md`` in a docs
page); :func:`on_page_markdown` rewrites those that point at a page of the
site into links between the site's pages, and leaves every other link for
``mkdocs build --strict`` to report.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

#: Pages of the site that live outside ``docs/``: the site's path -> the repository's.
PAGES = {"index.md": "README.md", "results.md": "benchmarks/RESULTS.md"}

LINK = re.compile(r"(\]\()([^)\s#]+)(#[^)\s]*)?(\))")


def on_files(files: Any, config: Any) -> Any:
    """Add the pages that live outside ``docs/``."""
    from mkdocs.structure.files import File

    for uri, source in PAGES.items():
        files.append(File.generated(config, uri, abs_src_path=str(ROOT / source)))
    return files


def site_link(target: str, page_uri: str) -> str | None:
    """``target``, a link in the page the site serves as ``page_uri``, as a link between the site's pages.

    ``None`` when it points at no page or file of the site (an external
    link, or a file outside ``docs/``).
    """
    if "://" in target or target.startswith(("mailto:", "/")):
        return None
    source = PAGES.get(page_uri, f"docs/{page_uri}")
    repo = posixpath.normpath(posixpath.join(posixpath.dirname(source), target))
    site = {path: uri for uri, path in PAGES.items()}.get(repo)
    if site is None and repo.startswith("docs/"):
        site = repo.removeprefix("docs/")
    if site is None:
        return None
    return posixpath.relpath(site, posixpath.dirname(page_uri) or ".")


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """Rewrite the page's links to the site's pages and images."""

    def fix(match: re.Match[str]) -> str:
        link = site_link(match.group(2), page.file.src_uri)
        if link is None:
            return match.group(0)
        return match.group(1) + link + (match.group(3) or "") + match.group(4)

    return LINK.sub(fix, markdown)
