"""Photron .mraw reader: .mraw + .cih/.cihx pairs written here with known pixels, rate and start frame.

The writer packs 12-bit pixels as Photron does, two in three bytes with big-endian nibbles
(p0 high byte, p0 low nibble | p1 high nibble, p1 low byte), and writes 16-bit pixels
little-endian; the .cih is the camera's "Key : Value" text and the .cihx its XML, here after a
binary preamble as some Photron software writes it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.frames import open_frames
from pipeline.frames.mraw import MrawFile, unpack12


def pack12(pixels: np.ndarray) -> bytes:
    p = pixels.astype(np.uint16).reshape(-1, 2)
    out = np.empty((len(p), 3), np.uint8)
    out[:, 0] = p[:, 0] >> 4
    out[:, 1] = ((p[:, 0] & 0xF) << 4) | (p[:, 1] >> 8)
    out[:, 2] = p[:, 1] & 0xFF
    return out.tobytes()


def mraw_bytes(frames: np.ndarray, bits: int) -> bytes:
    if bits == 8:
        return frames.astype(np.uint8).tobytes()
    if bits == 16:
        return frames.astype("<u2").tobytes()
    return b"".join(pack12(f) for f in frames)


def cih_text(n, rows, cols, bits, fps, start=0, step=1, **extra) -> str:
    fields = {"Date": "2024/5/1", "Camera Type": "FASTCAM SA-Z", "Record Rate(fps)": fps,
              "Shutter Speed(s)": "1/20000", "Original Total Frame": 5 * n, "Total Frame": n,
              "Start Frame": start, "Save Step": step, "Image Width": cols, "Image Height": rows,
              "Color Type": "Mono", "Color Bit": bits, "File Format": "MRaw", "EffectiveBit Depth": 12,
              "EffectiveBit Side": "Lower", "Device Last Error": "-1:0xffffffff"}
    fields.update(extra)
    lines = ["#Camera Information Header"] + [f"{k} : {v}" for k, v in fields.items()]
    # later sections repeat keys (e.g. a resave's header): the first occurrence counts
    return "\n".join(lines + ["", "#Resave", "Total Frame : 999", "Partition Number: 1", "END", ""])


def cihx_bytes(n, rows, cols, bits, fps, start=0) -> bytes:
    xml = f"""<?xml version="1.0" encoding="UTF-8"?>
<cih>
  <fileInfo><date>2024/05/01</date></fileInfo>
  <recordInfo><recordRate>{fps}</recordRate><shutterSpeed>20000</shutterSpeed></recordInfo>
  <frameInfo><totalFrame>{n}</totalFrame><recordedFrame>{5 * n}</recordedFrame><startFrame>{start}</startFrame></frameInfo>
  <imageDataInfo>
    <resolution><width>{cols}</width><height>{rows}</height></resolution>
    <colorInfo><type>Mono</type><bit>{bits}</bit></colorInfo>
    <effectiveBit><depth>12</depth><side>Lower</side></effectiveBit>
  </imageDataInfo>
  <imageFileInfo><fileFormat>MRaw</fileFormat></imageFileInfo>
