"""Docstrings against code, in the manner of python-control's ``test_docstrings``.

For every public module of :mod:`mentaltrack` (found with ``pkgutil``; a name
with a component that starts with ``_`` is private), and for every function and
class in its ``__all__`` that the library defines, and every public method and
property of those classes:

- there is a docstring, and numpydoc parses it without complaint;
- every parameter of the signature (except ``self``, ``cls``, ``*args`` and
  ``**kwargs``) is documented in the numpydoc ``Parameters`` (or ``Other
  Parameters``) section; grouped entries such as ``v, omega : float`` count for
  each name. A class's constructor parameters are documented in the class
  docstring or in ``__init__``'s; a dataclass's fields may instead be listed
  under ``Attributes`` (a result record);
- no documented parameter is missing from the signature (unless it takes
  ``**kwargs``): stale documentation is an error too.

Failures read ``module.name: missing parameter 'p'``. The last tests apply the
checker to deliberately bad local objects, so this file can fail.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import importlib
import inspect
import pkgutil
import types
import warnings
from pathlib import Path
from typing import Any

import pytest
from numpydoc.docscrape import NumpyDocString

import mentaltrack

PKG_DIR = Path(mentaltrack.__file__).resolve().parent

#: Subpackages and modules the design (DESIGN.md section 4) says the library has.
#: One that does not exist yet is skipped; one that exists must import.
EXPECTED = ("dynamics", "sensors", "controllers", "learners", "trackers", "tasks", "cli")

PARAM_SECTIONS = ("Parameters", "Other Parameters")
IGNORED_PARAMS = {"self", "cls"}


# --------------------------------------------------------------------- checker
def _is_private(dotted: str) -> bool:
    return any(part.startswith("_") for part in dotted.split("."))


def _own(obj: Any) -> bool:
    """Whether ``obj`` is defined in the library (not re-exported from elsewhere)."""
    return (getattr(obj, "__module__", None) or "").split(".")[0] == "mentaltrack"


def _class_doc(cls: type) -> str | None:
    """The class's own docstring (``inspect.getdoc`` would inherit one)."""
    doc = cls.__dict__.get("__doc__")
    if not doc or not doc.strip():
        return None
    # dataclasses invent "Name(field: type = default, ...)" when there is none.
    if dataclasses.is_dataclass(cls) and doc.startswith(f"{cls.__name__}("):
        return None
    return inspect.cleandoc(doc)


def _parse(doc: str, where: str, failures: list[str]) -> NumpyDocString | None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            parsed = NumpyDocString(doc)
        except Exception as exc:  # numpydoc raises ValueError on malformed sections
            failures.append(f"{where}: numpydoc cannot parse the docstring ({exc})")
            return None
    for w in caught:
        failures.append(f"{where}: numpydoc: {str(w.message).splitlines()[0]}")
    return parsed


def _documented(
    parsed: NumpyDocString | None, sections: tuple[str, ...] = PARAM_SECTIONS
) -> set[str]:
    names: set[str] = set()
    if parsed is None:
        return names
    for section in sections:
        for param in parsed[section]:
            for name in param.name.split(","):
                name = name.strip().lstrip("*").strip()
                if name:
                    names.add(name)
    return names


def _signature_params(func: Any) -> tuple[list[str], bool]:
    """Named parameters of ``func`` (less self/cls/*args/**kwargs), and whether it has ``**``."""
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return [], True
    names, var_kw = [], False
    for p in sig.parameters.values():
        if p.kind is p.VAR_KEYWORD:
            var_kw = True
        elif p.kind is p.VAR_POSITIONAL or p.name in IGNORED_PARAMS:
            continue
        else:
            names.append(p.name)
    return names, var_kw


def _compare(
    where: str,
    params: list[str],
    var_kw: bool,
    documented: set[str],
    also: frozenset[str] = frozenset(),
) -> list[str]:
    """Missing and stale names; ``also`` counts as documented but is never stale."""
    out = [f"{where}: missing parameter '{p}'" for p in params if p not in documented | also]
    if not var_kw:
        extra = sorted(documented - set(params) - {"args", "kwargs"})
        out += [f"{where}: documents parameter '{p}' that is not in the signature" for p in extra]
    return out


