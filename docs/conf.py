"""Sphinx configuration of the symgbt documentation."""

import sys
from pathlib import Path

import symgbt

sys.path.insert(0, str(Path(__file__).parent / "_ext"))

project = "symgbt"
author = "the symgbt developers"
version = release = symgbt.__version__
extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "myst_parser", "mathml"]
# formulas as MathML at build time (docs/_ext/mathml.py): no MathJax, no network
html_math_renderer = "mathml"
# the benchmark tables are markdown files written by the benchmarks, included as tables
source_suffix = {".rst": "restructuredtext"}
myst_enable_extensions = []
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "undoc-members": False}
exclude_patterns = ["_build", "bench", "bench_u1", "_ext"]
html_theme = "alabaster"
html_static_path = ["_static"]
html_css_files = ["symgbt.css"]
html_theme_options = {"page_width": "1180px"}
