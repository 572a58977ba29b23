"""Sphinx configuration of the granular documentation.

Build (from the repository root, with the extensions built in place and
``pip install -e ".[docs]"``)::

    python setup.py build_ext --inplace
    python -m sphinx -W -b html docs docs/_build/html       # the pages and the gallery
    python -m sphinx -W -b doctest docs docs/_build/doctest # run every listing
    python -m sphinx -W -b html -D plot_gallery=0 docs out  # the pages, examples not run

Besides Sphinx's own extensions (autodoc, napoleon, mathjax, doctest,
viewcode) the site uses the packages of the ``docs`` extra: the furo theme,
sphinx-mathjax-offline (MathJax is copied into the build, so the maths renders
without a network), myst-parser (the Markdown result tables render as tables)
and sphinx-gallery (the examples, each run in its small mode, with the
pictures it draws).  Three small directives are defined at the bottom of this
file so that the documentation builds whatever stage the tree is at:

``granular-automodule``
    autodoc of a module *if it can be imported*, otherwise a short note.
``optional-literalinclude``
    a ``literalinclude`` of a file of the repository if it exists, otherwise
    a note naming the file.
``report-figures``
    the PNG files found under ``docs/_static`` matching a pattern (none: a
    note saying so).
"""

from __future__ import annotations

import glob
import importlib
import importlib.util
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for _path in (ROOT, HERE):
    if _path not in sys.path:
        sys.path.insert(0, _path)

# -- project -----------------------------------------------------------------

project = "granular"
author = "granular contributors"
copyright = "granular contributors"
try:
    import granular as _granular

    release = version = _granular.__version__
except Exception:  # pragma: no cover - the docs still build
    release = version = "unknown"

# -- general -----------------------------------------------------------------

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",
    "sphinx.ext.doctest",
    "sphinx.ext.viewcode",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

root_doc = "index"
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
# _static holds generated tables (Markdown) that pages include, not pages
exclude_patterns = ["_build", "_static", "Thumbs.db", ".DS_Store", "architecture.md",
                    "**/.ipynb_checkpoints", "auto_examples/*.md"]
myst_heading_anchors = 3
templates_path = []
pygments_style = "sphinx"
nitpicky = False

# -- autodoc -----------------------------------------------------------------

autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "signature"
autodoc_preserve_defaults = True
autoclass_content = "class"
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
# heavy optional imports are not needed to read docstrings
autodoc_mock_imports = [name for name in ("pyvista", "vtk", "imageio", "imageio_ffmpeg")
                        if importlib.util.find_spec(name) is None]

#: the modules of the API reference, in order; absent ones are skipped
API_MODULES = [
    "granular",
    "granular.scene",
    "granular.containers",
    "granular.drives",
    "granular.drives.piecewise",
    "granular.plausibility",
    "granular.simulation",
    "granular.ledger",
    "granular.boundaries",
    "granular.rules",
    "granular.rough",
    "granular.cooling",
    "granular.sonine",
    "granular.observables",
    "granular.grid_fit",
    "granular.results",
    "granular.sampling",
    "granular.storage",
    "granular.io",
    "granular.plots",
    "granular.render",
    "granular.export",
    "granular.frames",
    "granular.sweep",
    "granular.patterns",
    "granular.checkpoint",
    "granular.bench",
    "granular.paper.points",
    "granular.paper.findings",
    "granular.paper.adaptive",
    "granular.paper.table1",
    "granular.paper.report",
    "granular.paper.reproduce",
    "granular.paper.friction",
    "granular.cli",
    "granular.errors",
    "granular_ext",
]

# -- doctest -----------------------------------------------------------------

