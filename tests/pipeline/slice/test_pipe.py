"""Real fast motion: the Part2Track pipe frames (tests/data/pipe, README there), tracers moving
2-3 spacings per frame.  Truth: a PIV of the same raw frames (FFT cross-correlation on
interrogation windows, summed over the frame pairs), which involves neither bead detection nor
linking."""
from pathlib import Path

import numpy as np
import pytest

import pipeline

DATA = Path(__file__).resolve().parents[2] / "data" / "pipe"
TILE = 64


def piv(frames, mask: np.ndarray, tile: int = TILE) -> np.ndarray:
    """(m, 4) rows x, y (tile centre, px), dx, dy (px/frame): per interrogation window lying inside
    the mask, the peak of the summed cross-correlations of consecutive raw frames (parabolic
    sub-pixel fit)."""
    ims = [np.asarray(f, np.float64) for f in frames]
    out = []
    sub = lambda l, m, r: 0.5 * (l - r) / (l - 2 * m + r)
    for r in range(0, ims[0].shape[0] - tile + 1, tile // 2):
        for c in range(0, ims[0].shape[1] - tile + 1, tile // 2):
            if mask[r:r + tile, c:c + tile].mean() < 0.95:
                continue
            corr = 0
            for a, b in zip(ims[:-1], ims[1:]):
                wa, wb = a[r:r + tile, c:c + tile], b[r:r + tile, c:c + tile]
                corr = corr + np.fft.irfft2(np.conj(np.fft.rfft2(wa - wa.mean())) * np.fft.rfft2(wb - wb.mean()),
                                            s=(tile, tile))
            corr = np.fft.fftshift(corr)
            i, j = np.unravel_index(corr.argmax(), corr.shape)
            out.append((c + (tile - 1) / 2, r + (tile - 1) / 2, j - tile // 2 + sub(*corr[i, j - 1:j + 2]),
                        i - tile // 2 + sub(*corr[i - 1:i + 2, j])))
    return np.array(out)


@pytest.fixture(scope="module")
def pipe():
    raw = pipeline.open_frames(DATA / "frames")
    ready = pipeline.prepare(raw, roi=DATA / "roi.png")
    features = pipeline.batch(ready, 3)
    return raw, ready, features


def track_velocities(tracks):
    """Per particle: mean x, y and least-squares vx, vy (px/frame)."""
    out = []
    for _, d in tracks.groupby("particle"):
        t = d["frame"].to_numpy(float)
        out.append((d["x"].mean(), d["y"].mean(), np.polyfit(t, d["x"], 1)[0], np.polyfit(t, d["y"], 1)[0]))
    return np.array(out)


def test_pipe_frames_are_16_bit_and_the_roi_drops_features_outside(pipe):
    raw, ready, features = pipe
    assert raw.dtype == np.uint16 and raw.frame_shape == (544, 640) and int(raw[0].max()) > 255
    assert ready.roi.shape == (544, 640) and 0.3 < ready.roi.mean() < 0.9
    from pipeline.slice.prepare import inside

    assert inside(ready.roi, features["x"], features["y"]).all()
    assert features.groupby("frame").size().min() > 3000


def test_pipe_velocity_profile_matches_piv(pipe):
    raw, ready, features = pipe
    truth = piv([raw[k] for k in range(len(raw))], ready.roi)
    tracks = pipeline.link(features, 3.0, window=5, min_length=4, tolerance=1.5, predict="field")
    assert tracks.attrs["predict"] == "field" and tracks.attrs["ambiguous_fraction"] < 0.2
    v = track_velocities(tracks)
    agree = []
    for x, y, dx, dy in truth:
        near = (np.abs(v[:, 0] - x) < TILE / 4) & (np.abs(v[:, 1] - y) < TILE / 4)
        if near.sum() >= 5:
            agree.append((y, dx, np.median(v[near, 2]), dy, np.median(v[near, 3])))
    a = np.array(agree)
    assert len(a) > 0.8 * len(truth)
    # tracks and PIV agree window by window (px/frame)
    assert np.median(np.abs(a[:, 1] - a[:, 2])) < 0.3 and np.median(np.abs(a[:, 3] - a[:, 4])) < 0.3
    assert np.percentile(np.abs(a[:, 1] - a[:, 2]), 90) < 1.0
    # the profile across the pipe: ~10-11 px/frame in the bulk, slower towards the wall (top)
    rows = np.unique(a[:, 0])
    prof = np.array([np.median(a[a[:, 0] == r, 2]) for r in rows])
    assert 9.5 < prof.max() < 12 and prof[0] < 3.0  # measured: 10.3 in the bulk, 2.1 at the top row of windows
    # without prediction, a start search wide enough for 11 px/frame finds 5-10 neighbours: most refused
    plain = pipeline.link(features, 12.0, window=5, min_length=4, tolerance=1.5, predict="previous")
    assert plain["particle"].nunique() < 0.7 * tracks["particle"].nunique()
    assert plain.attrs["ambiguous_fraction"] > 2 * tracks.attrs["ambiguous_fraction"]
