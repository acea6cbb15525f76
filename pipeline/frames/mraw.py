"""Photron ``.mraw`` movies with their ``.cih`` (text) or ``.cihx`` (XML) header.

Our own parser (no dependency): the header gives the frame count, the image size, the bits per
pixel of the raw data (8, 12 packed or 16), the record rate and the first frame's number relative
to the trigger; the ``.mraw`` beside it (same stem) holds the frames back to back, no padding,
and is memory-mapped so each frame is read by seeking to ``i * frame_bytes``.

Pixel layouts (monochrome only):

* 8 bit: one byte per pixel;
* 16 bit: little-endian uint16 (12-bit cameras saving in 16 bits put the value in the low bits,
  ``EffectiveBit Side : Lower``; the values are returned as stored);
* 12 bit packed: two pixels in three bytes, big-endian nibbles,
  ``p0 = b0 << 4 | b1 >> 4``, ``p1 = (b1 & 0xF) << 8 | b2``, returned as uint16.

``fps`` is the record rate divided by the save step (the header's ``Save Step``: every n-th
recorded frame saved) and ``timestamps_s`` the times relative to the trigger,
``(start_frame + i * save_step) / record_rate``.  (pyMRAW reads 12-bit files whole into memory
and pulls in test-runner dependencies, hence this small parser.)
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.frames.reader import FrameReader

HEADER_SUFFIXES = (".cih", ".cihx")


@dataclass(frozen=True)
class PhotronHeader:
    """What the reader needs from a ``.cih``/``.cihx`` header."""

    n_frames: int
    width: int
    height: int
    bits: int                 # bits per pixel in the .mraw: 8, 12 (packed) or 16
    record_rate_fps: float
    start_frame: int          # number of the first saved frame relative to the trigger
    save_step: int            # every save_step-th recorded frame was saved
    effective_bits: int | None
    colour: str               # "Mono" (others are refused)
    file_format: str          # "MRaw"

    @property
    def frame_bytes(self) -> int:
        return self.width * self.height * self.bits // 8


def _number(text: str, what: str, path: Path, kind=int):
    try:
        return kind(text.strip())
    except (ValueError, AttributeError):
        raise InputError(f"{path}: header value {what} = {text!r} is not a number") from None


def parse_cih(path: Path) -> PhotronHeader:
    """Parse a text ``.cih`` header (``Key : Value`` lines)."""
    try:
        text = path.read_bytes().decode("latin-1")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the header ({exc})") from None
    fields: dict[str, str] = {}
    for line in text.splitlines():
        m = re.match(r"^\s*([^:#][^:]*?)\s*:\s?(.*?)\s*$", line)
        if m and m.group(1) not in fields:  # the first occurrence: later sections repeat some keys
            fields[m.group(1)] = m.group(2)
    if "Total Frame" not in fields and "Image Width" not in fields:
        raise InputError(f"{path}: not a Photron .cih header (no 'Total Frame' or 'Image Width')")

    def get(key: str, kind=int, default=None):
        if key not in fields:
            if default is not None:
                return default
            raise InputError(f"{path}: the .cih header has no '{key}'")
        return _number(fields[key], f"'{key}'", path, kind)

    return PhotronHeader(
        n_frames=get("Total Frame"), width=get("Image Width"), height=get("Image Height"),
        bits=get("Color Bit"), record_rate_fps=get("Record Rate(fps)", float),
        start_frame=get("Start Frame", int, 0), save_step=get("Save Step", int, 1),
        effective_bits=get("EffectiveBit Depth", int, 0) or None,
        colour=fields.get("Color Type", "Mono"), file_format=fields.get("File Format", "MRaw"))


def parse_cihx(path: Path) -> PhotronHeader:
    """Parse an XML ``.cihx`` header (the ``<cih>`` element, after any binary preamble)."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the header ({exc})") from None
    start, end = raw.find(b"<cih>"), raw.rfind(b"</cih>")
    if start < 0 or end < start:
        raise InputError(f"{path}: not a Photron .cihx header (no <cih> element)")
    try:
        root = ET.fromstring(raw[start:end + len(b"</cih>")].decode("utf-8", errors="replace"))
    except ET.ParseError as exc:
        raise InputError(f"{path}: the .cihx header is not valid XML ({exc})") from None

    def text(where: str, default: str | None = None) -> str:
        node = root.find(where)
        if node is None or node.text is None:
            if default is not None:
                return default
            raise InputError(f"{path}: the .cihx header has no <{where}>")
        return node.text

    def get(where: str, kind=int, default: str | None = None):
        return _number(text(where, default), f"<{where}>", path, kind)

    return PhotronHeader(
        n_frames=get("frameInfo/totalFrame"), width=get("imageDataInfo/resolution/width"),
        height=get("imageDataInfo/resolution/height"), bits=get("imageDataInfo/colorInfo/bit"),
        record_rate_fps=get("recordInfo/recordRate", float), start_frame=get("frameInfo/startFrame", int, "0"),
        save_step=get("frameInfo/saveStep", int, "1"),
        effective_bits=get("imageDataInfo/effectiveBit/depth", int, "0") or None,
        colour=text("imageDataInfo/colorInfo/type", "Mono"), file_format=text("imageFileInfo/fileFormat", "MRaw"))


