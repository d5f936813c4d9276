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
              "mjls._threads"}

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
