"""Write the intersphinx inventories of numpy, scikit-learn, Gymnasium and Python, offline.

``make docs`` links to these projects' reference pages offline: Sphinx reads
the committed ``*.inv`` files beside this script instead of downloading each
site's ``objects.inv``.  This script writes them without a network, from
the installed packages' public names and the URL layout of each site
(numpy's ``reference/generated/numpy.<name>.html``, scikit-learn's
``modules/generated/sklearn.<module>.<name>.html``, Gymnasium's API pages,
the builtins, glossary terms and a few standard modules of Python's
library reference, which numpydoc's type links need).
Run it again after upgrading one of them::

    .venv/bin/python docs/_intersphinx/make_inventories.py

The files are Sphinx inventories of version 2 (a four-line header, then
zlib-compressed lines ``name domain:role priority uri dispname``).
"""

from __future__ import annotations

import importlib
import inspect
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path

HERE = Path(__file__).resolve().parent
Entry = tuple[str, str, str]  # (name, role, uri)

# numpydoc links these words of a type line (``bool``, ``sequence``, ``array_like``) to
# the glossaries and labels of Python's and numpy's documentation.
_PYTHON_TERMS = ("iterable", "sequence", "mapping", "path-like object", "generator", "callable")
_NUMPY_TERMS = ("array_like", "array", "dtype", "shape", "broadcast", "ndarray")


def _role(obj: object) -> str | None:
    if inspect.isclass(obj):
        return "py:exception" if issubclass(obj, BaseException) else "py:class"
    if callable(obj):
        return "py:function"
    return None


def _methods(cls: type, qualname: str, uri: str) -> Iterator[Entry]:
    for attr, value in vars(cls).items():
        if attr.startswith("_"):
            continue
        if inspect.isfunction(value) or isinstance(value, classmethod | staticmethod):
            yield f"{qualname}.{attr}", "py:method", f"{uri}#{qualname}.{attr}"
        elif isinstance(value, property):
            yield f"{qualname}.{attr}", "py:property", f"{uri}#{qualname}.{attr}"


def numpy_entries() -> Iterator[Entry]:
    import numpy as np

    yield "numpy", "py:module", "reference/index.html#module-numpy"
    for name in sorted(dir(np)):
        obj = getattr(np, name)
        role = _role(obj)
        if name.startswith("_") or role is None or inspect.ismodule(obj):
            continue
        qualname = f"numpy.{name}"
        if isinstance(obj, type) and issubclass(obj, np.generic):
            yield qualname, "py:class", f"reference/arrays.scalars.html#{qualname}"
            continue
        uri = f"reference/generated/{qualname}.html"
        yield qualname, role, f"{uri}#{qualname}"
        if name in ("ndarray", "dtype"):
            for attr in sorted(a for a in dir(obj) if not a.startswith("_")):
                role = "py:method" if callable(getattr(obj, attr)) else "py:attribute"
                page = f"reference/generated/{qualname}.{attr}.html"
                yield f"{qualname}.{attr}", role, f"{page}#{qualname}.{attr}"
    generator = "reference/random/generator.html"
    yield "numpy.random", "py:module", "reference/random/index.html#module-numpy.random"
    yield "numpy.random.Generator", "py:class", f"{generator}#numpy.random.Generator"
    yield "numpy.random.default_rng", "py:function", f"{generator}#numpy.random.default_rng"
    for attr in sorted(a for a in dir(np.random.Generator) if not a.startswith("_")):
        qualname = f"numpy.random.Generator.{attr}"
        yield qualname, "py:method", f"reference/random/generated/{qualname}.html#{qualname}"
    for name in ("SeedSequence", "BitGenerator", "PCG64", "MT19937", "Philox", "SFC64"):
        qualname = f"numpy.random.{name}"
        page = f"reference/random/bit_generators/generated/{qualname}.html"
        yield qualname, "py:class", f"{page}#{qualname}"
    yield (
        "numpy.random.RandomState",
        "py:class",
        "reference/random/legacy.html#numpy.random.RandomState",
    )
    for name in ("ArrayLike", "NDArray", "DTypeLike"):
        yield f"numpy.typing.{name}", "py:data", f"reference/typing.html#numpy.typing.{name}"
    yield "numpy.typing", "py:module", "reference/typing.html#module-numpy.typing"
    for term in _NUMPY_TERMS:
        yield term, "std:term", f"glossary.html#term-{term.replace('_', '-')}"


def sklearn_entries() -> Iterator[Entry]:
    import sklearn

    for module_name in sorted(sklearn.__all__):
        try:
            module = importlib.import_module(f"sklearn.{module_name}")
        except ImportError:
            continue
        yield (
            f"sklearn.{module_name}",
            "py:module",
            f"api/sklearn.{module_name}.html#module-sklearn.{module_name}",
        )
        for name in sorted(getattr(module, "__all__", ())):
            try:
                obj = getattr(module, name, None)
            except ImportError:  # experimental estimators need an explicit enable_* import
                continue
            role = _role(obj)
            if role is None or inspect.ismodule(obj):
                continue
            qualname = f"sklearn.{module_name}.{name}"
            uri = f"modules/generated/{qualname}.html"
            yield qualname, role, f"{uri}#{qualname}"
            if inspect.isclass(obj):
                yield from _methods(obj, qualname, uri)


