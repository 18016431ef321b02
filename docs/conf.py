"""Sphinx configuration of hetsim's docs site: the Markdown pages of ``docs/`` (MyST) and
an API reference generated from the docstrings (autodoc with napoleon for the Google
style the code uses). ``make docs`` builds it into ``docs/_build/html`` with warnings as
errors.

The reference's pages do not list modules by hand: ``.. package-modules:: NAME`` (below)
expands, at build time, to an ``automodule`` for the package and every public module and
subpackage found in its files, so a module that is moved or added cannot be missed."""

from __future__ import annotations

from pathlib import Path

from docutils import nodes
from docutils.parsers.rst import directives
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective

ROOT = Path(__file__).resolve().parent.parent

project = "hetsim"
author = "the hetsim developers"
extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "sphinxcontrib.mermaid",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
exclude_patterns = ["_build"]
html_theme = "furo"
html_title = "hetsim"
myst_heading_anchors = 3
# The pages' ```mermaid fences (which GitHub draws too) become mermaid diagrams.
myst_fence_as_directive = ["mermaid"]
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
# Names in signatures that Sphinx cannot link (third-party types) are not errors.
nitpicky = False
suppress_warnings = ["myst.xref_missing"]


def package_modules(package: str) -> list[str]:
    """The dotted names of ``package`` and of its public modules and subpackages, from
    the files under ``ROOT/package`` (a folder without ``__init__.py`` is no package; a
    name starting with ``_``, ``__main__`` included, is private), the package first and
    the rest sorted."""
    top = ROOT / package
    if not (top / "__init__.py").is_file():
        raise ValueError(f"package-modules: {package!r} is no package under {ROOT}")
    names = []
    for path in sorted(top.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        folders = parts[:-1]
        if any(
            not (ROOT.joinpath(*folders[: i + 1]) / "__init__.py").is_file()
            for i in range(len(folders))
        ):
            continue
        if parts[-1] == "__init__":
            parts = folders
        elif parts[-1].startswith("_"):
            continue
        if any(part.startswith("_") for part in parts):
            continue
        names.append(".".join(parts))
    return sorted(names, key=lambda name: (name != package, name))


class PackageModules(SphinxDirective):
    """``.. package-modules:: NAME``: ``automodule`` for package ``NAME`` and each of its
    modules (:func:`package_modules`), every name documented in the module that defines
    it; ``:exclude:`` takes names to leave out."""

    required_arguments = 1
    option_spec = {"exclude": directives.unchanged}

    def run(self) -> list[nodes.Node]:
        package = self.arguments[0]
        excluded = set((self.options.get("exclude") or "").split())
        lines: list[str] = []
        for name in package_modules(package):
            if name in excluded:
                continue
            # Each name once, where it is defined: a package's __all__ re-exports names
            # that its modules document.
            lines += [f".. automodule:: {name}", "   :ignore-module-all:", ""]
        for path in (ROOT / package).rglob("*.py"):
            self.env.note_dependency(str(path))
        holder = nodes.Element()
        self.state.nested_parse(StringList(lines, source=f"package-modules {package}"), 0, holder)
        return holder.children


def setup(app):
    app.add_directive("package-modules", PackageModules)
    return {"parallel_read_safe": True}
