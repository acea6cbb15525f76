"""Linking: predicted positions, the ambiguity rule, and the ten-frame windows."""
import numpy as np

from pipeline.slice.link import LinkSettings, link_window, summarise


def shear_points(n_frames=10, seed=0, speed=5.0, spacing=13.0, row_gap=7.0, jitter=0.05):
    """Rows of beads 7 px apart vertically, each row moving at its own speed (up to 5 px/frame)."""
    rng = np.random.default_rng(seed)
    rows = 12
    x0 = np.concatenate([np.arange(0, 400, spacing) + rng.uniform(0, spacing) for _ in range(rows)])
    y = np.concatenate([np.full(len(np.arange(0, 400, spacing)), 20 + r * row_gap) for r in range(rows)])
    v = speed * (1 - (y - 20) / (rows * row_gap))
    frames = [np.stack([x0 + v * k + rng.normal(0, jitter, x0.size), y + rng.normal(0, jitter, x0.size)], 1)
              for k in range(n_frames)]
    return frames, v


def test_fast_dense_shear_links_every_bead_correctly():
    frames, v = shear_points()
    # shuffle each frame's order so that identity cannot come from the index
    rng = np.random.default_rng(1)
    perms = [rng.permutation(len(f)) for f in frames]
    shuffled = [f[p] for f, p in zip(frames, perms)]
    wt = link_window(shuffled, LinkSettings(window=10, min_length=5, search_px=6.6, tolerance_px=2.2))
    ids = np.array([[perms[k][m] if m >= 0 else -1 for k, m in enumerate(row)] for row in wt.members])
    # every track follows one bead
    assert all(len(set(r[r >= 0])) == 1 for r in ids)
    assert len(wt.members) >= 0.97 * len(frames[0])
    # least-squares velocities equal the true ones
    bead = ids[:, 0]
    assert np.allclose(wt.summary["vx_px"], v[bead], atol=0.05)
    assert np.allclose(wt.summary["vy_px"], 0, atol=0.05)


def test_ambiguous_next_position_ends_the_track():
    a = np.array([[10.0, 10.0]])
    frames = [a + [k * 3.0, 0] for k in range(6)]
    # in frame 4 a second bead appears right next to the predicted position
    frames[4] = np.vstack([frames[4], frames[4] + [0.8, 0.0]])
    wt = link_window(frames, LinkSettings(window=6, min_length=3, search_px=6.6, tolerance_px=2.2))
    assert len(wt.members) == 1
    assert list(wt.members[0]) == [0, 0, 0, 0, -1, -1]  # lost at the ambiguity, kept (4 >= 3 frames)


def test_short_tracks_are_dropped_and_windows_do_not_fail_on_empty_frames():
    frames = [np.array([[5.0, 5.0]]), np.array([[6.0, 5.0]]), np.zeros((0, 2)), np.array([[8.0, 5.0]])]
    wt = link_window(frames, LinkSettings(window=4, min_length=3))
    assert len(wt.members) == 0
    assert link_window([np.zeros((0, 2))] * 10, LinkSettings()).members.shape == (0, 10)


def test_summary_is_the_least_squares_slope():
    pts = [np.array([[1.0 + 2.0 * k + (0.1 if k == 3 else 0.0), 4.0 - 0.5 * k]]) for k in range(5)]
    members = np.zeros((1, 5), np.int64)
    s = summarise(members, pts, first_frame=20)
    t = np.arange(5.0)
    x = np.array([p[0, 0] for p in pts])
    assert np.isclose(s["vx_px"][0], np.polyfit(t, x, 1)[0])
    assert np.isclose(s["vy_px"][0], -0.5) and s["t_frame"][0] == 22.0 and s["length"][0] == 5


# ---------------------------------------------------------------- the numba kernel against the k-d tree reference

def random_window(rng, n=300, w=10, size=(480.0, 234.0), speed=4.0, churn=0.05):
    """Beads drifting at up to ``speed`` px/frame with jitter; a fraction ``churn`` hops out or in each frame."""
    x = rng.uniform(0, size[0], n)
    y = rng.uniform(0, size[1], n)
    v = speed * y / size[1]
    frames = []
    for k in range(w):
        keep = rng.random(n) > churn
        pts = np.c_[x + v * k + rng.normal(0, 0.05, n), y + rng.normal(0, 0.05, n)][keep]
        frames.append(pts[rng.permutation(len(pts))])
    return frames


