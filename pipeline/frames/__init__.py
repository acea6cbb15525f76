"""Frame sources: one reader protocol (:class:`FrameSource`), one module per format.

:func:`open_frames` picks the reader from the path: a directory of image files
(:mod:`pipeline.frames.directory`), a multipage TIFF (:mod:`pipeline.frames.tiff`), a Phantom
``.cine`` (:mod:`pipeline.frames.cine`, through pims), a Photron ``.mraw`` with its ``.cih``/``.cihx``
header (:mod:`pipeline.frames.mraw`) or a video file read by OpenCV's FFmpeg
(:mod:`pipeline.frames.video`).  Camera formats also carry ``src.timestamps_s``, an (n,) array of
the frame times the file holds (s), or None.
"""
from __future__ import annotations

from pathlib import Path


from pipeline.errors import InputError

from pipeline.frames.directory import ImageDirectory
from pipeline.frames.reader import FrameReader, FrameSource, natural_key, to_grey
from pipeline.frames.tiff import MultipageTiff


def open_frames(path: str | Path) -> FrameSource:
    """Open a frame source: a directory of images, a multipage TIFF, or a camera file by its suffix."""
    path = Path(path)
    if path.is_dir():
        return ImageDirectory(path)
    suffix = path.suffix.lower()
    expected = "a directory of images, a multipage TIFF, a .cine, a .mraw/.cih/.cihx or an .avi"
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
    if suffix == ".avi":
        from pipeline.frames.video import AviFile

        return AviFile(path)
    raise InputError(f"{path}: unsupported frame source (expected {expected})")
