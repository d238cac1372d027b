"""Sphinx configuration of the documentation site: MyST Markdown pages, numpydoc docstrings through
napoleon, and the pages generated from the code (``_ext/bench_docs.py``): the command-line reference
from the parser, the metric catalogue and the stored files' schema from ``reports.schema``, the
robustness tables from the shipped result files."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(Path(__file__).parent / "_ext")]

project = "response-shaping-bench"
author = "response-shaping-bench developers"
extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "bench_docs",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
exclude_patterns = ["_build"]
myst_heading_anchors = 4
myst_enable_extensions = ["colon_fence"]
napoleon_numpy_docstring = True
napoleon_google_docstring = False
autodoc_member_order = "bysource"
autodoc_typehints = "none"
html_theme = "alabaster"
html_title = project
