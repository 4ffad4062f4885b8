"""Sphinx configuration: docs/*.md (MyST) and the API reference from the docstrings (numpydoc).

``make docs`` builds it offline with warnings as errors into build/docs.
"""

from __future__ import annotations

import importlib.metadata

project = "fdo"
author = "the fdo authors"
release = importlib.metadata.version("fdo")
version = release

extensions = [
    "myst_parser",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build"]

# The docs link to source files of the repository (benchmarks/, examples/, tests/), which are
# not pages of the site: MyST leaves those links as they are instead of warning.
# The scenario reference's TOML block is schematic (``[[...], ...]``), so it is highlighted
# leniently rather than as an error.
suppress_warnings = ["myst.xref_missing", "misc.highlighting_failure"]
myst_heading_anchors = 4
myst_enable_extensions = ["dollarmath"]

autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "none"  # numpydoc's Parameters sections say the types
# Class members are documented by autodoc itself; numpydoc's summary tables of them would
# need autosummary stub pages.
numpydoc_show_class_members = False
numpydoc_xref_param_type = False

html_theme = "alabaster"
html_title = "fdo"
html_static_path: list[str] = []
