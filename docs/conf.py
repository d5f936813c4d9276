"""Sphinx configuration for the mjls documentation.

Build (from the repository root)::

    sphinx-build -W --keep-going -q -b html docs docs/_build/html

The build works offline.  Links into the python-control, NumPy, SciPy, cvxpy, filterpy,
Matplotlib and Python documentation (intersphinx) need their inventories from the web, so
they are switched on only when the environment variable ``MJLS_DOCS_ONLINE=1`` is set.
Gallery notebooks are executed on every build (``MJLS_DOCS_EXECUTE=cache`` reuses results
whose code did not change, ``off`` skips execution while editing prose).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
# The notebook kernels are separate processes: they import the same checkout as autodoc.
os.environ["PYTHONPATH"] = os.pathsep.join(
    filter(None, [str(HERE.parent), os.environ.get("PYTHONPATH")]))

import mjls  # noqa: E402

# -- Project information -----------------------------------------------------------------------
project = "mjls"
author = "The mjls developers"
copyright = "The mjls developers"
release = mjls.__version__
version = ".".join(release.split(".")[:2])

# -- General configuration ---------------------------------------------------------------------
ONLINE = os.environ.get("MJLS_DOCS_ONLINE", "0") == "1"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    # Ships MathJax inside the built site, so equations render with no network access.
    "sphinx-mathjax-offline",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_nb",
]
if ONLINE:
    extensions.append("sphinx.ext.intersphinx")

# Offline: intersphinx is not loaded at all, so no inventory is requested and no warning is
# emitted; cross-references to other projects then render as plain code.
intersphinx_mapping = {
    "python": ("https://docs.python.org/3", None),
    "numpy": ("https://numpy.org/doc/stable/", None),
    "scipy": ("https://docs.scipy.org/doc/scipy/", None),
    "matplotlib": ("https://matplotlib.org/stable/", None),
    "control": ("https://python-control.readthedocs.io/en/latest/", None),
    "cvxpy": ("https://www.cvxpy.org/", None),
    "filterpy": ("https://filterpy.readthedocs.io/en/latest/", None),
    "dask": ("https://docs.dask.org/en/stable/", None),
    "distributed": ("https://distributed.dask.org/en/stable/", None),
}
intersphinx_timeout = 10

templates_path = ["_templates"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}
root_doc = "index"
exclude_patterns = ["_build", "jupyter_execute", "Thumbs.db", ".DS_Store", "**.ipynb_checkpoints"]
default_role = "py:obj"
pygments_style = "sphinx"

# -- API reference (autosummary + numpydoc, as python-control does) ---------------------------
autosummary_generate = True
autosummary_imported_members = True
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_attributes_as_param_list = True
numpydoc_validation_checks: set[str] = set()

# -- MyST and notebooks --------------------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

_execute = os.environ.get("MJLS_DOCS_EXECUTE", "force")
if _execute not in ("force", "cache", "off"):
    raise ValueError(f"MJLS_DOCS_EXECUTE must be 'force', 'cache' or 'off', got {_execute!r}")
nb_execution_mode = _execute
if _execute == "off":
    # Without a kernel a notebook that does not name its language has no source lexer.
    suppress_warnings = ["myst-nb.lexer"]
nb_execution_timeout = 240
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True
# Markdown outputs (e.g. metric tables) are parsed as MyST, which has tables.
nb_render_markdown_format = "myst"
nb_execution_excludepatterns: list[str] = []
# A warning or any other text a cell writes to stderr is an error of the build: a page
# whose code warns (a 0/0, a deprecation, a solver complaint) does not get published.
nb_output_stderr = "error"


def _encrypt_kernel_transport() -> None:
    """Have the kernel manager provision CurveZMQ keys for the notebook kernels.

    The kernels talk to the build over local TCP sockets.  jupyter_client leaves them
    unencrypted unless its ``KernelManager.transport_encryption`` policy says otherwise,
    and each kernel then logs a warning that the channel is plain text.  myst-nb creates
    its kernel managers with no configuration of ours, so the policy is set as the class
    default: ``"auto"`` provisions keys whenever the kernelspec declares CurveZMQ support
    (ipykernel's does) and changes nothing for a kernel that does not.
    """
    try:
        import zmq
        from jupyter_client.manager import KernelManager
    except ImportError:  # no kernel machinery installed: nothing is executed anyway
        return
    trait = KernelManager.class_traits().get("transport_encryption")
    if trait is not None and zmq.has("curve"):
        trait.default_value = "auto"


_encrypt_kernel_transport()

# -- HTML ----------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"mjls {release}"
html_static_path = ["_static"]
html_css_files = ["mjls.css"]
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "header_links_before_dropdown": 6,
    "secondary_sidebar_items": ["page-toc", "sourcelink"],
}
html_sidebars = {"index": [], "installation": [], "getting_started": [], "bibliography": [],
                 "developer/architecture": []}
html_show_sourcelink = True
