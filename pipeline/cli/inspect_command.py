"""``drumflow inspect FRAMES --out DIR``: pictures to check the bead detection by eye.

Writes into DIR (see :mod:`pipeline.report.overlay` for the drawing):

* ``overlay.png``: frame N with a circle at every located centre (of the located size) and the
  tracks of frames N to N + k - 1 as lines;
* ``sizes.png``: histograms of the feature sizes and masses in those frames;
* ``subpixel.png``: histograms of x mod 1 and y mod 1 (peaks at 0 and 1 mean pixel locking);

and prints the parameters it would choose (:func:`pipeline.slice.autoparams.guess_parameters`), the
ones it used, and counts: features per frame, median size and mass, the share of blobs at the
area limits.
"""
from __future__ import annotations

import argparse
import logging
import math
from dataclasses import dataclass
from pathlib import Path

from pipeline.cli.locate_command import invert_choice, size_choice

OVERLAY_NAME, SIZES_NAME, SUBPIXEL_NAME = "overlay.png", "sizes.png", "subpixel.png"
DEFAULT_SIZE_PX = 5.0  # pipeline.locate's default, used when no guess is available
LIMIT_MARGIN = 0.1     # a blob within 10 % of an area limit counts as at the limit


def register(sub, common) -> None:
    p = sub.add_parser(
        "inspect", parents=[common], help="draw the detections and tracks on a frame, to check them by eye",
        description="Locate the beads of frame N and the next frames, and write into DIR: overlay.png (frame N "
                    "with a circle per detection, of its size, and the tracks of the next frames), sizes.png "
                    "(feature sizes and masses) and subpixel.png (x and y mod 1: pixel locking shows as peaks "
                    "at 0 and 1). Prints the parameters the automatic guess would choose and a few counts.")
    p.add_argument("frames", metavar="FRAMES", help="a directory of images, a multipage TIFF, a .cine, a .mraw/.cih "
                                                    "or a video file (.avi, .mp4, .mov, ...)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for overlay.png, sizes.png and subpixel.png")
    p.add_argument("--frame", type=int, default=0, metavar="N", help="the frame to draw (default 0)")
    p.add_argument("--track-frames", type=int, default=10, metavar="N",
                   help="frames N, N+1, ... linked into the tracks drawn (default 10)")
    p.add_argument("--size", type=size_choice, default="auto", metavar="PX",
                   help="typical particle (blob) diameter in px, or auto (default): the guess's")
    p.add_argument("--invert", nargs="?", const="true", default="auto", type=invert_choice, metavar="{auto,true,false}",
                   help="dark particles on a bright background (--invert alone: true; auto (default): the guess's)")
    p.add_argument("--method", choices=["auto", "binary", "grey", "gaussian", "disc", "dense", "trackpy"],
                   help="centroid estimator (default: the guess's with no --size, else auto)")
    p.add_argument("--search", type=float, default=None, metavar="PX",
                   help="largest displacement per frame when linking (px; default the size)")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.set_defaults(func=main)


@dataclass(frozen=True)
class Choice:
    """The detection parameters used, and where they came from."""

    size_px: float
    invert: bool
    method: str
    source: str  # "given", "guess" or "default"


def guess_of(frames):
    """The automatic guess (:func:`pipeline.slice.autoparams.guess_parameters`), or a one-line
    reason why there is none (a str)."""
    from pipeline.errors import USER_ERRORS
    from pipeline.slice.autoparams import guess_parameters

    try:
        return guess_parameters(frames)
    except USER_ERRORS as exc:
        return f"the guess failed: {exc}"


def choose(args: argparse.Namespace, guess) -> Choice:
    """Explicit --size, --invert and --method win; what is left "auto" comes from the guess (or, with
    no guess, the defaults of :func:`pipeline.locate`)."""
    given = args.size != "auto" and args.invert != "auto"
    if isinstance(guess, str):
        size, invert, method = DEFAULT_SIZE_PX, False, "auto"
    else:
        size, invert, method = float(guess.size_px), bool(guess.invert), guess.method
    size = size if args.size == "auto" else float(args.size)
    invert = invert if args.invert == "auto" else args.invert == "true"
    method = args.method or (method if args.size == "auto" else "auto")
    return Choice(size, invert, method, "given" if given else "default" if isinstance(guess, str) else "guess")


