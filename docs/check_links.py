"""Check every local link of a built HTML site: the file exists and so does its anchor.

    python docs/check_links.py docs/_build/html

External links (a scheme such as ``https:``) are not followed: the build has no network. Prints
each broken link and exits with status 1 when there is one.
"""

from __future__ import annotations

import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        values = dict(attrs)
        for key in ("id", "name"):
            if values.get(key):
                self.ids.add(values[key])
        for key in ("href", "src"):
            preload = tag == "link" and "preload" in (values.get("rel") or "")
            if values.get(key) and not preload:
                self.links.append(values[key])


def parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8", errors="replace"))
    return page


def broken_links(root: Path) -> list[str]:
    """Each local link under ``root`` whose file or anchor is missing, as 'page: link'."""
    pages = {
        path.resolve(): parse(path)
        for path in root.rglob("*.html")
        if "_static" not in path.relative_to(root).parts  # the theme's templates
    }
    problems = []
    for path, page in sorted(pages.items()):
        for link in page.links:
            parts = urlsplit(link)
            if parts.scheme or parts.netloc or link.startswith(("mailto:", "javascript:", "data:")):
                continue
            target = (path.parent / unquote(parts.path)).resolve() if parts.path else path
            if target.is_dir():
                target = target / "index.html"
            if not target.exists():
                problems.append(f"{path.relative_to(root.resolve())}: {link} (no such file)")
                continue
            if parts.fragment and target.suffix == ".html":
                anchors = pages[target].ids if target in pages else parse(target).ids
                if unquote(parts.fragment) not in anchors:
                    problems.append(f"{path.relative_to(root.resolve())}: {link} (no such anchor)")
    return problems


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/_build/html")
    problems = broken_links(root)
    for line in problems:
        print(line)
    count = sum(len(parse(p).links) for p in root.rglob("*.html") if "_static" not in p.parts)
    print(f"{len(problems)} broken of {count} links in {root}")
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
