"""Sphinx configuration of the lpm documentation (build: ``bash docs/build.sh``)."""

from __future__ import annotations

import pkgutil
from pathlib import Path

import lpm
import metaheur

project = "lpm"
author = "the lpm developers"
release = lpm.__version__
version = release

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
]
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3

# Notebooks: copied from ../notebooks by build.sh and executed at the build with small budgets
# (LPM_EPOCHS from the environment); an error in a cell fails the build.
nb_execution_mode = "force"
nb_execution_timeout = 900
nb_execution_raise_on_error = True
nb_execution_show_tb = True

exclude_patterns = ["_build", "_generated/**", "**.ipynb_checkpoints"]
# The generated pages are included into others; each starts at H2.
suppress_warnings = [
    "myst.header",
    # A short name (``name``, ``Pulse``) that two documented classes define: Sphinx picks one.
    "ref.python",
]

# Every cross-reference must resolve (the build runs with -W): the internal link check.
nitpicky = True
nitpick_ignore_regex = [
    # Types of other packages: there is no network for intersphinx inventories.
    (r"py:(class|obj|data)", r"(np|numpy|ca|casadi|pd|pandas|plt|matplotlib|dask|distributed)\..*"),
    (r"py:(class|obj|data)", r"(Path|pathlib\.Path|Callable|Sequence|Mapping|Iterable|Iterator)"),
    (r"py:(class|obj|data)", r"(collections\.abc|typing|concurrent\.futures|threading)\..*"),
    # Type prose of numpydoc docstrings ("sequence of str", '{"exact", "smooth"}', "km/h").
    (r"py:class", r"[a-z_ -]+|.*[\s{}\"'/()\[\],:=].*"),
    (r"py:class", r"(argparse|json|os|subprocess)\..*|Index|[0-9;]+"),
    # Module constants are documented in their module's text, not as separate objects.
    (r"py:data", r"(.*\.)?[A-Z][A-Z0-9_]+"),
    # Two references in modules other work owns now (issues 25, 28): fixed there, not here.
    (r"py:(attr|meth)", r"lpm\.analysis\.sensitivity\.Statistics\.level_dof|Effect\.start_ranges"),
    # Short references in lpm.analysis.rules and .where, modules the lead is still changing:
    # residual_hint is lpm.analysis.hint.residual_hint; verification_mispredicted is a key of
    # lpm.analysis.where.unexplained_block's answer, not a function. Fixed there, not here.
    (r"py:func", r"verification_mispredicted|residual_hint"),
    # Private helpers named in docstrings are not documented.
    (r"py:(func|meth|data|attr|class)", r"(.*\.)?_[A-Za-z0-9_]+"),
]

autodoc_default_options = {"members": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
napoleon_numpy_docstring = True
napoleon_google_docstring = False

html_theme = "pydata_sphinx_theme"
html_title = f"lpm {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "footer_start": ["copyright"],
}
html_static_path: list[str] = []


def _escape_bars(app, what, name, obj, options, lines):
    """The docstrings write absolute values as |x|, never reStructuredText substitutions:
    escape each bar outside ``literal`` spans so that |x| reads as it is written."""
    for i, line in enumerate(lines):
        parts = line.split("``")
        lines[i] = "``".join(p if k % 2 else p.replace("|", "\\|") for k, p in enumerate(parts))


def _api_reference(path: Path) -> None:
    """Write the API page's reference: one section per module of lpm and metaheur, in name
    order, the packages' own names (re-exports) left to their modules."""
    text = []
    for package in (lpm, metaheur):
        found = pkgutil.walk_packages(package.__path__, prefix=package.__name__ + ".")
        for name in [package.__name__, *sorted(m.name for m in found)]:
            options = "   :no-members:\n" if name == package.__name__ else ""
            text.append(f"### `{name}`\n\n```{{eval-rst}}\n.. automodule:: {name}\n{options}```\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(text), encoding="utf-8")


_api_reference(Path(__file__).resolve().parent / "_generated" / "api_reference.md")


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars)
