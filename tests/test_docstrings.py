"""The parameters of every public docstring match the signature (numpydoc's validation).

Checked, for every function in ``mjls.__all__`` and ``mjls.acc.__all__`` and every class
there whose docstring has a ``Parameters`` section (result classes document their fields as
``Attributes`` instead), numpydoc's codes

* PR01: a parameter of the signature is not documented;
* PR02: a documented parameter is not in the signature;
* PR03: the documented order is not the signature's.

Parameters whose names start with an underscore are private (a dataclass field kept out of
the documented interface) and are not required.  Methods are not checked here.
"""

import ast
import inspect

import pytest

import mjls
import mjls.acc

numpydoc_validate = pytest.importorskip("numpydoc.validate")
from numpydoc.docscrape import NumpyDocString  # noqa: E402  (after the importorskip)

CODES = ("PR01", "PR02", "PR03")

#: Known failures, in modules under rework: each is to be fixed and its entry removed.
EXPECTED_FAILURES: dict[str, str] = {}


def _public_names():
    for module, prefix in ((mjls, "mjls"), (mjls.acc, "mjls.acc")):
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.isclass(obj):
                if NumpyDocString(inspect.getdoc(obj) or "")["Parameters"]:
                    yield f"{prefix}.{name}"
            elif inspect.isfunction(obj):
                yield f"{prefix}.{name}"


def _problems(name):
    found = []
    for code, message in numpydoc_validate.validate(name)["errors"]:
        if code not in CODES:
            continue
        if code == "PR01":
            missing = ast.literal_eval(message[message.index("{"):message.rindex("}") + 1])
            if all(p.lstrip("*").startswith("_") for p in missing):
                continue
        found.append((code, message))
    return found


NAMES = sorted(_public_names())


@pytest.mark.parametrize("name", NAMES)
def test_docstring_parameters_match_the_signature(name):
    problems = _problems(name)
    if name in EXPECTED_FAILURES:
        assert [code for code, _ in problems] == [EXPECTED_FAILURES[name]], (
            f"{name}: fixed or changed, update EXPECTED_FAILURES: {problems}")
        pytest.xfail(f"{name}: {problems[0][1]}")
    assert not problems, "\n".join(f"{code}: {message}" for code, message in problems)


def test_every_public_function_is_checked():
    assert "mjls.moment_response" in NAMES and "mjls.acc.gap" in NAMES
    assert len(NAMES) >= 50
