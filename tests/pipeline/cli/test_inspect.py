"""``drumflow inspect``: the pictures show the located beads where they were located, of their size,
the histograms count every feature, and the parameters and counts are printed.  The truth is
``pipeline.locate``/``pipeline.batch`` on the same frames with the same parameters (the command
must draw what they find), on real microscope frames (tests/data/bulk_water) and on a rendered movie.
Also ``drumflow run`` on frames without a flowing layer (bulk_water: Brownian particles): one line
with the numbers, exit status 2, and the features and tracks still written."""
import math
import re
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

import pipeline
from pipeline.cli.main import main
from pipeline.report import overlay

BULK_WATER = Path(__file__).resolve().parents[2] / "data" / "bulk_water"


def run_cli(argv, capsys):
    status = main(argv)
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def png_shape(path: Path) -> tuple[int, ...]:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, f"{path} is not a readable PNG"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return img.shape


def ring_hits(img: np.ndarray, feats, rgb, samples: int = 16) -> np.ndarray:
    """(n,) the share of points around each feature's circle (radius from its size) that have
    colour ``rgb`` within one pixel."""
    on = np.all(img == np.array(rgb, np.uint8), axis=2)
    r = overlay.radii_px(feats)
    a = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    cols = np.rint(feats["x"].to_numpy()[:, None] + np.maximum(r, 1.0)[:, None] * np.cos(a)).astype(int)
    rows = np.rint(feats["y"].to_numpy()[:, None] + np.maximum(r, 1.0)[:, None] * np.sin(a)).astype(int)
    padded = np.pad(on, 1)
    near = np.zeros(cols.shape, bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            near |= padded[np.clip(rows + 1 + dr, 0, padded.shape[0] - 1), np.clip(cols + 1 + dc, 0, padded.shape[1] - 1)]
    return near.mean(axis=1)


def check_drawn(img: np.ndarray, feats) -> None:
    """Every located feature has its circle, and every circle pixel is on some feature's circle."""
    assert ring_hits(img, feats, overlay.DETECTION_RGB).min() >= 0.75
    on = np.all(img == np.array(overlay.DETECTION_RGB, np.uint8), axis=2)
    rows, cols = np.nonzero(on)
    x, y, r = feats["x"].to_numpy(), feats["y"].to_numpy(), np.maximum(overlay.radii_px(feats), 1.0)
    off_ring = np.full(len(rows), np.inf)
    for i in range(0, len(x), 256):
        d = np.abs(np.hypot(cols[:, None] - x[None, i:i + 256], rows[:, None] - y[None, i:i + 256]) - r[None, i:i + 256])
        off_ring = np.minimum(off_ring, d.min(axis=1))
    assert off_ring.max() <= 1.5  # rasterised rings: within a pixel diagonal of the true circle


def test_inspect_real_frames(tmp_path, capsys):
    out = tmp_path / "look"
    status, stdout, err = run_cli(["inspect", str(BULK_WATER), "--out", str(out), "--size", "11", "--invert", "-q"],
                                  capsys)
    assert status == 0, err
    assert png_shape(out / "overlay.png") == (424, 640, 3)  # the frame's own size
    assert png_shape(out / "sizes.png")[:2] == (420, 1080)  # 2 panels of 4.5 x 3.5 in at 120 dpi
    assert png_shape(out / "subpixel.png")[:2] == (384, 960)  # 2 panels of 4.0 x 3.2 in at 120 dpi
    frames = pipeline.open_frames(BULK_WATER)
    here = pipeline.locate(frames[0], 11, invert=True)
    feats = pipeline.batch(frames[0:5], 11, invert=True)
    img = cv2.imread(str(out / "overlay.png"))[:, :, ::-1]
    check_drawn(img, here)
    assert "parameters: size 11 px, invert yes, method disc (from --size/--invert)" in stdout
    assert f"frame 0: {len(here)} features; frames 0-4: {len(feats) / 5:.1f} per frame" in stdout
    assert f"median size {feats['size'].median():.3g} px, median mass {feats['mass'].median():.4g}" in stdout
    sub = re.search(r"sub-pixel x: ([\d ]+); y: ([\d ]+)", stdout)
    x_counts, y_counts = (np.array(g.split(), int) for g in sub.groups())
    assert x_counts.sum() == y_counts.sum() == len(feats)  # every feature of frames 0-4, once per axis
    assert (x_counts == overlay.subpixel_histogram(feats).x_counts).all()
    assert stdout.count("guess:") == 1
    try:
        from pipeline.slice.autoparams import guess_parameters
    except ModuleNotFoundError:
        assert "guess: no automatic guess in this version" in stdout
    else:  # the guess is printed even though --size and --invert were given
        g = guess_parameters(frames)
        assert f"guess: size {g.size_px:.3g} px, invert {'yes' if g.invert else 'no'}, method {g.method}" in stdout

    # outputs are refused without --force (one line, exit 2, nothing changed)
    before = (out / "overlay.png").stat().st_mtime_ns
    status, _, err = run_cli(["inspect", str(BULK_WATER), "--out", str(out), "--size", "11"], capsys)
    assert status == 2 and "exists" in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert (out / "overlay.png").stat().st_mtime_ns == before
    # with --force the refusal is lifted, and a frame out of range is the one-line error
    status, _, err = run_cli(["inspect", str(BULK_WATER), "--out", str(out), "--size", "11", "--frame", "9",
                              "--force"], capsys)
    assert status == 2 and "--frame 9" in err and "0 to 4" in err and "Traceback" not in err


@pytest.fixture(scope="module")
def movie(tmp_path_factory):
    from synthetic import render_movie

    doc = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
           "beads": {"diameter_mm": 3.0}, "drum": {"gap_mm": 7.0},
           "render": {"seed": 11, "n_frames": 12, "width_px": 200, "height_px": 120}}
    return render_movie(doc, tmp_path_factory.mktemp("inspect") / "movie")


