"""numpydoc validation of the public API (scikit-learn's ``test_docstrings`` pattern).

Every public class, function, method and property listed in a module's
``__all__`` is validated; the checks below must pass.  Extended summaries,
See Also and Examples sections are encouraged, not enforced.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest
from numpydoc.validate import validate

import casml

ENFORCED = {
    "GL02",  # closing quotes on their own line
    "GL08",  # the object has a docstring
    "PR02",  # no documented parameter that does not exist
    "PR03",  # parameters documented in signature order
    "SS02",  # summary starts with a capital letter
    "SS03",  # summary ends with a period
    "SS06",  # summary fits on one line
}
# Parameters must be documented on functions (classes document theirs in the
# class docstring, which numpydoc checks against __init__ under PR01 too).
ENFORCED_ON_FUNCTIONS = {"PR01"}
# Packages held to more: every parameter and every returned value of a function
# or method described (shapes and units), one type per line of Returns.
STRICT_PACKAGES = ("casml.planning.", "casml.experiments.planning.")
ENFORCED_STRICT = {"PR07", "RT01", "RT02", "RT03"}


def _modules() -> list[str]:
    # every module of every sub-package, whatever its depth (the layers are folders)
    names = [m.name for m in pkgutil.walk_packages(casml.__path__, prefix="casml.")]
    return sorted(n for n in names if not any(part.startswith("_") for part in n.split(".")))


def _public_objects() -> list[str]:
    found = []
    for module_name in _modules():
        module = importlib.import_module(module_name)
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name, None)
            if getattr(obj, "__module__", None) != module_name:
                continue  # re-exported: validated where it is defined
            found.append(f"{module_name}.{name}")
            if inspect.isclass(obj):
                for attr, value in vars(obj).items():
                    if attr.startswith("_") or attr == "Params":
                        continue
                    if inspect.isfunction(value) or isinstance(value, property):
                        found.append(f"{module_name}.{name}.{attr}")
    return found


@pytest.mark.parametrize("name", _public_objects())
def test_docstring(name):
    result = validate(name)
    is_function = result["type"] in {"function", "method"}
    codes = ENFORCED | (ENFORCED_ON_FUNCTIONS if is_function else set())
    if is_function and name.startswith(STRICT_PACKAGES):
        codes |= ENFORCED_STRICT
    errors = [f"{code}: {message}" for code, message in result["errors"] if code in codes]
    assert not errors, "\n".join([name, *errors])


@pytest.mark.parametrize("module_name", _modules())
def test_docstring_examples_run(module_name):
    """Every ``Examples`` block of every module runs and prints what it shows.

    The numpydoc check above sees only the docstrings' form; this runs them, as
    ``pytest --doctest-modules`` would, so an example cannot go stale when a
    default changes (the CASML class's did, with the presets).
    """
    import doctest

    module = importlib.import_module(module_name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    report: list[str] = []
    for test in finder.find(module, module_name):
        runner.run(test, out=report.append)
    assert runner.failures == 0, "".join(report)