_GYMNASIUM_PAGES = {
    "api/env/": ["gymnasium.Env"],
    "api/wrappers/": [
        "gymnasium.Wrapper",
        "gymnasium.ObservationWrapper",
        "gymnasium.ActionWrapper",
        "gymnasium.RewardWrapper",
    ],
    "api/spaces/": ["gymnasium.Space"],
    "api/spaces/fundamental/": [
        "gymnasium.spaces.Box",
        "gymnasium.spaces.Discrete",
        "gymnasium.spaces.MultiBinary",
        "gymnasium.spaces.MultiDiscrete",
        "gymnasium.spaces.Text",
    ],
    "api/spaces/composite/": [
        "gymnasium.spaces.Dict",
        "gymnasium.spaces.Tuple",
        "gymnasium.spaces.Sequence",
        "gymnasium.spaces.Graph",
        "gymnasium.spaces.OneOf",
    ],
    "api/registry/": [
        "gymnasium.make",
        "gymnasium.make_vec",
        "gymnasium.register",
        "gymnasium.spec",
        "gymnasium.pprint_registry",
        "gymnasium.envs.registration.EnvSpec",
    ],
    "api/vector/": ["gymnasium.vector.VectorEnv"],
    "api/utils/": ["gymnasium.utils.env_checker.check_env", "gymnasium.utils.seeding.np_random"],
}


def gymnasium_entries() -> Iterator[Entry]:
    import gymnasium

    for page, names in _GYMNASIUM_PAGES.items():
        for qualname in names:
            module_name, _, name = qualname.rpartition(".")
            obj = getattr(importlib.import_module(module_name), name)
            role = _role(obj)
            assert role is not None, qualname
            yield qualname, role, f"{page}#{qualname}"
            if inspect.isclass(obj) and qualname in ("gymnasium.Env", "gymnasium.vector.VectorEnv"):
                yield from _methods(obj, qualname, page)
    yield "gymnasium", "py:module", "api/env/#module-gymnasium"
    del gymnasium


def python_entries() -> Iterator[Entry]:
    import builtins

    for name in ("int", "float", "complex", "bool", "callable", "range", "slice", "object", "type"):
        role = "py:function" if name == "callable" else "py:class"
        yield name, role, f"library/functions.html#{name}"
    for name in ("str", "list", "tuple", "dict", "set", "frozenset", "bytes"):
        yield name, "py:class", f"library/stdtypes.html#{name}"
    for name in ("None", "True", "False", "NotImplemented", "Ellipsis"):
        yield name, "py:data", f"library/constants.html#{name}"
    for name in sorted(dir(builtins)):
        obj = getattr(builtins, name)
        if inspect.isclass(obj) and issubclass(obj, BaseException):
            yield name, "py:exception", f"library/exceptions.html#{name}"
    yield "bltin-boolean-values", "std:label", "library/stdtypes.html#bltin-boolean-values"
    for term in _PYTHON_TERMS:
        yield term, "std:term", f"glossary.html#term-{term.replace(' ', '-')}"
    for module_name, names in (
        ("pathlib", ("Path", "PurePath")),
        ("os", ("PathLike",)),
        ("collections.abc", ("Iterable", "Iterator", "Sequence", "Mapping", "Callable")),
        ("typing", ("Any", "Protocol")),
        ("dataclasses", ("dataclass",)),
    ):
        page = f"library/{module_name}.html"
        yield module_name, "py:module", f"{page}#module-{module_name}"
        for name in names:
            qualname = f"{module_name}.{name}"
            obj = getattr(importlib.import_module(module_name), name)
            yield (
                qualname,
                "py:function" if inspect.isfunction(obj) else "py:class",
                f"{page}#{qualname}",
            )


def write(path: Path, project: str, version: str, entries: Iterable[Entry]) -> int:
    seen: dict[str, Entry] = {}
    for entry in entries:
        seen.setdefault(entry[0], entry)
    lines = [
        f"{name} {role} {-1 if role == 'std:term' else 1} {uri} -"
        for name, role, uri in sorted(seen.values())
    ]
    header = (
        "# Sphinx inventory version 2\n"
        f"# Project: {project}\n"
        f"# Version: {version}\n"
        "# The remainder of this file is compressed using zlib.\n"
    )
    body = zlib.compress(("\n".join(lines) + "\n").encode("utf-8"), 9)
    path.write_bytes(header.encode("utf-8") + body)
    return len(lines)


def main() -> None:
    import platform

    import gymnasium
    import numpy
    import sklearn

    count = write(HERE / "python.inv", "Python", platform.python_version(), python_entries())
    print(f"python.inv: {count} objects (Python {platform.python_version()})")
    for name, project, module, entries in (
        ("numpy", "NumPy", numpy, numpy_entries()),
        ("sklearn", "scikit-learn", sklearn, sklearn_entries()),
        ("gymnasium", "Gymnasium", gymnasium, gymnasium_entries()),
    ):
        count = write(HERE / f"{name}.inv", project, module.__version__, entries)
        print(f"{name}.inv: {count} objects ({project} {module.__version__})")


if __name__ == "__main__":
    main()