def describe_guess(guess) -> str:
    if isinstance(guess, str):
        return f"guess: {guess}"
    reasons = guess.reasons if isinstance(guess.reasons, str) else "; ".join(map(str, guess.reasons))
    return (f"guess: size {guess.size_px:.3g} px, invert {'yes' if guess.invert else 'no'}, method {guess.method}"
            + (f" ({reasons})" if reasons else ""))


def limit_shares(area_px, size_px: float) -> tuple[float, float, int, int]:
    """Shares of blobs within :data:`LIMIT_MARGIN` of the smallest and largest area kept for ``size_px``
    (:func:`pipeline.slice.slice_stage.frame_settings`), and those limits (px)."""
    import numpy as np

    from pipeline.slice.slice_stage import frame_settings

    _, ls = frame_settings(size_px)
    a = np.asarray(area_px, float)
    if a.size == 0:
        return math.nan, math.nan, ls.min_area_px, ls.max_area_px
    low = float(np.mean(a <= ls.min_area_px * (1 + LIMIT_MARGIN)))
    high = float(np.mean(a >= ls.max_area_px * (1 - LIMIT_MARGIN)))
    return low, high, ls.min_area_px, ls.max_area_px


def main(args: argparse.Namespace) -> int:
    import numpy as np

    import pipeline
    from pipeline.errors import InputError
    from pipeline.report import overlay
    from pipeline.store.writer import check_target

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: --out must be a folder, and this is a file")
    targets = [out / name for name in (OVERLAY_NAME, SIZES_NAME, SUBPIXEL_NAME)]
    for target in targets:  # refused before any work
        check_target(target, args.force)
    frames = pipeline.open_frames(args.frames)
    n = len(frames)
    if not 0 <= args.frame < n:
        raise InputError(f"--frame {args.frame}: {args.frames} has frames 0 to {n - 1}")
    if args.track_frames < 1:
        raise InputError(f"--track-frames {args.track_frames}: give at least 1")
    guess = guess_of(frames)
    c = choose(args, guess)
    if args.invert != "auto":
        from pipeline.slice.autoparams import polarity_warning

        warning = polarity_warning(frames[args.frame], c.invert, c.size_px)
        if warning:
            logging.getLogger("drumflow").warning(f"warning: {warning}")
    last = min(n, args.frame + args.track_frames)
    feats = pipeline.batch(frames[args.frame:last], diameter=c.size_px, invert=c.invert, method=c.method)
    here = feats[feats["frame"] == args.frame]
    k = last - args.frame
    tracks = feats.iloc[:0].assign(particle=np.int64(0))
    if k >= 2 and len(feats):
        tracks = pipeline.link(feats, search_range=args.search or c.size_px, min_length=min(5, k))
    img = overlay.draw_tracks(overlay.draw_detections(frames[args.frame], here), tracks)
    name = f"frames {args.frame}-{last - 1}" if k > 1 else f"frame {args.frame}"
    overlay.write_png(targets[0], img, args.force)
    overlay.write_figure(targets[1], overlay.size_mass_histogram(feats, title=f"{len(feats)} features, {name}"),
                         args.force)
    sub = overlay.subpixel_histogram(feats)
    overlay.write_figure(targets[2], overlay.subpixel_figure(sub), args.force)

    from pipeline.slice.locate import choose_method

    print(f"parameters: size {c.size_px:.3g} px, invert {'yes' if c.invert else 'no'}, "
          f"method {choose_method(c.method, c.size_px)} "
          f"({'from --size/--invert' if c.source == 'given' else 'from the guess' if c.source == 'guess' else 'defaults'})")
    print(describe_guess(guess))
    per_frame = feats.groupby("frame").size().reindex(range(args.frame, last), fill_value=0)
    low, high, a_lo, a_hi = limit_shares(feats["area_px"], c.size_px)
    print(f"frame {args.frame}: {len(here)} features; {name}: {per_frame.mean():.1f} per frame "
          f"({per_frame.min()}-{per_frame.max()}), {tracks['particle'].nunique()} tracks")
    if len(feats):
        print(f"median size {feats['size'].median():.3g} px, median mass {feats['mass'].median():.4g}; "
              f"at the area limits: {100 * low:.1f} % near the smallest ({a_lo} px), "
              f"{100 * high:.1f} % near the largest ({a_hi} px)")
        print(f"sub-pixel x: {' '.join(map(str, sub.x_counts))}; y: {' '.join(map(str, sub.y_counts))}")
    else:
        print(f"no features found in {name}: check --invert and --size")
    print("written " + ", ".join(str(t) for t in targets))
    return 0
