"""The documentation covers the public API.

Every name exported by ``mjls.__all__`` must be listed in an ``autosummary`` directive of
the API reference (``docs/api/*.rst``) and carry a numpydoc ``Examples`` section (for a
class, in the class docstring); so must every function and class in the ``__all__`` of
:mod:`mjls.acc` and its submodules (``docs/api/acc.rst``).  The gallery and user-guide
notebooks must all be reachable from a toctree, so that the build executes them.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import os
import re
from pathlib import Path

import numpy as np
import pytest
from numpydoc.docscrape import ClassDoc, FunctionDoc

import mjls

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _autosummary_entries(text: str) -> set[str]:
    """Names listed in the autosummary directives of one reStructuredText source."""
    names: set[str] = set()
    lines = text.splitlines()
    for k, line in enumerate(lines):
        if not re.match(r"\s*\.\. autosummary::", line):
            continue
        indent = len(line) - len(line.lstrip())
        for body in lines[k + 1:]:
            if body.strip() and len(body) - len(body.lstrip()) <= indent:
                break
            entry = body.strip()
            if entry and not entry.startswith(":"):
                names.add(entry.removeprefix("~").split(".")[-1])
    return names


def _api_entries(source: str = "index.rst") -> set[str]:
    return _autosummary_entries((DOCS / "api" / source).read_text())


def test_autosummary_parser_reads_entries_and_skips_options():
    text = (".. autosummary::\n   :toctree: generated\n\n   foo\n   mjls.bar\n\n"
            "Other text\n   baz\n")
    assert _autosummary_entries(text) == {"foo", "bar"}


@pytest.mark.parametrize("name", sorted(mjls.__all__))
def test_public_name_is_in_api_reference(name):
    assert name in _api_entries(), f"{name} is missing from the autosummary lists in docs/api"


def test_api_reference_lists_only_public_names():
    stale = _api_entries() - set(mjls.__all__)
    assert not stale, f"docs/api lists names that mjls does not export: {sorted(stale)}"


def _check_examples_section(obj, qualified: str) -> None:
    """Assert that the numpydoc docstring of a function or class has a doctest Examples."""
    doc = ClassDoc(obj, config={"show_class_members": False}) if inspect.isclass(obj) \
        else FunctionDoc(obj)
    examples = "\n".join(doc["Examples"]).strip()
    assert examples, f"the docstring of {qualified} has no Examples section"
    assert ">>>" in examples, f"the Examples section of {qualified} has no doctest"


@pytest.mark.parametrize("name", sorted(mjls.__all__))
def test_public_name_has_examples_section(name):
    _check_examples_section(getattr(mjls, name), f"mjls.{name}")


ACC_MODULES = ["mjls.acc", "mjls.acc.sampled", "mjls.acc.controllers", "mjls.acc.kalman",
               "mjls.acc.mpc", "mjls.acc.sweep", "mjls.acc.report", "mjls.acc.setting",
               "mjls.acc.study", "mjls.acc.metrics", "mjls.acc.figures", "mjls.acc.detector_study",
               "mjls.acc.hinf"]


@pytest.mark.parametrize("module", ACC_MODULES)
def test_acc_public_names_are_documented(module):
    """Functions and classes of the case study are in the reference; constants are named."""
    mod = importlib.import_module(module)
    text = (DOCS / "api" / "acc.rst").read_text()
    entries = _autosummary_entries(text)
    for name in mod.__all__:
        obj = getattr(mod, name)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            assert name in entries, f"{module}.{name} is missing from docs/api/acc.rst"
        else:
            assert f"``{name}``" in text, f"constant {module}.{name} is not named in acc.rst"


def _acc_callables() -> list[str]:
    """``module.name`` of each function and class exported by :data:`ACC_MODULES`, once.

    A name re-exported by :mod:`mjls.acc` from a submodule is listed once, under the first
    module of :data:`ACC_MODULES` that exports it.
    """
    seen: dict[int, str] = {}
    for module in ACC_MODULES:
        mod = importlib.import_module(module)
        for name in mod.__all__:
            obj = getattr(mod, name)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                seen.setdefault(id(obj), f"{module}.{name}")
    return sorted(seen.values())


@pytest.mark.parametrize("qualified", _acc_callables())
def test_acc_public_name_has_examples_section(qualified):
    module, name = qualified.rsplit(".", 1)
    _check_examples_section(getattr(importlib.import_module(module), name), qualified)


def _toctree_entries(page: Path) -> set[Path]:
    entries = set()
    for block in re.findall(r"```\{toctree\}(.*?)```", page.read_text(), flags=re.S):
        for line in block.splitlines():
            line = line.strip()
            if line and not line.startswith(":"):
                entries.add((page.parent / line).with_suffix(".md").resolve())
    return entries


@pytest.mark.parametrize("folder", ["gallery", "user_guide"])
def test_every_notebook_is_in_a_toctree(folder):
    pages = {p.resolve() for p in (DOCS / folder).glob("*.md") if p.name != "index.md"}
    missing = pages - _toctree_entries(DOCS / folder / "index.md")
    assert not missing, f"pages not in {folder}/index.md: {sorted(p.name for p in missing)}"


def _is_notebook(page: Path) -> bool:
    """Whether myst-nb reads the page as a notebook (and so executes it)."""
    text = page.read_text()
    if not text.startswith("---"):
        return False
    head = text.split("---", 2)[1]
    return "file_format: mystnb" in head or re.search(r"format_name:\s*myst\b", head) is not None


@pytest.mark.parametrize("folder", ["gallery", "user_guide"])
def test_every_page_is_an_executed_notebook(folder):
    pages = [p for p in (DOCS / folder).glob("*.md") if p.name != "index.md"]
    assert pages
    plain = [p.name for p in pages if not _is_notebook(p)]
    assert not plain, f"pages in {folder} that the build would not execute: {plain}"


# -- Autosummary summaries -----------------------------------------------------------------------
# Autosummary shows the first sentence of a docstring, which it finds by splitting at a
# period followed by white space; "e.g.", "i.e.", "vs." and "et al." are the only
# abbreviations it steps over.  A period of any other abbreviation ("eq.", "cf.", "Fig.",
# "i.i.d.") ends the summary mid-phrase.

_ABBREVIATION = re.compile(
    r"\b(?:eqs?|eqn|cf|figs?|props?|thm|lem|cor|def|sec|secs|ch|app|ref|refs|resp|approx"
    r"|no|vol|pp|ex|viz|al|etc)\.$", re.IGNORECASE)


def _cut_summary(docstring: str) -> str | None:
    """The autosummary line of ``docstring`` if it ends mid-phrase, else None.

    The summary is computed by :func:`sphinx.ext.autosummary.extract_summary`, the
    function the directive itself calls.  It ends mid-phrase when its last word is an
    abbreviation, or when the text of the first paragraph goes on after it with a lower-case
    letter, a digit or an opening bracket (a new sentence starts with neither).
    """
    from docutils.frontend import get_default_settings
    from docutils.parsers.rst import Parser
    from sphinx.ext.autosummary import extract_summary

    lines = inspect.cleandoc(docstring).splitlines()
    summary = extract_summary(lines, get_default_settings(Parser))
    paragraph = " ".join(line.strip() for line in
                         "\n".join(lines).strip().split("\n\n", 1)[0].splitlines())
    rest = paragraph[len(summary):].lstrip() if paragraph.startswith(summary) else ""
    if _ABBREVIATION.search(summary) or re.match(r"[a-z0-9(\[]", rest):
        return summary
    return None


@pytest.mark.parametrize(("docstring", "cut"), [
    ("Certify boundedness (Proposition 1, eq. 8).", "Certify boundedness (Proposition 1, eq."),
    ("Bounds for i.i.d. arrivals.", "Bounds for i.i.d."),
    ("Compare two designs, cf. Figure 3.", "Compare two designs, cf."),
    ("The bound of Eqs. (23)-(24).", "The bound of Eqs."),
    ("Solve the LMIs, e.g. with Clarabel.", None),
    ("Solve the LMIs, i.e. find P.\n\nMore text. And more.", None),
    ("Return the gain.  The gain is stacked.", None),
    ("Return the gain (see :func:`f`).", None),
])
def test_cut_summary_finds_summaries_that_end_mid_phrase(docstring, cut):
    assert _cut_summary(docstring) == cut


@functools.cache
def _documented_objects() -> dict[str, object]:
    """Each public function and class of mjls and mjls.acc, with its methods and properties."""
    found: dict[int, tuple[str, object]] = {}
    for module in ["mjls", *ACC_MODULES]:
        mod = importlib.import_module(module)
        for name in mod.__all__:
            obj = getattr(mod, name)
            if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                continue
            found.setdefault(id(obj), (f"{module}.{name}", obj))
            if not inspect.isclass(obj):
                continue
            for attr, member in vars(obj).items():
                if attr.startswith("_") and attr != "__call__":
                    continue
                if isinstance(member, (staticmethod, classmethod)):
                    member = member.__func__
                if isinstance(member, property) or inspect.isfunction(member) \
                        or inspect.isclass(member):
                    found.setdefault(id(member), (f"{module}.{name}.{attr}", member))
    return dict(found.values())


@pytest.mark.parametrize("qualified", sorted(_documented_objects()))
def test_autosummary_line_is_a_full_sentence(qualified):
    doc = _documented_objects()[qualified].__doc__
    cut = _cut_summary(doc) if doc else None
    assert cut is None, f"the autosummary line of {qualified} stops mid-phrase: {cut!r}"


# -- Notebook output -----------------------------------------------------------------------------
# A cell that warns or writes to stderr fails the docs build (``nb_output_stderr`` in
# docs/conf.py, with ``-W``).  The tests below check that setting and prove on a one-cell
# notebook that the build does fail.  Executing every page to name the cells that write to
# stderr repeats the docs build (minutes), so it runs when MJLS_DOCS_NOTEBOOKS=1 is set;
# the docs build of CI performs the same check on every page.

ROOT = DOCS.parent


def _conf_value(name: str):
    """The literal value docs/conf.py assigns to ``name`` (the file is not executed)."""
    import ast

    for node in ast.parse((DOCS / "conf.py").read_text()).body:
        targets = node.targets if isinstance(node, ast.Assign) else \
            [node.target] if isinstance(node, ast.AnnAssign) else []
        if any(isinstance(t, ast.Name) and t.id == name for t in targets):
            return ast.literal_eval(node.value)
    raise LookupError(f"docs/conf.py does not set {name}")


def test_docs_build_treats_notebook_stderr_as_an_error():
    assert _conf_value("nb_output_stderr") in ("error", "severe")
    assert "sphinx-build -W" in (ROOT / ".ci" / "run").read_text()


def test_ci_runs_both_readme_test_commands():
    """The default and the slow-test command of the README, word for word in CI."""
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text().replace("\\\n", "")
    commands = [line.strip() for line in readme.splitlines()
                if "python -m pytest" in line and not line.lstrip().startswith("#")]
    assert len(commands) == 2 and commands[1].endswith("pytest -m slow")
    for command in commands:
        assert command in ci


def _notebook_pages() -> list[Path]:
    return sorted(p for folder in ("gallery", "user_guide") for p in (DOCS / folder).glob("*.md")
                  if p.name != "index.md" and _is_notebook(p))


def _kernel_env() -> dict[str, str]:
    """The environment of a notebook kernel: this checkout's ``mjls`` comes first."""
    path = os.environ.get("PYTHONPATH")
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), path]))}


