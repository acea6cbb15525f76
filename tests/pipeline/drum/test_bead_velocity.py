"""H at the zero of the layer's velocity profile: the line's zero, the linked beads' velocities,
and H against both renderers' truths."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.config.scene import load_scene
from pipeline.drum.bead_velocity import line_zero, pair_starts, pair_velocities, smooth_offsets
from pipeline.drum.drum_stage import analyse_drum


def rms(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a ** 2)))


def test_line_zero_of_a_layer_over_a_bed():
    """A linear layer profile u = 25 (h - 0.7) over a bed moving the other way (-30 mm/s), with
    noise: the zero of the layer's line, not of the jump."""
    rng = np.random.default_rng(1)
    h = rng.uniform(-4.0, 10.0, 40_000)
    u = np.where(h > 0.7, 25.0 * (h - 0.7), -30.0) + rng.normal(0, 5.0, h.size)
    assert line_zero(h, u) == pytest.approx(0.7, abs=0.05)
    assert np.isnan(line_zero(h, -u))            # a profile that does not grow upward has no zero
    assert np.isnan(line_zero(h[:30], u[:30]))   # too few beads per bin


def test_block_offsets_become_one_smooth_curve_held_beyond_the_blocks():
    def curve(X):
        return 0.3 + 0.01 * X + 2e-5 * X ** 2

    Xb = np.arange(-100.0, 101.0, 25.0)
    dH = curve(Xb)
    X = np.linspace(-150, 150, 301)
    # the curve through the blocks, run on for two blocks' spacing (50 mm) beyond the outer ones
    assert np.allclose(smooth_offsets(Xb, dH, X), curve(X))
    assert smooth_offsets(Xb, dH, np.array([-300.0, 300.0])) == pytest.approx(curve(np.array([-150.0, 150.0])))
    # a failed block far off the others' curve is left out
    bad = dH.copy()
    bad[4] += 2.0
    assert np.allclose(smooth_offsets(Xb, bad, X), curve(X))
    assert smooth_offsets(Xb[:1], dH[:1], X) == pytest.approx(np.full(X.size, dH[0]))  # one block: its offset


def test_pair_starts_spread_over_the_frames():
    assert pair_starts(512, 128).tolist() == sorted(set(pair_starts(512, 128).tolist()))
    assert len(pair_starts(512, 128)) == 128 and pair_starts(512, 128)[-1] == 510
    assert len(pair_starts(10, 128)) == 9 and len(pair_starts(10, 0)) == 0


def test_bed_beads_turn_with_the_drum(right3, view_of):
    """Deep in the bed the linked beads' mean lab velocity is the drum's rigid turn, (-Omega Z, Omega X)."""
    frames, geom, truth = view_of(right3)
    vel = pair_velocities(frames[10], frames[11], geom, 3.0 / 0.468)
    X, Z, vX, vZ = vel.T
    H = np.interp(X, *zip(*sorted(zip(truth["X_mm"][np.isfinite(truth["H_mm"])],
                                       truth["H_mm"][np.isfinite(truth["H_mm"])]))))
    bed = Z < H - 10.0
    assert bed.sum() > 200
    w = geom.omega_rad_s
    speed = np.mean(np.abs(w) * np.hypot(X[bed], Z[bed]))  # ~46 mm/s: 0.4 px per frame
    # each bead's velocity carries its two centres' noise (~5 mm/s); their mean is the turn's
    assert abs(np.mean(vX[bed] + w * Z[bed])) < 0.03 * speed
    assert abs(np.mean(vZ[bed] - w * X[bed])) < 0.03 * speed


def truth_error(out, extra=()) -> tuple[float, float]:
    """RMS of H and S against the renderer's truth over the central 80 % of the layer seen (mm)."""
    import h5py

    res = analyse_drum(load_scene(out / "scene.toml", list(extra)))
    with h5py.File(out / "truth.h5", "r") as f:
        Xt, Ht, St = (f["truth"][k][()] for k in ("X_mm", "H_mm", "S_mm"))
    ok = np.isfinite(Ht)
    Xt, Ht, St = Xt[ok], Ht[ok], St[ok]
    order = np.argsort(Xt)
    Xt, Ht, St = Xt[order], Ht[order], St[order]
    p = res.profiles
    seen = Xt[(Xt >= np.nanmin(p.X_mm[np.isfinite(p.H_mm)])) & (Xt <= np.nanmax(p.X_mm[np.isfinite(p.H_mm)]))]
    a, b = seen.min(), seen.max()
    m = (p.X_mm > a + 0.1 * (b - a)) & (p.X_mm < b - 0.1 * (b - a))
    return rms(p.H_mm[m] - np.interp(p.X_mm[m], Xt, Ht)), rms(p.S_mm[m] - np.interp(p.X_mm[m], Xt, St))


@pytest.mark.slow  # two 256-frame half-drum movies, one of each renderer, through the drum stage
def test_H_and_S_within_half_a_mm_on_both_renderers(tmp_path):
    from synthetic.drum_movie import render
    from synthetic.independent import render_independent_drum

    ours = tmp_path / "ours"
    render({"scene": {"kind": "drum", "fps": 250.0, "pixel_size_mm": 0.468}, "beads": {"diameter_mm": 3.0},
            "drum": {"diameter_mm": 450.0, "omega_rpm": 6.0},
            "render": {"n_frames": 256, "seed": 7, "interface": "curved", "half": "right"}}, ours)
    theirs = tmp_path / "independent"
    render_independent_drum(theirs, n_frames=256, seed=7, omega_rpm=6.0, half="right", p_per_s=12.0)
    for out in (ours, theirs):
        eH, eS = truth_error(out)
        assert eH < 0.5 and eS < 0.5, (out.name, eH, eS)
    # the flagged region's lower edge alone (the velocity pass off) misses by more on the curved movie
    eH_flags, _ = truth_error(ours, ["interfaces.velocity_pairs=0"])
    assert eH_flags > 0.8