def check_function(func: Any, where: str) -> list[str]:
    """Problems with one function's or method's docstring."""
    failures: list[str] = []
    doc = inspect.getdoc(func)
    if not doc:
        return [f"{where}: missing docstring"]
    parsed = _parse(doc, where, failures)
    params, var_kw = _signature_params(func)
    return failures + _compare(where, params, var_kw, _documented(parsed))


def _public_members(cls: type) -> list[tuple[str, str, Any]]:
    """(name, kind, function) for the public methods/properties ``cls`` itself defines."""
    members = []
    for name, attr in vars(cls).items():
        if name.startswith("_") and name != "__call__":
            continue
        if isinstance(attr, (staticmethod, classmethod)):
            kind, func = "method", attr.__func__
        elif isinstance(attr, property):
            kind, func = "property", attr.fget
        elif isinstance(attr, functools.cached_property):
            kind, func = "property", attr.func
        elif inspect.isfunction(attr):
            kind, func = "method", attr
        else:
            continue
        if func is not None and _own(func):
            members.append((name, kind, func))
    return members


def check_class(cls: type, where: str) -> list[str]:
    """Problems with a class's docstring, its constructor's parameters and its members."""
    failures: list[str] = []
    doc = _class_doc(cls)
    if doc is None:
        failures.append(f"{where}: missing docstring")
    parsed = _parse(doc, where, failures) if doc else None
    documented = _documented(parsed)
    init = cls.__dict__.get("__init__")
    if inspect.isfunction(init) and init.__doc__:
        documented |= _documented(_parse(inspect.cleandoc(init.__doc__), where, failures))
    # A dataclass's fields may be documented as Attributes (a result record)
    # rather than Parameters (a configuration object).
    fields_doc = (
        frozenset(_documented(parsed, ("Attributes",)))
        if dataclasses.is_dataclass(cls)
        else frozenset()
    )
    if not issubclass(cls, (enum.Enum, BaseException)):
        params, var_kw = _signature_params(cls)
        if doc is not None:
            failures += _compare(where, params, var_kw, documented, fields_doc)
    for name, kind, func in _public_members(cls):
        member = f"{where}.{name}"
        if kind == "property":
            if not inspect.getdoc(func):
                failures.append(f"{member}: missing docstring")
        else:
            failures += check_function(func, member)
    return failures


def check_module(module: types.ModuleType, public: set[str] | None = None) -> list[str]:
    """Problems with the docstrings of everything ``module`` exports.

    An exported object is checked here when ``module`` defines it, or when the
    module that defines it is not itself among the ``public`` modules checked
    (a re-export from a private module).
    """
    name = module.__name__
    failures: list[str] = []
    if not (module.__doc__ or "").strip():
        failures.append(f"{name}: missing module docstring")
    exported = getattr(module, "__all__", None)
    if exported is None:
        exported = [
            n
            for n, v in vars(module).items()
            if not n.startswith("_") and getattr(v, "__module__", None) == name
        ]
    for attr in exported:
        if not hasattr(module, attr):
            failures.append(f"{name}.{attr}: listed in __all__ but not defined")
            continue
        obj = getattr(module, attr)
        if not (inspect.isclass(obj) or inspect.isfunction(obj)) or not _own(obj):
            continue
        home = obj.__module__
        if home != name and (public is None or home in public):
            continue  # checked in the module that defines it
        where = f"{name}.{attr}"
        failures += check_class(obj, where) if inspect.isclass(obj) else check_function(obj, where)
    return failures


# -------------------------------------------------------------- the library
def _exists(sub: str) -> bool:
    return (PKG_DIR / sub / "__init__.py").is_file() or (PKG_DIR / f"{sub}.py").is_file()


def _public_module_names() -> list[str]:
    names = {"mentaltrack"}
    errors: list[str] = []
    for info in pkgutil.walk_packages(mentaltrack.__path__, "mentaltrack.", onerror=errors.append):
        if not _is_private(info.name) and not info.name.endswith("__main__"):
            names.add(info.name)
    # A package that failed to import hides its submodules; keep it so its test fails.
    names.update(e for e in errors if not _is_private(e))
    return sorted(names)


PUBLIC_MODULES = _public_module_names()
MISSING = [f"mentaltrack.{s}" for s in EXPECTED if not _exists(s)]


