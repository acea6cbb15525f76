"""The Examples of the public API's docstrings run as written (``pipeline``, ``pipeline.api``,
``pipeline.frames`` and its readers)."""
import doctest
import importlib

import pytest

MODULES = ["pipeline", "pipeline.api", "pipeline.frames", "pipeline.frames.reader", "pipeline.frames.array"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed (see the output above)"


def test_every_public_name_is_documented_with_an_example():
    import pipeline

    for name in pipeline.__all__:
        obj = getattr(pipeline, name)
        doc = obj.__doc__ or ""
        assert "Examples" in doc, f"pipeline.{name} has no Examples section"
        assert len(doc) > 200, f"pipeline.{name} is barely documented"
