"""The README stays a front door, and the built documentation site renders with its figures."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SITE = ROOT / "docs" / "_build" / "html"
README_MAX_LINES = 200


def test_readme_fits_on_three_screens():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, (
        f"README.md has {len(lines)} lines: move the detail into docs/ (at most {README_MAX_LINES})"
    )


def test_readme_links_point_at_files_of_the_repository():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text)
    missing = [t for t in targets if "://" not in t and not (ROOT / t).exists()]
    assert targets and not missing


def test_every_preregistration_is_a_decisions_page():
    pages = " ".join(
        p.read_text(encoding="utf-8") for p in (ROOT / "docs" / "decisions").glob("*.md")
    )
    shown = set(re.findall(r"\{include\}\s+\.\./\.\./benchmarks/(PREREGISTERED\S*\.md)", pages))
    written = {p.name for p in (ROOT / "benchmarks").glob("PREREGISTERED*.md")}
    assert written and written <= shown, f"not on docs/decisions/: {sorted(written - shown)}"


class _Images(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.title = ""
        self._in_title = False

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.images.append(dict(attrs).get("src", ""))
        self._in_title = tag == "title"

    def handle_data(self, data):
        if self._in_title:
            self.title += data

    def handle_endtag(self, tag):
        self._in_title = False


def _needed(thing: str) -> None:
    """Skip with a reason, or fail under CI (where .ci/run installs and builds both)."""
    if os.environ.get("CI"):
        pytest.fail(f"{thing} is absent under CI")
    pytest.skip(f"{thing} is absent")


def _chromium(tmp_path: Path, *arguments: str) -> subprocess.CompletedProcess:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        _needed("chromium (apt-get install chromium)")
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}",
    ]
    return subprocess.run(
        [browser, *flags, *arguments], capture_output=True, text=True, timeout=120, check=False
    )


def test_index_page_renders_with_its_figures(tmp_path):
    index = SITE / "index.html"
    if not index.is_file():
        _needed(f"the built site {index} (bash docs/build.sh)")
    dom = _chromium(tmp_path, "--dump-dom", index.as_uri())
    assert dom.returncode == 0, dom.stderr[-2000:]
    page = _Images()
    page.feed(dom.stdout)
    assert "lpm" in page.title
    figures = [src for src in page.images if "_generated" in src or "_images" in src]
    assert figures, f"no figure on the index page: {page.images}"
    for src in figures:
        path = (index.parent / src).resolve()
        assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", src

    from PIL import Image

    shot = tmp_path / "index.png"
    done = _chromium(tmp_path, "--window-size=1280,1600", f"--screenshot={shot}", index.as_uri())
    assert done.returncode == 0 and shot.is_file(), done.stderr[-2000:]
    pixels = np.asarray(Image.open(shot).convert("RGB"), dtype=int) // 16
    # The figure's commonest coloured shade (not white or grey) must be painted on the page: a
    # page whose image did not load shows only the theme's text and frame.
    figure = np.asarray(Image.open(index.parent / figures[0]).convert("RGB"), dtype=int) // 16
    colours = figure.reshape(-1, 3)
    coloured = colours[np.ptp(colours, axis=1) >= 3]
    values, counts = np.unique(coloured, axis=0, return_counts=True)
    shade = values[np.argmax(counts)]
    on_page = int(np.all(pixels == shade, axis=-1).sum())
    assert on_page > 0.1 * counts.max(), (
        f"the figure's shade {shade * 16} covers {on_page} pixels of the page, "
        f"{counts.max()} of the figure"
    )
