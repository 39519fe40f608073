"""Contract tests: public API documented (numpydoc), examples run, unknown options rejected."""

from __future__ import annotations

import doctest
import importlib
import inspect
import pkgutil

import pytest

import clustersync

MODULES = [m.name for m in pkgutil.iter_modules(clustersync.__path__) if not m.name.startswith("_")]


def _public_callables(module):
    for name, obj in vars(module).items():
        if name.startswith("_"):
            continue
        if getattr(obj, "__module__", None) != module.__name__:
            continue  # imported from elsewhere
        py = getattr(obj, "py_func", obj)  # numba dispatchers wrap the Python function
        if inspect.isfunction(py) or inspect.isclass(obj):
            yield name, obj, py


@pytest.mark.parametrize("modname", MODULES)
def test_every_public_callable_has_a_docstring(modname):
    module = importlib.import_module(f"clustersync.{modname}")
    assert module.__doc__ and module.__doc__.strip(), f"{modname} has no module docstring"
    missing = [name for name, _, py in _public_callables(module) if not (py.__doc__ or "").strip()]
    assert not missing, f"undocumented in clustersync.{modname}: {missing}"


def _params(func) -> list[str]:
    sig = inspect.signature(func)
    return [p for p in sig.parameters if p not in ("self", "cls")]


@pytest.mark.parametrize("name", sorted(clustersync.__all__))
def test_exported_functions_have_numpydoc_sections(name):
    obj = getattr(clustersync, name)
    if not inspect.isfunction(obj):
        return
    doc = obj.__doc__ or ""
    params = _params(obj)
    if params:
        assert "Parameters\n" in doc, f"{name}: no Parameters section"
        for p in params:
            assert p in doc.split("Returns")[0], f"{name}: parameter {p!r} undocumented"
    assert "Returns\n" in doc, f"{name}: no Returns section"


@pytest.mark.parametrize("name", sorted(n for n in clustersync.__all__
                                        if inspect.isclass(getattr(clustersync, n))))
def test_exported_classes_document_their_fields(name):
    cls = getattr(clustersync, name)
    doc = cls.__doc__ or ""
    assert doc.strip(), f"{name} has no docstring"
    fields = getattr(cls, "__dataclass_fields__", None) or dict.fromkeys(
        getattr(cls, "_fields", ()))
    undocumented = [f for f in fields if f not in doc]
    assert not undocumented, f"{name}: fields {undocumented} not in its docstring"


@pytest.mark.parametrize("modname", MODULES)
def test_docstring_examples_run(modname):
    module = importlib.import_module(f"clustersync.{modname}")
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0


@pytest.mark.parametrize("factory", [
    lambda: clustersync.Gains(k_bar=1.0),
    lambda: clustersync.ControllerConfig(gain=1.0),
    lambda: clustersync.cluster_forward([[0, 0, 0], [1, 0, 0], [0, 1, 0]], signed=True),
])
def test_unknown_keywords_are_rejected(factory):
    with pytest.raises(TypeError, match="unexpected keyword"):
        factory()