def test_inspect_a_rendered_movie_draws_its_tracks(movie, tmp_path, capsys):
    frames_dir = Path(movie).parent / "frames"
    out = tmp_path / "look"
    status, stdout, err = run_cli(["inspect", str(frames_dir), "--out", str(out), "--size", "5", "--frame", "2",
                                   "--track-frames", "8", "-q"], capsys)
    assert status == 0, err
    frames = pipeline.open_frames(frames_dir)
    assert png_shape(out / "overlay.png") == (*frames.frame_shape, 3)
    here = pipeline.locate(frames[2], 5)
    tracks = pipeline.link(pipeline.batch(frames[2:10], 5), search_range=5.0, min_length=5)
    img = cv2.imread(str(out / "overlay.png"))[:, :, ::-1]
    check_drawn(img, here)
    on = np.all(img == np.array(overlay.TRACK_RGB, np.uint8), axis=2)
    # the line of every track starts within a pixel of its first point (lines are drawn over the circles)
    first = tracks.sort_values("frame").groupby("particle").first()
    r, c = np.rint(first["y"]).astype(int).to_numpy(), np.rint(first["x"]).astype(int).to_numpy()
    padded = np.pad(on, 1)
    hit = np.zeros(len(first), bool)
    for dr in (0, 1, 2):
        for dc in (0, 1, 2):
            hit |= padded[r + dr, c + dc]
    assert len(first) > 20 and hit.mean() > 0.98
    assert f"{tracks['particle'].nunique()} tracks" in stdout
    assert f"frame 2: {len(here)} features; frames 2-9:" in stdout


def test_run_without_a_flowing_layer_says_so_and_keeps_the_tracks(tmp_path, capsys):
    # bulk_water: particles diffusing in water, no flow; as a slice scene (1 um beads, 2.85 px/um)
    scene = tmp_path / "bulk.toml"
    scene.write_text(f'[scene]\nkind = "slice"\nframes = "{BULK_WATER.as_posix()}"\nfps = 24.0\n'
                     'pixel_size_mm = 0.000351\n[beads]\ndiameter_mm = 0.0039\n[binarise]\ninvert = true\n'
                     '[locate]\nsize_px = 11\n')
    out = tmp_path / "bulk.h5"
    status, stdout, err = run_cli(["run", str(scene), "--out", str(out), "-q"], capsys)
    assert status == 2 and stdout == "" and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and err.startswith("drumflow run: error: no flowing layer")
    m = re.search(r"\((\d+) tracks over (\d+) frames, median speed ([\d.e+-]+) mm/s = ([\d.e+-]+) px/frame", err)
    assert m, err
    with h5py.File(out) as f:
        assert f.attrs["fit_status"] == "not possible" and "no flowing layer" in f.attrs["fit_problem"]
        assert "slice" not in f and f.attrs["products"].split(",")[:2] == ["features", "tracks"]
        n_tracks = len(np.unique(f["tracks/track"][:]))
        assert int(m.group(1)) == n_tracks > 100 and int(m.group(2)) == 5
        assert len(f["features/frame"]) == len(pipeline.batch(pipeline.open_frames(BULK_WATER), 11, invert=True))
        # the printed median speed is that of the stored tracks (end-to-end, per frame), px
        t = {k: f["tracks"][k][:] for k in ("track", "frame", "x_px", "y_px")}
    order = np.lexsort((t["frame"], t["track"]))
    tr, fr, x, y = (t[k][order] for k in ("track", "frame", "x_px", "y_px"))
    first = np.r_[0, np.flatnonzero(np.diff(tr)) + 1]
    last = np.r_[first[1:] - 1, len(tr) - 1]
    speed = np.hypot(x[last] - x[first], y[last] - y[first]) / (fr[last] - fr[first])
    assert float(m.group(4)) == pytest.approx(np.median(speed), rel=0.3)
    assert png_shape(tmp_path / "bulk.overlay.png") == (424, 640, 3) and "bulk.overlay.png" in err