def _stderr_of(page: Path) -> list[tuple[int, str]]:
    """Execute one page as a notebook; the (cell number, text) of each stderr output."""
    jupytext = pytest.importorskip("jupytext")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    from traitlets.config import Config

    nb = jupytext.read(page)
    config = Config({"KernelManager": {"transport_encryption": "auto"}})
    client = nbclient.NotebookClient(nb, timeout=240, kernel_name="python3", config=config,
                                     resources={"metadata": {"path": str(page.parent)}})
    client.execute(env=_kernel_env())
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    return [(k + 1, out.get("text", "")) for k, cell in enumerate(code)
            for out in cell.get("outputs", [])
            if out.get("output_type") == "stream" and out.get("name") == "stderr"]


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("MJLS_DOCS_NOTEBOOKS") != "1",
                    reason="executes every notebook: set MJLS_DOCS_NOTEBOOKS=1 (the docs "
                           "build checks the same)")
@pytest.mark.parametrize("page", _notebook_pages(), ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_notebook_writes_nothing_to_stderr(page):
    found = _stderr_of(page)
    assert not found, "\n".join(f"{page.name}, code cell {k}: {text.strip()}"
                                for k, text in found)


@pytest.mark.slow
def test_docs_build_fails_on_a_cell_that_warns(tmp_path):
    """A one-page build with the settings of docs/conf.py fails on a warning in a cell.

    The kernel is started the way the real build starts it, so the build log also shows
    that the kernel channel is encrypted (no plain-text TCP warning).
    """
    pytest.importorskip("myst_nb")
    pytest.importorskip("ipykernel")
    import subprocess
    import sys

    conf = str(DOCS / "conf.py")
    (tmp_path / "conf.py").write_text("\n".join([
        f"exec(compile(open({conf!r}).read(), {conf!r}, 'exec'))",
        "extensions = ['myst_nb']", "html_theme = 'alabaster'", "html_theme_options = {}",
        "html_static_path = []", "html_css_files = []", "templates_path = []", ""]))
    (tmp_path / "index.md").write_text(
        "---\nfile_format: mystnb\nkernelspec:\n  name: python3\n  display_name: Python 3\n"
        "---\n\n# Page\n\n```{code-cell} ipython3\nimport warnings\n"
        "warnings.warn('a warning from a cell')\n```\n")
    run = subprocess.run([sys.executable, "-m", "sphinx", "-W", "-q", "-b", "html",
                          str(tmp_path), str(tmp_path / "_build")],
                         capture_output=True, text=True, env=_kernel_env(), timeout=300)
    assert run.returncode != 0, run.stderr
    assert "stderr was found in the cell outputs" in run.stderr
    assert "without encryption" not in run.stderr + run.stdout


# -- The notebook view of a system ---------------------------------------------------------------

def _html_tables(markup: str) -> list[list[list[str]]]:
    """The number cells of each table in ``markup``, row by row (checks tags are balanced)."""
    from html.parser import HTMLParser

    class Tables(HTMLParser):
        def __init__(self):
            super().__init__()
            self.tables, self.open, self.cell = [], [], None

        def handle_starttag(self, tag, attrs):
            self.open.append(tag)
            if tag == "table":
                self.tables.append([])
            elif tag == "tr":
                self.tables[-1].append([])
            elif tag == "td":
                self.cell = ""

        def handle_endtag(self, tag):
            assert self.open.pop() == tag, f"</{tag}> closes another element"
            if tag == "td":
                if self.cell:
                    self.tables[-1][-1].append(self.cell)
                self.cell = None

        def handle_data(self, data):
            if self.cell is not None:
                self.cell += data

    parser = Tables()
    parser.feed(markup)
    parser.close()
    assert not parser.open, f"unclosed elements: {parser.open}"
    return parser.tables


def test_system_html_shows_each_matrix_as_a_table_with_escaped_labels():
    sys = mjls.MarkovJumpSystem(
        A=[[[0, 1], [-2 / 3, -1e-5]], [[0, 1], [-1, 12345.678]]], B=[[0], [1]],
        C=[[1, 0]], generator=[[-4, 4], [0.5, -0.5]], noise=[[0.1]],
        mode_names=["<miss>", "a & b"], states=["x<1>", "v"], name="<sys>")
    markup = sys._repr_html_()
    assert "&lt;miss&gt;" in markup and "a &amp; b" in markup and "x&lt;1&gt;" in markup
    assert "<miss>" not in markup and "<sys>" not in markup
    tables = _html_tables(markup)
    # generator, the matrices every mode shares (B, C, noise) once, then each mode's A
    # (no process noise, no disturbance)
    assert len(tables) == 1 + 3 + 2
    assert tables[0] == [["-4", "4"], ["0.5", "-0.5"]]
    assert tables[1:4] == [[["0"], ["1"]], [["1", "0"]], [["0.1"]]]
    assert tables[4] == [["0", "1"], ["-0.6667", "-1e-05"]]
    assert tables[5] == [["0", "1"], ["-1", "1.235e+04"]]
    assert "text-align:right" in markup and "monospace" in markup


def test_system_text_puts_matrices_side_by_side_within_the_line_width():
    rng = np.random.default_rng(3)
    sys = mjls.MarkovJumpSystem(rng.standard_normal((2, 6, 6)), np.ones((6, 2)), np.eye(6),
                                [[-1, 1], [1, -1]], noise=[0.1 * np.eye(6), np.eye(6)],
                                mode_names=["missed", "detected"])
    lines = repr(sys).splitlines()
    assert max(map(len, lines)) <= 88
    assert lines[0] == ("MarkovJumpSystem: continuous-time, 2 modes, 6 states, 2 inputs, "
                        "6 outputs")
    shared = lines.index("  all modes:")
    # the shared B (6 x 2) and C (6 x 6) side by side, shown once
    assert lines[shared + 1].startswith("    B = [[1. 1.]") and "C = [[1. 0." in lines[shared + 1]
    first = lines.index("  mode 0 ('missed'):")
    assert first == shared + 7
    # each mode's A (6 x 6) and noise (6 x 6) do not fit on one line: one under the other
    assert lines[first + 1].startswith("    A = [[") and "noise" not in lines[first + 1]
    assert lines[first + 7].startswith("    noise = [[0.1")
    assert lines[first + 13] == "  mode 1 ('detected'):"
    assert sum(line.lstrip().startswith("B = ") for line in lines) == 1