</cih>
"""
    return b"\x00\x01\x02binary preamble\xff" + xml.encode()


def movie(bits, n=5, rows=4, cols=6, seed=3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    top = {8: 255, 12: 4095, 16: 65535}[bits]
    f = rng.integers(0, top, (n, rows, cols), endpoint=True)
    f[0, 0, :2] = [0, top]  # the extremes survive packing
    return f.astype(np.uint8 if bits == 8 else np.uint16)


@pytest.mark.parametrize("bits", [8, 12, 16])
def test_cih_pixels_count_rate_and_times(tmp_path, bits):
    frames = movie(bits)
    (tmp_path / "m.mraw").write_bytes(mraw_bytes(frames, bits))
    (tmp_path / "m.cih").write_text(cih_text(5, 4, 6, bits, 50000, start=-2, step=2))
    for given in ("m.mraw", "m.cih"):  # either file of the pair
        src = open_frames(tmp_path / given)
        assert isinstance(src, MrawFile)
        assert len(src) == 5 and src.shape == (4, 6)
        assert src.dtype == (np.uint8 if bits == 8 else np.uint16)
        assert src.fps == 25000.0  # every second recorded frame saved
        np.testing.assert_allclose(src.timestamps_s, (-2 + 2 * np.arange(5)) / 50000, rtol=0, atol=1e-15)
        for i in (4, 0, 2):
            np.testing.assert_array_equal(src.get_frame(i), frames[i])
        np.testing.assert_array_equal(np.stack(list(src)), frames)
    with pytest.raises(IndexError):
        src.get_frame(5)


def test_cihx_header(tmp_path):
    frames = movie(12, n=3, rows=2, cols=8)
    (tmp_path / "x.mraw").write_bytes(mraw_bytes(frames, 12))
    (tmp_path / "x.cihx").write_bytes(cihx_bytes(3, 2, 8, 12, 1000, start=10))
    src = open_frames(tmp_path / "x.mraw")
    assert src.header_path.name == "x.cihx" and src.fps == 1000.0
    np.testing.assert_allclose(src.timestamps_s, [0.010, 0.011, 0.012], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(np.stack(list(src)), frames)


def test_unpack12_is_the_inverse_of_packing():
    v = np.arange(4096, dtype=np.uint16)
    np.testing.assert_array_equal(unpack12(np.frombuffer(pack12(v), np.uint8)), v)


@pytest.mark.parametrize("problem, message", [
    ("truncated", r"m\.mraw: .*truncated"), ("longer", r"m\.mraw: .*disagree"), ("no_header", r"no \.cih or \.cihx"),
    ("no_mraw", r"m\.cih: no \.mraw"), ("missing_key", r"m\.cih: the \.cih header has no 'Image Height'"),
    ("not_number", r"m\.cih: header value 'Total Frame'"), ("bits", r"m\.cih: 10 bits"),
    ("colour", r"m\.cih: colour MRAW"), ("not_cih", r"m\.cih: not a Photron"), ("bad_xml", r"m\.cihx: .*not valid XML"),
    ("odd12", r"even pixel count"),
])
def test_bad_files_name_the_file(tmp_path, problem, message):
    frames = movie(8)
    data = mraw_bytes(frames, 8)
    header = cih_text(5, 4, 6, 8, 1000)
    mraw, cih = tmp_path / "m.mraw", tmp_path / "m.cih"
    if problem == "truncated":
        data = data[:-1]
    elif problem == "longer":
        data = data + bytes(24)
    elif problem == "missing_key":
        header = header.replace("Image Height : 4\n", "")
    elif problem == "not_number":
        header = header.replace("Total Frame : 5", "Total Frame : five")
    elif problem == "bits":
        header = header.replace("Color Bit : 8", "Color Bit : 10")
    elif problem == "colour":
        header = header.replace("Color Type : Mono", "Color Type : Color")
    elif problem == "not_cih":
        header = "hello world\n"
    elif problem == "odd12":
        header = cih_text(1, 3, 3, 12, 1000)
        data = bytes(14)
    if problem != "no_mraw":
        mraw.write_bytes(data)
    if problem == "bad_xml":
        cih = tmp_path / "m.cihx"
        cih.write_bytes(b"<cih><frameInfo></cih>")
    elif problem != "no_header":
        cih.write_text(header)
    with pytest.raises(InputError, match=message):
        open_frames(cih if problem == "no_mraw" else mraw)


def test_drumflow_run_on_an_mraw_movie(tmp_path):
    """A rendered slice movie saved as .mraw + .cih goes through the whole slice analysis."""
    import cv2

    from pipeline.run.scene_runner import run_scene
    from synthetic import render_movie as render_doc
    from pipeline.store.results import load_results
    from pipeline.config.scene import load_scene

    doc = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
           "beads": {"diameter_mm": 3.0}, "drum": {"gap_mm": 7.0}, "render": {"seed": 3, "n_frames": 30}}
    scene_path = render_doc(doc, tmp_path / "movie")
    pngs = sorted((scene_path.parent / "frames").glob("*.png"))
    frames = np.stack([cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in pngs])
    n, rows, cols = frames.shape
    (tmp_path / "cam.mraw").write_bytes(mraw_bytes(frames, 8))
    (tmp_path / "cam.cih").write_text(cih_text(n, rows, cols, 8, 1000))
    scene = load_scene(scene_path, [f"scene.frames={tmp_path / 'cam.cih'}"])
    run_scene(scene, tmp_path / "cam.h5")
    r = load_results(tmp_path / "cam.h5")
    assert r.slice.n_frames == 30 and r.source.endswith("cam.cih")
    assert abs(r.slice.theta_deg - 35.0) < 0.5


def test_bare_mraw_takes_its_frame_rate_from_the_file(tmp_path, capsys):
    """``drumflow run movie.cih --pixel-size --bead-diameter``: no --fps, the file's rate is used and stored."""
    import cv2
    import h5py

    from pipeline.cli.main import main
    from synthetic import render_movie as render_doc

    doc = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
           "beads": {"diameter_mm": 3.0}, "render": {"seed": 4, "n_frames": 25}}
    scene_path = render_doc(doc, tmp_path / "movie")
    frames = np.stack([cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                       for p in sorted((scene_path.parent / "frames").glob("*.png"))])
    n, rows, cols = frames.shape
    (tmp_path / "cam.mraw").write_bytes(mraw_bytes(frames, 8))
    (tmp_path / "cam.cih").write_text(cih_text(n, rows, cols, 8, 1000))
    out = tmp_path / "cam.h5"
    assert main(["run", str(tmp_path / "cam.cih"), "--pixel-size", "0.227", "--bead-diameter", "3",
                 "--out", str(out), "-q"]) == 0
    with h5py.File(out) as f:
        assert f["frames"].attrs["fps"] == 1000.0 and f["frames"].attrs["fps_source"] == "file"
        assert len(f["frames/timestamps_s"]) == n and f["frames/timestamps_s"].attrs["units"] == "s"
        assert f["slice"].attrs["fps"] == 1000.0
