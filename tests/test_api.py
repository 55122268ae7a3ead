"""The public surface: names, documentation, typing, and no torch in the core."""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import adlstate


def test_all_is_sorted_and_complete() -> None:
    assert adlstate.__all__ == sorted(adlstate.__all__)
    for name in adlstate.__all__:
        assert hasattr(adlstate, name), name


def test_every_public_name_is_documented() -> None:
    for name in adlstate.__all__:
        obj = getattr(adlstate, name)
        if name.startswith("__"):
            continue
        assert inspect.getdoc(obj), f"adlstate.{name} has no docstring"
        if inspect.isclass(obj):
            for member_name, member in vars(obj).items():
                if member_name.startswith("_") or not callable(member):
                    continue
                assert inspect.getdoc(member), f"adlstate.{name}.{member_name} has no docstring"


def test_no_module_imports_a_private_name_of_another() -> None:
    # was: adlstate.cli imported adlstate.store._normalise_url; a helper two
    # modules need is public in the module that owns it (private modules,
    # the package's plumbing, are imported by name)
    import ast
    import importlib

    root = Path(adlstate.__file__).resolve().parent.parent
    reached = []
    for package in ("adlstate", "adlstate_models"):
        for path in sorted((root / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if not isinstance(node, ast.ImportFrom) or node.level or not node.module:
                    continue
                if node.module.split(".")[0] not in ("adlstate", "adlstate_models"):
                    continue
                for alias in node.names:
                    if not alias.name.startswith("_"):
                        continue
                    try:
                        importlib.import_module(f"{node.module}.{alias.name}")
                    except ModuleNotFoundError:
                        reached.append(f"{path.relative_to(root)}: {node.module}.{alias.name}")
    assert reached == []


def test_package_is_typed() -> None:
    assert (Path(adlstate.__file__).parent / "py.typed").is_file()


def test_core_never_imports_torch() -> None:
    code = (
        "import sys, adlstate, adlstate.testing; "
        "assert 'torch' not in sys.modules, sorted(m for m in sys.modules if 'torch' in m)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_errors_inherit_matching_builtins() -> None:
    assert issubclass(adlstate.ShapeError, ValueError)
    assert issubclass(adlstate.UnknownLabelError, KeyError)
    assert issubclass(adlstate.NotSeededError, RuntimeError)
    for name in adlstate.__all__:
        obj = getattr(adlstate, name)
        if inspect.isclass(obj) and issubclass(obj, Exception):
            assert issubclass(obj, adlstate.AdlStateError)
    error = adlstate.UnknownLabelError("Unknown class 'x'.", "x")
    assert str(error) == "Unknown class 'x'." and error.value == "x"


def test_models_package_documents_every_public_name() -> None:
    import pytest

    pytest.importorskip("torch", exc_type=ImportError)
    import adlstate_models

    assert adlstate_models.__all__ == sorted(adlstate_models.__all__)
    for name in adlstate_models.__all__:
        assert inspect.getdoc(getattr(adlstate_models, name)), f"adlstate_models.{name}"


def test_the_api_reference_covers_every_public_module() -> None:
    # Sphinx autodoc documents each module's __all__ (docs/api.rst; built by .ci/run)
    text = (Path(__file__).resolve().parent.parent / "docs" / "api.rst").read_text()
    modules = ["adlstate", "adlstate_models"] + [
        f"adlstate.{name}" for name in adlstate.__all__ if inspect.ismodule(getattr(adlstate, name))
    ]
    for module in modules:
        assert f".. automodule:: {module}\n" in text, module


@pytest.mark.parametrize(
    ("module", "missing", "extra"),
    [
        ("adlstate.testing", "hypothesis", "adlstate[testing]"),
        ("adlstate_models", "torch", "[models]"),
    ],
)
def test_a_missing_optional_dependency_names_the_extra(module, missing, extra) -> None:
    # None in sys.modules makes "import hypothesis" (or torch) raise ImportError
    code = f"import sys; sys.modules[{missing!r}] = None; import {module}"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 1
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError:") and missing in last and extra in last, last
