"""The package's structure: private state stays private, imports go one way, files stay small.

The layers (docs/developer/architecture.md), bottom up: the foundation, the model, the
shared coupled-Lyapunov core, the analysis and design modules, the ACC case study.  A
module imports only from its own layer or the layers below, at module level or inside a
function.
"""

import ast
import pathlib
import re

import pytest

import mjls

PACKAGE = pathlib.Path(mjls.__file__).parent
SOURCES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "conftest.py")

#: The stacked per-mode arrays of a MarkovJumpSystem; only mjls/model.py may read them.
PRIVATE_ARRAYS = {"_A", "_B", "_C", "_D", "_G", "_E"}

FOUNDATION = {"mjls.exceptions", "mjls._validation", "mjls._linalg", "mjls._chain",
              "mjls._markov", "mjls._sdp", "mjls.plotting", "mjls._vanloan",
              "mjls._threads", "mjls._report"}

#: Longest module (lines) without the reason stated in its docstring (which then names its
#: size, "over 600 lines" or "about 800 lines", and says why), and longest function (lines
#: of code: no docstring, comment or blank line).
MODULE_LINES, FUNCTION_CODE_LINES = 620, 65


def _module(path: pathlib.Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _layer(module: str) -> int:
    if module in FOUNDATION:
        return 0
    if module == "mjls.model":
        return 1
    if module == "mjls._lyapunov":
        return 2
    if module.split(".")[:2] in (["mjls", "acc"], ["mjls", "platoon"]):
        return 4
    return 3


def _imports(path: pathlib.Path) -> set[str]:
    """Absolute names of the mjls modules that the file imports (anywhere in it)."""
    module = _module(path)
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                name = ".".join([*base, node.module] if node.module else base)
                targets = [name] if node.module else [f"{name}.{a.name}" for a in node.names]
            else:
                targets = [node.module or ""]
            found.update(t for t in targets if t.startswith("mjls"))
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("mjls"))
    return found


def _ids(path: pathlib.Path) -> str:
    return str(path.relative_to(PACKAGE))


@pytest.mark.parametrize("path", SOURCES, ids=_ids)
def test_no_private_array_outside_the_model(path):
    if path == PACKAGE / "model.py":
        pytest.skip("the model owns its arrays")
    tree = ast.parse(path.read_text(encoding="utf-8"))
    hits = [f"line {node.lineno}: .{node.attr}" for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and node.attr in PRIVATE_ARRAYS]
    assert not hits, f"{path.name} reads private arrays of MarkovJumpSystem: {hits}"


@pytest.mark.parametrize("path", [p for p in SOURCES if p != PACKAGE / "__init__.py"], ids=_ids)
def test_imports_go_one_way(path):
    own = _layer(_module(path))
    upward = sorted(m for m in _imports(path) if m != "mjls" and _layer(m) > own)
    assert not upward, f"{_module(path)} (layer {own}) imports higher layers: {upward}"


def test_the_foundation_does_not_import_the_model():
    for path in SOURCES:
        if _module(path) in FOUNDATION:
            assert not {m for m in _imports(path) if _layer(m) > 0}, _module(path)


@pytest.mark.parametrize("path", SOURCES, ids=_ids)
def test_sizes(path):
    text = path.read_text(encoding="utf-8")
    tree = ast.parse(text)
    lines = text.count("\n")
    if lines > MODULE_LINES:
        assert re.search(r"\b\d{3,} lines\b", ast.get_docstring(tree) or ""), (
            f"{_ids(path)} has {lines} lines and its docstring gives no reason"
        )
    source = text.split("\n")
    long = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            code = _code_lines(node, source)
            if code > FUNCTION_CODE_LINES:
                long.append(f"{node.name} ({code})")
    assert not long, f"{_ids(path)}: functions over {FUNCTION_CODE_LINES} lines of code: {long}"


def _code_lines(node: ast.AST, source: list[str]) -> int:
    body = node.body
    doc = set()
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        doc = set(range(body[0].lineno, body[0].end_lineno + 1))
    return sum(1 for k in range(node.lineno, node.end_lineno + 1)
               if k not in doc and source[k - 1].strip()
               and not source[k - 1].strip().startswith("#"))