def check_header(h: PhotronHeader, path: Path) -> None:
    """Refuse what this reader cannot read, naming the header."""
    if h.file_format.strip().lower() != "mraw":
        raise InputError(f"{path}: File Format {h.file_format!r} is not MRaw (export the movie as .mraw)")
    if h.colour.strip().lower() not in ("mono", "monochrome", "gray", "grey"):
        raise InputError(f"{path}: colour MRAW ({h.colour!r}) is not supported; save the movie monochrome")
    if h.bits not in (8, 12, 16):
        raise InputError(f"{path}: {h.bits} bits per pixel is not supported (8, 12 packed or 16)")
    if h.n_frames <= 0 or h.width <= 0 or h.height <= 0:
        raise InputError(f"{path}: header says {h.n_frames} frames of {h.width}x{h.height} px")
    if h.bits == 12 and (h.width * h.height) % 2:
        raise InputError(f"{path}: 12-bit packed frames need an even pixel count, not {h.width}x{h.height}")
    if not h.record_rate_fps > 0 or h.save_step <= 0:
        raise InputError(f"{path}: record rate {h.record_rate_fps} fps, save step {h.save_step}: not valid")


def find_pair(path: Path) -> tuple[Path, Path]:
    """(header, mraw) for a path naming either file; the other has the same stem."""
    if path.suffix.lower() in HEADER_SUFFIXES:
        header = path
        mraw = next((p for p in (path.with_suffix(".mraw"), path.with_suffix(".MRAW")) if p.is_file()), None)
        if mraw is None:
            raise InputError(f"{path}: no .mraw file beside the header ({path.with_suffix('.mraw').name})")
        return header, mraw
    candidates = [path.with_suffix(s) for s in (".cihx", ".cih", ".CIHX", ".CIH")]
    header = next((p for p in candidates if p.is_file()), None)
    if header is None:
        raise InputError(f"{path}: no .cih or .cihx header beside the .mraw")
    return header, path


def unpack12(packed: np.ndarray) -> np.ndarray:
    """Unpack 12-bit pixels, two in three bytes (big-endian nibbles), to uint16."""
    b = packed.reshape(-1, 3).astype(np.uint16)
    out = np.empty(2 * len(b), np.uint16)
    out[0::2] = (b[:, 0] << 4) | (b[:, 1] >> 4)
    out[1::2] = ((b[:, 1] & 0xF) << 8) | b[:, 2]
    return out


class MrawFile(FrameReader):
    """A Photron ``.mraw`` movie as a frame source (memory-mapped, each frame read by seeking).

    Parameters
    ----------
    path : str or Path
        The ``.mraw`` or its ``.cih``/``.cihx`` header (same stem, same folder).

    Attributes
    ----------
    shape : (rows, cols)
    dtype : uint8 (8 bit) or uint16 (12 and 16 bit)
    fps : float
        Frames per second of the saved sequence (record rate / save step).
    timestamps_s : (n,) float64 array
        Frame times relative to the trigger (s).
    header : PhotronHeader
    """

    def __init__(self, path: str | Path):
        path = Path(path)
        self.header_path, self.path = find_pair(path)
        parse = parse_cihx if self.header_path.suffix.lower() == ".cihx" else parse_cih
        h = parse(self.header_path)
        check_header(h, self.header_path)
        self.header = h
        need = h.n_frames * h.frame_bytes
        size = self.path.stat().st_size
        if size != need:
            raise InputError(f"{self.path}: {size} bytes, but {self.header_path.name} describes {h.n_frames} frames "
                             f"of {h.width}x{h.height} px at {h.bits} bit = {need} bytes "
                             f"({'truncated' if size < need else 'header and data disagree'})")
        self._data = np.memmap(self.path, dtype=np.uint8, mode="r")
        self.shape = (h.height, h.width)
        self.dtype = np.dtype(np.uint8 if h.bits == 8 else np.uint16)
        self.fps = h.record_rate_fps / h.save_step
        self.timestamps_s = (h.start_frame + h.save_step * np.arange(h.n_frames)) / h.record_rate_fps

    def __len__(self) -> int:
        return self.header.n_frames

    def get_frame(self, i: int) -> np.ndarray:
        """Frame ``i`` as a 2-D array (a copy: the map stays read-only)."""
        n = len(self)
        if not 0 <= i < n:
            raise IndexError(f"frame {i} out of range (0..{n - 1})")
        nb = self.header.frame_bytes
        raw = self._data[i * nb:(i + 1) * nb]
        if self.header.bits == 8:
            img = np.array(raw)
        elif self.header.bits == 16:
            img = raw.view("<u2").astype(np.uint16)
        else:
            img = unpack12(raw)
        return img.reshape(self.shape)

