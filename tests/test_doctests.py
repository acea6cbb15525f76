"""The public API of each package: every exported name is documented with examples, and the
Examples of the public modules' docstrings run as written."""
import doctest
import importlib

import pytest

import closures
import synthetic

PIPELINE_MODULES = ["pipeline", "pipeline.api", "pipeline.frames", "pipeline.frames.reader", "pipeline.frames.array"]
OTHER_MODULES = [*closures.PUBLIC_MODULES, "closures", *synthetic.PUBLIC_MODULES, "synthetic"]


@pytest.mark.parametrize("name", PIPELINE_MODULES + OTHER_MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    if name in PIPELINE_MODULES:
        assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed (see the output above)"


def test_every_public_name_is_documented_with_an_example():
    import pipeline

    for name in pipeline.__all__:
        obj = getattr(pipeline, name)
        doc = obj.__doc__ or ""
        assert "Examples" in doc, f"pipeline.{name} has no Examples section"
        assert len(doc) > 200, f"pipeline.{name} is barely documented"


@pytest.mark.parametrize("package", [closures, synthetic], ids=["closures", "synthetic"])
def test_every_public_function_and_class_has_examples(package):
    for name in package.__all__:
        obj = getattr(package, name)
        if callable(obj):
            doc = obj.__doc__ or ""
            assert doc.strip(), f"{package.__name__}.{name} has no docstring"
            assert "Examples" in doc, f"{package.__name__}.{name} has no Examples section"