# only the explicit ``.. doctest::`` / ``.. testcode::`` blocks of these pages
# are run, not the ``>>>`` examples of docstrings pulled in by autodoc
doctest_test_doctest_blocks = ""
# Nothing a listing uses is imported here: every page shows its own imports,
# so that each listing runs as copied (in the order of its page).
doctest_global_setup = rf"""
import os as _os
# the Cython tutorial compiles extensions (tens of seconds): opt in
BUILD_CYTHON = _os.environ.get("GRANULAR_DOCS_CYTHON", "") not in ("", "0")
DOCS_DIR = {HERE!r}
ROOT_DIR = {ROOT!r}

def listing(page, name):
    # the text of the code-block with ":name: <name>" on a page, so that the
    # doctests run exactly the listings the reader sees
    import textwrap
    lines = open(_os.path.join(DOCS_DIR, page), encoding="utf-8").read().splitlines()
    k = lines.index("   :name: " + name) + 1
    while lines[k].strip():
        k += 1
    body = []
    for line in lines[k + 1:]:
        if line.strip() and not line.startswith("   "):
            break
        body.append(line)
    return textwrap.dedent("\n".join(body)).strip() + "\n"
"""

# -- HTML --------------------------------------------------------------------

html_theme = "furo"
html_title = f"granular {release}"
html_static_path = ["_static"] if os.path.isdir(os.path.join(HERE, "_static")) else []
html_show_sourcelink = False

# -- the example gallery ---------------------------------------------------------

# (named by strings, so that the configuration pickles: docs/gallery_support.py)
import gallery_support  # noqa: E402