def test_numba_kernel_equals_the_kdtree_reference():
    from pipeline.slice.link import link_window_kdtree

    rng = np.random.default_rng(7)
    cases = [random_window(rng, n=n) for n in (50, 300, 900)] + [shear_points(seed=3)[0]]
    for frames in cases:
        for s in (LinkSettings(), LinkSettings(search_px=4.0, tolerance_px=1.0, min_length=3)):
            a, b = link_window(frames, s, 40), link_window_kdtree(frames, s, 40)
            np.testing.assert_array_equal(a.members, b.members)
            for key in a.summary:
                np.testing.assert_allclose(a.summary[key], b.summary[key], rtol=1e-12, atol=1e-12)


def test_two_candidates_that_both_extrapolate_start_no_track():
    # bead a has two partners within the search radius, each continuing in a straight line
    frames = [np.array([[10.0, 10.0]]), np.array([[13.0, 10.0], [10.0, 13.0]]), np.array([[16.0, 10.0], [10.0, 16.0]]),
              np.array([[19.0, 10.0], [10.0, 19.0]])]
    wt = link_window(frames, LinkSettings(window=4, min_length=3))
    assert (wt.members[:, 0] == -1).all() and len(wt.members) == 2  # a is lost; each partner starts its own track
    # with one of the two continuations gone, the start is unambiguous
    frames[2] = frames[2][:1]
    wt = link_window(frames, LinkSettings(window=4, min_length=3))
    assert wt.members.tolist() == [[0, 0, 0, 0]]


def test_a_bead_claimed_by_two_tracks_ends_both():
    a = [np.array([[10.0, 10.0], [10.0, 14.0]]) + [3.0 * k, 0.0] for k in range(3)]
    merged = np.array([[19.0, 12.0]])  # both predictions (19, 10) and (19, 14) are within 2.2 px of it
    frames = a + [merged, merged + [3.0, 0.0]]
    wt = link_window(frames, LinkSettings(window=5, min_length=3))
    assert sorted(wt.members.tolist()) == [[0, 0, 0, -1, -1], [1, 1, 1, -1, -1]]


def test_never_fails_on_degenerate_windows():
    s = LinkSettings()
    nan = np.array([[np.nan, 5.0], [6.0, 5.0]])
    cases = [
        [nan + [k, 0.0] for k in range(10)],                   # a point without position: never linked
        [np.zeros((5, 2))] * 10,                               # five beads on the same spot: all ambiguous
        [np.array([[0.0, 0.0], [1e7, 1e7]]) + k for k in range(10)],  # a huge extent: the grid stays small
        [np.array([[1.0, 1.0]])],                              # one frame
        [np.array([[1.0, 1.0]]) + k for k in range(3)],        # shorter than min_length
    ]
    for frames in cases:
        wt = link_window(frames, s)
        assert wt.members.shape[1] == len(frames)
        assert all(np.isfinite(v).all() for v in wt.summary.values())
    wt = link_window(cases[0], s)
    assert wt.members.tolist() == [[1] * 10]                   # the finite bead is tracked
    assert len(link_window(cases[1], s).members) == 0
    assert len(link_window(cases[2], s).members) == 2
    for search, tol in ((0.0, 0.0), (np.inf, np.inf)):
        link_window(cases[2], LinkSettings(search_px=search, tolerance_px=tol))


# ------------------------------------------------------------------------ fast motion, predicted starts


def fast_shear(n_frames=10, seed=0, spacing=10.0, lo=0.6, hi=1.5, size=(400.0, 200.0)):
    """Beads on a jittered lattice of ``spacing`` px, sheared along x at lo..hi spacings per frame
    (linearly in y), entering and leaving the view; returns the frames (shuffled) and each row's
    bead identity (the truth of every link)."""
    rng = np.random.default_rng(seed)
    w, h = size
    gx, gy = np.meshgrid(np.arange(-2 * hi * spacing * n_frames, w, spacing), np.arange(5, h - 5, spacing * 0.87))
    gx = gx + (np.arange(gx.shape[0])[:, None] % 2) * spacing / 2
    x0 = gx.ravel() + rng.uniform(-1.5, 1.5, gx.size)
    y = gy.ravel() + rng.uniform(-1.5, 1.5, gy.size)
    v = spacing * (lo + (hi - lo) * (y - y.min()) / (y.max() - y.min()))
    frames, ids = [], []
    for k in range(n_frames):
        x = x0 + v * k + rng.normal(0, 0.1, x0.size)
        on = np.flatnonzero((x >= 0) & (x < w))
        on = on[rng.permutation(on.size)]
        frames.append(np.stack([x[on], y[on] + rng.normal(0, 0.1, on.size)], 1))
        ids.append(on)
    return frames, ids, v


