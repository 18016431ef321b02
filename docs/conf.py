"""Sphinx configuration of hetsim's docs site: the Markdown pages of ``docs/`` (MyST) and
an API reference generated from the docstrings (autodoc with napoleon for the Google
style the code uses). ``make docs`` builds it into ``docs/_build/html`` with warnings as
errors."""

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
