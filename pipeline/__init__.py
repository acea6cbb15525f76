"""drumflow's image-analysis pipeline: frames to beads, tracks, profiles and interfaces.

``pipeline.load_results(PATH)`` reads any drumflow output into dataclasses and DataFrames
(imported on first use, so that the command line starts fast).
"""


def __getattr__(name: str):
    if name == "load_results":
        from pipeline.store.results import load_results

        return load_results
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
