"""drumflow's image-analysis pipeline: frames to beads, tracks, profiles and interfaces.

The public Python API, in the conventions of trackpy and pims:

* :func:`open_frames`: any movie (a directory of images, a multipage TIFF, a ``.cine``, a
  ``.mraw``, a video file, a numpy stack, a pims sequence) as one lazy sequence of 2-D frames;
* :func:`prepare`: real camera frames readied (region of interest, static background, flat
  field, flicker, dead pixels), every step off unless asked for;
* :func:`locate` (one frame) and :func:`batch` (a movie): bead centres as a DataFrame with
  trackpy's columns ``y``, ``x``, ``mass``, ``size`` (and ``frame``);
* :func:`link`: those features into tracks, a DataFrame with a ``particle`` column that
  trackpy's ``compute_drift``, ``filter_stubs`` and ``emsd`` take;
* :func:`load_scene`, :func:`run_scene` and :func:`load_results`: a scene config analysed end to
  end, and any drumflow output read back as :class:`Results`.

Each name is imported on first use, so that ``import pipeline`` (and so every ``drumflow``
command) starts fast.

Examples
--------
>>> import numpy as np
>>> import pipeline
>>> frames = pipeline.open_frames(np.zeros((4, 32, 32), np.uint8))
>>> len(frames), frames.frame_shape
(4, (32, 32))
>>> sorted(pipeline.__all__)[:3]
['FrameSource', 'Results', 'batch']
"""

__all__ = ["open_frames", "prepare", "locate", "batch", "link", "load_scene", "run_scene", "load_results",
           "FrameSource", "Results"]

_WHERE = {
    "open_frames": "pipeline.frames",
    "FrameSource": "pipeline.frames",
    "locate": "pipeline.api",
    "prepare": "pipeline.api",
    "batch": "pipeline.api",
    "link": "pipeline.api",
    "run_scene": "pipeline.api",
    "load_scene": "pipeline.api",
    "load_results": "pipeline.api",
    "Results": "pipeline.store.results",
}


def __getattr__(name: str):
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(where), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
