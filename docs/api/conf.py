"""Sphinx configuration of vehstab's API reference (built from the docstrings of the
installed package; `sphinx-build -W docs/api docs/_build/api`, run by the test suite)."""

project = "vehstab"
extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon"]
napoleon_numpy_docstring = True
napoleon_google_docstring = False
napoleon_use_rtype = False
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the docstrings carry types and units
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
suppress_warnings = ["ref.python"]  # short cross-references between numpydoc sections
nitpicky = False
html_theme = "alabaster"
exclude_patterns = ["_build"]
napoleon_use_ivar = True  # Attributes as fields: no duplicate descriptions beside autodoc
