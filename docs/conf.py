"""Sphinx configuration of the symgbt documentation."""

import symgbt

project = "symgbt"
author = "the symgbt developers"
version = release = symgbt.__version__
extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "undoc-members": False}
exclude_patterns = ["_build", "bench", "bench_u1"]
html_theme = "alabaster"
