"""The documentation covers the public API.

Every name exported by ``mjls.__all__`` must be listed in an ``autosummary`` directive of
the API reference (``docs/api/*.rst``) and carry a numpydoc ``Examples`` section (for a
class, in the class docstring); so must every function and class in the ``__all__`` of
:mod:`mjls.acc` and its submodules (``docs/api/acc.rst``).  The gallery and user-guide
notebooks must all be reachable from a toctree, so that the build executes them.
"""

from __future__ import annotations

import importlib
import inspect
import re
from pathlib import Path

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
               "mjls.acc.study", "mjls.acc.metrics", "mjls.acc.figures"]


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
