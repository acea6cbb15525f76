"""Frame sources: one reader protocol (:class:`FrameSource`), one module per format.

:func:`open_frames` picks the reader from what it is given: a directory of image files
(:mod:`pipeline.frames.directory`), a multipage TIFF (:mod:`pipeline.frames.tiff`), a Phantom
``.cine`` (:mod:`pipeline.frames.cine`, through pims), a Photron ``.mraw`` with its ``.cih``/``.cihx``
header (:mod:`pipeline.frames.mraw`), a video file read by OpenCV's FFmpeg (:mod:`pipeline.frames.video`:
``.avi``, ``.mp4``, ``.mov``, ``.mkv``, ...), or frames already in memory: a numpy stack or a pims
sequence (:mod:`pipeline.frames.array`).  Every source has the protocol of
:mod:`pipeline.frames.reader`: ``len``, ``src[i]``, ``src[a:b]``, iteration, ``frame_shape``,
``dtype``, ``frame_rate`` and ``timestamps`` (None where the file has no such thing).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import InputError

from pipeline.frames.directory import ImageDirectory
from pipeline.frames.reader import FrameReader, FrameSource, FrameSubset
from pipeline.frames.tiff import MultipageTiff
from pipeline.frames.array import ArrayFrames, SequenceFrames

__all__ = ["open_frames", "FrameSource", "FrameReader", "FrameSubset", "ImageDirectory", "MultipageTiff",
           "ArrayFrames", "SequenceFrames"]

def open_frames(source) -> FrameSource:
    """Open a movie as a lazy sequence of 2-D grey frames, whatever holds it.

    Parameters
    ----------
    source : str, Path, numpy.ndarray, sequence or FrameSource
        A directory of image files (PNG, TIFF, BMP; natural order of the names), a multipage TIFF
        (``.tif``, ``.tiff``), a Phantom ``.cine``, a Photron ``.mraw`` (or its ``.cih``/``.cihx``
        header), a video file (``.avi``, ``.mp4``, ``.mov``, ``.mkv``, ``.webm``, ... as OpenCV's
        FFmpeg reads it); an (n, rows, cols) or (n, rows, cols, 3) numpy stack; a pims reader or any
        sequence of (rows, cols) or (rows, cols, 3) arrays; or a frame source (returned as is).

    Returns
    -------
    FrameSource
        ``len(src)`` frames; ``src[i]`` the (rows, cols) frame ``i`` (negative ``i`` from the end);
        ``src[a:b:c]`` a lazy sub-sequence; iteration in order; ``src.frame_shape`` (rows, cols),
        ``src.dtype`` (uint8, uint16 or float32; colour becomes grey), ``src.frame_rate`` (Hz) and
        ``src.timestamps`` ((n,) s) where the file carries them, else None.  Nothing is decoded
        until asked for (the first frame, to learn the shape, for most formats).  Readers holding
        a file open close with ``src.close()`` or a ``with`` block.

    Raises
    ------
    pipeline.errors.InputError
        The path does not exist, its suffix is not a known format, or the file is unreadable
        (the message names it).

    Examples
    --------
    >>> import numpy as np
    >>> import pipeline
    >>> stack = np.random.default_rng(0).integers(0, 255, (10, 48, 64), dtype=np.uint8)
    >>> frames = pipeline.open_frames(stack)
    >>> len(frames), frames.frame_shape, frames.dtype
    (10, (48, 64), dtype('uint8'))
    >>> frames[-1].shape, len(frames[2:8:2]), frames.frame_rate is None
    ((48, 64), 3, True)
    >>> sum(1 for frame in frames)
    10
    """
    if isinstance(source, FrameReader):
        return source
    if isinstance(source, np.ndarray):
        return ArrayFrames(source)
    if not isinstance(source, (str, Path)):
        if all(hasattr(source, a) for a in ("get_frame", "name", "shape", "dtype", "__len__")):
            return source  # another reader of this protocol (a read-ahead wrapper, say)
        if hasattr(source, "__len__") and hasattr(source, "__getitem__"):
            return SequenceFrames(source)
        raise InputError(f"{type(source).__name__}: not a frame source (expected a path, a numpy stack "
                         "or a sequence of frames)")
    from pipeline.frames.video import VIDEO_SUFFIXES

    path = Path(source)
    if path.is_dir():
        return ImageDirectory(path)
    suffix = path.suffix.lower()
    expected = ("a directory of images, a multipage TIFF, a .cine, a .mraw/.cih/.cihx or a video file "
                "(.avi, .mp4, .mov, .mkv, ...)")
    if not path.exists():
        raise InputError(f"{path}: frames not found (expected {expected})")
    if suffix in {".tif", ".tiff"}:
        return MultipageTiff(path)
    if suffix == ".cine":
        from pipeline.frames.cine import CineFile

        return CineFile(path)
    if suffix in {".mraw", ".cih", ".cihx"}:
        from pipeline.frames.mraw import MrawFile

        return MrawFile(path)
    if suffix in VIDEO_SUFFIXES:
        from pipeline.frames.video import VideoFile

        return VideoFile(path)
    raise InputError(f"{path}: unsupported frame source (expected {expected})")
