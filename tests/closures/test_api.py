"""The public API of closures: every exported name exists, is documented, and its examples run."""
import doctest
import importlib

import pytest

import closures


def test_all_names_exist_and_are_documented():
    for name in closures.__all__:
        obj = getattr(closures, name)
        if callable(obj):
            doc = obj.__doc__ or ""
            assert doc.strip(), f"closures.{name} has no docstring"
            assert "Examples" in doc, f"closures.{name} has no Examples section"


def test_closures_imports_no_pipeline_or_synthetic():
    import ast
    from pathlib import Path

    for path in Path(closures.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            for n in names:
                assert not n.split(".")[0] in ("pipeline", "synthetic"), f"{path.name} imports {n}"


@pytest.mark.parametrize("module", closures.PUBLIC_MODULES + ("closures",))
def test_docstring_examples_run(module):
    mod = importlib.import_module(module)
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
