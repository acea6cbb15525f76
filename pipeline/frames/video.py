"""Video files (AVI, MP4, MOV, MKV, ... every container OpenCV's FFmpeg reads) through OpenCV's
VideoCapture, read sequentially.

Seeking in a video is not frame-exact (a codec with key frames lands on the key frame before the
target, and OpenCV's position property can be off by one), so this reader never seeks: it
decodes forward from its current position, and re-opens the file to go back.  Reading the frames
in order (as the pipeline does) costs one decode per frame; random access costs up to the whole
movie per backward step.

The header's frame count is used only if the file is large enough to hold that many frames;
otherwise (no count, or a corrupt header claiming billions) the frames are counted by decoding
through the file, so that no allocation is ever sized by a header.

``fps`` is the frame rate in the file's header.  A high-speed camera's video export often stores a
*playback* rate (e.g. 30 fps) instead of the recording rate: check it, and give the recording
rate in the scene's ``[scene] fps``.  The frame times a video carries are those of a constant
rate, so ``timestamps_s = arange(n) / fps``.  Frames are 8-bit (OpenCV decodes to 8-bit BGR);
colour is converted to grey.  Lossless codecs (FFV1, HuffYUV, uncompressed) keep the pixels
exact; a lossy one (MJPG, XVID, MPEG-4, H.264) changes them.
"""
from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import InputError
from pipeline.frames.reader import FrameReader, to_grey

# the containers open_frames hands to this reader (OpenCV's FFmpeg reads more; rename to one of these)
VIDEO_SUFFIXES = {".avi", ".mp4", ".m4v", ".mov", ".mkv", ".webm", ".wmv", ".mpg", ".mpeg", ".flv", ".ogv", ".mjpeg"}


def kind_of(path: Path) -> str:
    """What to call the file in messages: "AVI" for an .avi, else "video"."""
    return "AVI" if path.suffix.lower() == ".avi" else "video"


def open_capture(path: Path) -> cv2.VideoCapture:
    """An opened VideoCapture on ``path`` (FFmpeg back end), or InputError."""
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        raise InputError(f"{path}: not a readable {kind_of(path)} (OpenCV could not open it: corrupt, or an unknown codec)")
    return cap


def count_frames(path: Path) -> int:
    """Frames in the file by decoding through it (for files whose header gives no count, or an
    implausible one)."""
    cap = open_capture(path)
    n = 0
    while cap.grab():
        n += 1
    cap.release()
    return n


MIN_BYTES_PER_FRAME = 8
"""The fewest bytes a frame takes in any container (an AVI chunk's header alone is 8 bytes)."""


def plausible_count(header_count: float, file_bytes: int) -> bool:
    """Whether a header's frame count can be true of a file of ``file_bytes`` bytes: a count the
    file is too small to hold (a corrupt or hostile header) is not trusted, so that it never sizes
    an allocation.

    Examples
    --------
    >>> plausible_count(1000, 10_000_000), plausible_count(2 ** 32 - 1, 10_000_000)
    (True, False)
    """
    return 0 < header_count and header_count * MIN_BYTES_PER_FRAME <= file_bytes


class VideoFile(FrameReader):
    """A video file (any container OpenCV's FFmpeg reads) as a frame source, read forward only.

    Parameters
    ----------
    path : str or Path
        The ``.avi``, ``.mp4``, ``.mov``, ``.mkv``, ... file.

    Attributes
    ----------
    shape : (rows, cols)
    dtype : uint8
    fps : float or None
        The frame rate in the file's header (Hz); None if it gives none.
    timestamps_s : (n,) float64 array or None
        ``arange(n) / fps``.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: {kind_of(self.path)} file not found")
        self._lock = threading.Lock()
        self._cap = open_capture(self.path)
        self._next = 0  # index of the frame the next read() returns
        header = float(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if np.isfinite(header) and plausible_count(header, self.path.stat().st_size):
            self._n = int(round(header))
        else:  # no count, or one the file cannot hold: count by reading (bounded by the file)
            self._n = count_frames(self.path)
        if self._n == 0:
            raise InputError(f"{self.path}: the {kind_of(self.path)} holds no frames")
        rate = float(self._cap.get(cv2.CAP_PROP_FPS))
        self.fps = rate if rate > 0 and np.isfinite(rate) else None
        self.timestamps_s = np.arange(self._n) / self.fps if self.fps else None
        first = self.get_frame(0)
        self.shape = first.shape
        self.dtype = first.dtype

    def __len__(self) -> int:
        return self._n

    def _rewind(self) -> None:
        self._cap.release()
        self._cap = open_capture(self.path)
        self._next = 0

    def get_frame(self, i: int) -> np.ndarray:
        """Frame ``i``, decoded forward from the current position (re-opening to go back)."""
        if not 0 <= i < self._n:
            raise IndexError(f"frame {i} out of range (0..{self._n - 1})")
        with self._lock:
            if i < self._next:
                self._rewind()
            while self._next < i:
                if not self._cap.grab():
                    raise self._short(self._next)
                self._next += 1
            ok, img = self._cap.read()
            if not ok or img is None:
                raise self._short(i)
            self._next += 1
        img = to_grey(img)
        if hasattr(self, "shape") and img.shape != self.shape:
            raise InputError(f"{self.name(i)}: frame size {img.shape[1]}x{img.shape[0]} differs from the first frame's")
        return img

    def _short(self, i: int) -> InputError:
        return InputError(f"{self.name(i)}: unreadable frame (the {kind_of(self.path)} header says {self._n} frames; "
                          "the file is truncated or corrupt)")


    def close(self) -> None:
        self._cap.release()


AviFile = VideoFile  # the older name, kept for its callers
