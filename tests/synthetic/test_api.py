"""The public API of synthetic: every exported name exists, is documented, and its examples run."""
import doctest
import importlib

import pytest

import synthetic


def test_all_names_exist_and_are_documented():
    for name in synthetic.__all__:
        obj = getattr(synthetic, name)
        if callable(obj):
            doc = obj.__doc__ or ""
            assert doc.strip(), f"synthetic.{name} has no docstring"
            assert "Examples" in doc, f"synthetic.{name} has no Examples section"


def test_synthetic_imports_no_pipeline():
    import ast
    from pathlib import Path

    for path in Path(synthetic.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            for n in names:
                assert n.split(".")[0] != "pipeline", f"{path.name} imports {n}"


@pytest.mark.parametrize("module", synthetic.PUBLIC_MODULES + ("synthetic",))
def test_docstring_examples_run(module):
    mod = importlib.import_module(module)
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