@pytest.mark.parametrize("modname", PUBLIC_MODULES + MISSING)
def test_module_docstrings(modname: str) -> None:
    if modname in MISSING:
        pytest.skip(f"{modname} does not exist yet")
    module = importlib.import_module(modname)  # an import error fails here
    failures = check_module(module, public=set(PUBLIC_MODULES))
    assert not failures, f"{len(failures)} docstring problem(s):\n" + "\n".join(failures)


def test_expected_subpackages_are_walked() -> None:
    """Every expected subpackage that exists is among the modules checked."""
    for sub in EXPECTED:
        if _exists(sub):
            assert f"mentaltrack.{sub}" in PUBLIC_MODULES


# ------------------------------------------------------- the checker can fail
def _undocumented(a, b=1):  # noqa: ANN001, ANN202 - deliberately bare
    return a + b


def _half_documented(a: float, b: float, *args: Any, c: int = 0, **kwargs: Any) -> float:
    """Add numbers.

    Parameters
    ----------
    a : float
        First.
    """
    return a + b + c


def _grouped(v: float, omega: float, dt: float) -> float:
    """Grouped parameter names count for each name.

    Parameters
    ----------
    v, omega : float
        Speeds.
    dt : float
        Step.
    """
    return v * omega * dt


def _stale(a: float) -> float:
    """A documented parameter that the signature lost.

    Parameters
    ----------
    a : float
        Kept.
    gone : int
        Removed from the code, still in the docs.
    """
    return a


def _bad_section(a: float) -> float:
    """Unknown section header.

    Parameters
    ----------
    a : float
        A.

    Exemples
    --------
    Misspelt.
    """
    return a


def test_checker_reports_missing_docstring() -> None:
    assert check_function(_undocumented, "m._undocumented") == [
        "m._undocumented: missing docstring"
    ]


def test_checker_reports_missing_parameters() -> None:
    failures = check_function(_half_documented, "m.f")
    assert failures == ["m.f: missing parameter 'b'", "m.f: missing parameter 'c'"]


def test_checker_accepts_grouped_names() -> None:
    assert check_function(_grouped, "m.g") == []


def test_checker_reports_stale_parameters() -> None:
    assert check_function(_stale, "m.s") == [
        "m.s: documents parameter 'gone' that is not in the signature"
    ]


def test_checker_reports_numpydoc_warnings() -> None:
    failures = check_function(_bad_section, "m.b")
    assert len(failures) == 1 and "numpydoc" in failures[0] and "Exemples" in failures[0]


def test_checker_on_classes_and_a_module() -> None:
    @dataclasses.dataclass(frozen=True)
    class NoDoc:
        x: float = 0.0

    @dataclasses.dataclass(frozen=True)
    class Fields:
        """Fields documented in the class docstring.

        Parameters
        ----------
        x, y : float
            Coordinates.
        """

        x: float = 0.0
        y: float = 0.0
        z: float = 0.0

        @property
        def norm(self) -> float:
            return (self.x**2 + self.y**2) ** 0.5

        def scale(self, k: float) -> Fields:
            """Scaled copy (its parameter is undocumented)."""
            return Fields(k * self.x, k * self.y, k * self.z)

        def _private(self, q: int) -> None:
            pass

    mod = types.ModuleType("fake", "A fake module.")
    for obj in (NoDoc, Fields, _grouped, _undocumented):
        obj.__module__ = "mentaltrack.fake"
        setattr(mod, obj.__name__, obj)
    Fields.scale.__module__ = Fields.norm.fget.__module__ = "mentaltrack.fake"
    mod.__name__ = "mentaltrack.fake"
    mod.__all__ = ["NoDoc", "Fields", "_grouped", "_undocumented", "nothing_here"]
    assert check_module(mod) == [
        "mentaltrack.fake.NoDoc: missing docstring",
        "mentaltrack.fake.Fields: missing parameter 'z'",
        "mentaltrack.fake.Fields.norm: missing docstring",
        "mentaltrack.fake.Fields.scale: missing parameter 'k'",
        "mentaltrack.fake._undocumented: missing docstring",
        "mentaltrack.fake.nothing_here: listed in __all__ but not defined",
    ]


def test_checker_accepts_dataclass_attributes() -> None:
    @dataclasses.dataclass(frozen=True)
    class Record:
        """A result record.

        Attributes
        ----------
        a : float
            First.
        """

        a: float
        b: float

    Record.__module__ = "mentaltrack.fake"
    assert check_class(Record, "m.Record") == ["m.Record: missing parameter 'b'"]