# -- the private boundary -----------------------------------------------------------------------
def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _is_module(parts: list[str], root: pathlib.Path) -> bool:
    where = root.parent.joinpath(*parts)
    return where.with_suffix(".py").exists() or (where / "__init__.py").exists()


def _private_imports(path: pathlib.Path, root: pathlib.Path = PACKAGE) -> list[str]:
    """Imports of another module's private names (the rule of the architecture page).

    A name is private when it starts with one underscore.  A private *module* belongs to
    the package that contains it: the shared top-level modules (``mjls._sdp``,
    ``mjls._lyapunov``, ``mjls._validation``, ...) to all of mjls, ``mjls.lmi._common`` to
    ``mjls.lmi``; inside its package it is imported like any other module, and its public
    names with it.  A private *name* (a function, class or constant, ``_input_stack``,
    ``Problem``) belongs to its module alone and is never imported, not even by a sibling
    module of the same package.  So refused: ``from ..hinf import _input_stack``,
    ``from ._problem import Problem``, ``from .._lyapunov import moment_matrix``, and a private
    module from outside its package (``from ..lmi._common import PGC_MARGIN`` in
    ``mjls.detector``).
    """
    module = ".".join(path.relative_to(root.parent).with_suffix("").parts)
    module = module.removesuffix(".__init__")
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    hits = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if not isinstance(node, ast.ImportFrom):
            continue
        if node.level:
            base = package[: len(package) - node.level + 1]
            source = ".".join([*base, node.module] if node.module else base)
        else:
            source = node.module or ""
        if not source.startswith("mjls"):
            continue
        for alias in node.names:
            parts = [*source.split("."), alias.name]
            owner = next((k for k, part in enumerate(parts) if _private(part)), None)
            if owner is None:
                continue
            private_name = _private(alias.name) and not _is_module(parts, root)
            home = parts[:owner]
            within = home == ["mjls"] or package[: len(home)] == home
            if private_name or not within:
                hits.append(f"line {node.lineno}: from {source} import {alias.name}")
    return hits


#: Private imports in modules whose rework is pending elsewhere; each names why it stays.
PRIVATE_IMPORTS_ALLOWED: dict[str, tuple[str, ...]] = {}


@pytest.mark.parametrize("path", SOURCES, ids=_ids)
def test_no_private_names_across_modules(path):
    hits = [h for h in _private_imports(path)
            if h.split(": ", 1)[1] not in PRIVATE_IMPORTS_ALLOWED.get(_ids(path), ())]
    assert not hits, f"{_ids(path)} imports private names of other modules: {hits}"


def test_the_allow_list_has_no_stale_entries():
    for name, allowed in PRIVATE_IMPORTS_ALLOWED.items():
        found = {h.split(": ", 1)[1] for h in _private_imports(PACKAGE / name)}
        assert set(allowed) <= found, f"{name}: allowed but no longer imported: " \
            f"{sorted(set(allowed) - found)}"


def test_the_private_rule_itself(tmp_path):
    root = tmp_path / "mjls"
    for name, text in {
        "__init__.py": "",
        "_shared.py": "def helper(): pass\ndef _hidden(): pass\n",
        "public.py": "def _secret(): pass\n",
        "pkg/__init__.py": "from . import _inner\n",
        "pkg/_inner.py": "X = 1\n",
        "pkg/user.py": "from ._inner import X\nfrom .._shared import helper\n",
        "other/__init__.py": "",
        "other/bad.py": ("from ..pkg._inner import X\nfrom ..public import _secret\n"
                         "from .._shared import _hidden\nfrom mjls import _shared\n"),
    }.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    assert _private_imports(root / "pkg/user.py", root) == []
    assert _private_imports(root / "pkg/__init__.py", root) == []
    assert [h.split(": ", 1)[1] for h in _private_imports(root / "other/bad.py", root)] == [
        "from mjls.pkg._inner import X", "from mjls.public import _secret",
        "from mjls._shared import _hidden"]