def link_scores(frames, ids, members):
    """(recall of the true frame-to-frame links, fraction of the links made that are wrong)."""
    true_links = sum(len(np.intersect1d(a, b)) for a, b in zip(ids[:-1], ids[1:]))
    made = right = 0
    for row in members:
        for k in range(len(row) - 1):
            if row[k] >= 0 and row[k + 1] >= 0:
                made += 1
                right += ids[k][row[k]] == ids[k + 1][row[k + 1]]
    return right / true_links, (made - right) / max(made, 1)


def test_field_prediction_links_beads_moving_more_than_half_a_spacing():
    # truth: the renderer's bead identities; displacements 0.6-1.5 spacings per frame
    from pipeline.slice.link import Linker, displacement_field

    frames, ids, v = fast_shear()
    field = displacement_field(frames, tile_px=48)
    # the field (independent of linking) matches the true shear where it was measured
    pred = field.at(frames[0][:, 0], frames[0][:, 1])
    true = v[ids[0]]
    inner = (frames[0][:, 0] > 30) & (frames[0][:, 0] < 370)
    assert np.median(np.abs(pred[inner, 0] - true[inner])) < 1.0 and np.median(np.abs(pred[inner, 1])) < 0.5
    base = dict(window=10, min_length=5, tolerance_px=2.0, field_tile_px=48)
    # without prediction a start must search the whole displacement (16 px): it sees many beads
    without = Linker(LinkSettings(search_px=16.0, predict="previous", **base))
    wt0 = without(frames)
    r0, e0 = link_scores(frames, ids, wt0.members)
    with_field = Linker(LinkSettings(search_px=4.0, predict="field", **base))
    wt1 = with_field(frames)
    r1, e1 = link_scores(frames, ids, wt1.members)
    assert r1 > 0.8 and e1 < 0.01
    assert r1 > r0 + 0.3 and e1 <= e0
    assert 0 <= with_field.ambiguous_fraction < without.ambiguous_fraction
    # auto finds that the field is needed here
    auto = Linker(LinkSettings(search_px=4.0, predict="auto", **base))
    r2, _ = link_scores(frames, ids, auto(frames).members)
    assert auto.mode == "field" and r2 == r1


def test_auto_keeps_the_paper_linker_for_slow_flow():
    # truth: shear_points' beads move at most 5 px/frame with search_px = 6.6: auto must not switch
    from pipeline.slice.link import Linker

    frames, _ = shear_points()
    s = LinkSettings(window=10, min_length=5, search_px=6.6, tolerance_px=2.2, predict="auto")
    lk = Linker(s)
    wt = lk(frames)
    ref = link_window(frames, s)
    assert lk.mode == "previous"
    np.testing.assert_array_equal(wt.members, ref.members)
    assert wt.n_decisions > 0 and lk.ambiguous_fraction == ref.ambiguous_fraction


def test_predicted_starts_equal_the_kdtree_reference():
    # truth: the k-d tree reference with the same predicted first steps (an independent search)
    from pipeline.slice.link import displacement_field, link_window_kdtree

    frames, _, _ = fast_shear(seed=5)
    field = displacement_field(frames, tile_px=48)
    allp = np.concatenate(frames)
    step = field.at(allp[:, 0], allp[:, 1])
    s = LinkSettings(window=10, min_length=5, search_px=4.0, tolerance_px=2.0)
    a, b = link_window(frames, s, 0, step), link_window_kdtree(frames, s, 0, step)
    assert len(a.members) > 0.5 * len(frames[0])
    np.testing.assert_array_equal(a.members, b.members)


def test_field_linker_never_fails_on_degenerate_windows():
    # truth: nothing to link in empty, single-bead, non-finite or absurdly spread windows
    from pipeline.slice.link import Linker

    lk = Linker(LinkSettings(window=5, min_length=3, predict="field"))
    cases = [[np.zeros((0, 2))] * 5, [np.array([[1.0, 1.0]])] * 5,
             [np.array([[np.nan, 1.0], [np.inf, 2.0]])] * 5, [np.array([[0.0, 0.0], [1e12, 1e12]])] * 5]
    for frames in cases:
        wt = lk(frames)
        assert wt.members.shape[1] == 5
    assert len(lk([np.array([[1.0, 1.0]]) + [k, 0] for k in range(5)]).members) <= 1