sphinx_gallery_conf = {
    "examples_dirs": os.path.join(ROOT, "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": "/(" + "|".join(n[:-3] for n in gallery_support.GALLERY_ARGS) + r")\.py$",
    "ignore_pattern": r"__init__\.py",
    "reset_argv": "gallery_support.example_argv",
    "image_scrapers": ("gallery_support.written_images",),
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "abort_on_example_error": True,
    "remove_config_comments": True,
    "show_memory": False,
}


# -- small directives ----------------------------------------------------------

from docutils import nodes  # noqa: E402
from docutils.parsers.rst import directives  # noqa: E402
from docutils.statemachine import StringList  # noqa: E402
from sphinx.directives.code import LiteralInclude  # noqa: E402
from sphinx.util.docutils import SphinxDirective  # noqa: E402
from sphinx.util.nodes import nested_parse_with_titles  # noqa: E402


def _importable(name: str) -> bool:
    try:
        importlib.import_module(name)
    except Exception:
        return False
    return True


def _note(text: str) -> nodes.Node:
    return nodes.note("", nodes.paragraph(text=text))


class GranularAutomodule(SphinxDirective):
    """``.. granular-automodule:: module`` -- a titled autodoc section of the
    module when it imports, a note otherwise.  ``:all:`` documents every
    module of :data:`API_MODULES` in turn."""

    required_arguments = 0
    optional_arguments = 1
    option_spec = {"all": directives.flag, "no-title": directives.flag,
                   "no-members": directives.flag}

    def run(self):
        names = API_MODULES if "all" in self.options else [self.arguments[0]]
        out = []
        missing = []
        for name in names:
            if not _importable(name):
                missing.append(name)
                if "all" not in self.options:
                    out.append(_note(f"{name} is not part of this build (the module is not "
                                     "importable here), so its reference is omitted."))
                continue
            lines = []
            if "no-title" not in self.options:
                title = f"``{name}``"
                lines += [title, "-" * len(title), ""]
            lines.append(f".. automodule:: {name}")
            if "no-members" in self.options or name in ("granular", "granular_ext"):
                lines.append("   :no-members:")
            lines.append("")
            container = nodes.section() if "no-title" not in self.options else nodes.container()
            nested_parse_with_titles(self.state, StringList(lines, source=self.get_source_info()[0]),
                                     container)
            out.extend(container.children)
        if missing and "all" in self.options:
            out.insert(0, _note("Not importable in this build, so omitted: "
                                + ", ".join(missing) + "."))
        return out


class OptionalLiteralInclude(LiteralInclude):
    """``.. optional-literalinclude:: /examples/file.py`` -- include the file
    if it exists in this checkout, otherwise say where it will be."""

    def run(self):
        rel, filename = self.env.relfn2path(self.arguments[0])
        if os.path.isfile(filename):
            return super().run()
        shown = os.path.relpath(filename, ROOT)
        return [_note(f"The file {shown} is not present in this checkout, so it is not "
                      "shown here.")]


class ReportFigures(SphinxDirective):
    """``.. report-figures:: report/*.png`` -- every file under docs/_static
    matching the glob pattern, as figures captioned by file name; a note if
    there is none (nothing is ever claimed that was not generated)."""

    optional_arguments = 1

    def run(self):
        pattern = self.arguments[0] if self.arguments else "report/*.png"
        files = sorted(glob.glob(os.path.join(HERE, "_static", pattern)))
        if not files:
            return [_note(f"No figures matching _static/{pattern} have been generated for "
                          "this build; nothing is shown.")]
        lines = []
        for f in files:
            rel = os.path.relpath(f, os.path.join(HERE, "_static")).replace(os.sep, "/")
            lines += [f".. figure:: /_static/{rel}", "   :width: 90%", "",
                      f"   ``{os.path.basename(f)}``", ""]
        container = nodes.container()
        self.state.nested_parse(StringList(lines, source=self.get_source_info()[0]),
                                self.content_offset, container)
        for f in files:
            self.env.note_dependency(f)
        return container.children


_IGNORED_PROBLEMS = ("Unknown interpreted text role", "Unknown directive type",
                     'No role entry for', 'No directive entry for', "Trying",
                     'Unknown target name', 'Duplicate explicit target name')


def _rst_problems(text: str) -> list[str]:
    """docutils problems (level >= 2) of a docstring parsed on its own,
    leaving out those that only mean "this is a Sphinx role/directive"."""
    import io

    from docutils.core import publish_doctree
    from docutils.utils import SystemMessage

    import re

    # check the reST structure only: roles become literals and directives
    # literal blocks, so no Sphinx machinery is needed to parse
    text = re.sub(r"(?<![\w`]):[\w.+-]+(?::[\w.+-]+)?:`", "`", text)
    text = re.sub(r"(?m)^(\s*)\.\. [\w:.+-]+::.*$", r"\1::", text)
    try:
        tree = publish_doctree(text, settings_overrides={
            "report_level": 5, "halt_level": 5, "warning_stream": io.StringIO(),
            "file_insertion_enabled": False, "raw_enabled": False})
    except SystemMessage as e:  # pragma: no cover - halt_level 5 never halts
        return [str(e)]
    except Exception as e:  # noqa: BLE001 - a docstring must never break the build
        return [f"{type(e).__name__}: {e}"]
    out = []
    messages = list(tree.findall(nodes.system_message)) + list(getattr(tree, "transform_messages", []))
    for msg in messages:
        if msg["level"] < 2:
            continue
        body = msg.astext()
        if any(p in body for p in _IGNORED_PROBLEMS):
            continue
        out.append(body.splitlines()[0] if body else "problem")
    return out


def _verbatim_if_broken(app, what, name, obj, options, lines):
    """Docstrings are written by many hands and not all are valid reST.  One
    that would not parse cleanly is shown verbatim (a literal block) instead
    of failing the ``-W`` build; the build log names it (``-v``)."""
    if not lines:
        return
    problems = _rst_problems("\n".join(lines))
    if not problems:
        return
    from sphinx.util import logging

    logging.getLogger("granular.docs").verbose(
        "docstring of %s shown verbatim (reST problems: %s)", name, "; ".join(problems[:3]))
    body = [("    " + line) if line.strip() else "" for line in lines]
    lines[:] = ["::", ""] + body + [""]


def setup(app):
    app.connect("autodoc-process-docstring", _verbatim_if_broken)
    app.connect("build-finished", gallery_support.remove_scratch)
    app.add_directive("granular-automodule", GranularAutomodule)
    app.add_directive("optional-literalinclude", OptionalLiteralInclude)
    app.add_directive("report-figures", ReportFigures)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
