"""``drumflow locate``: binarise and locate the beads of every frame (this stage alone)."""
from __future__ import annotations

import argparse
import logging
import time

import numpy as np

log = logging.getLogger("drumflow")

METHODS = ["auto", "binary", "grey", "gaussian", "disc", "dense", "trackpy"]


def invert_choice(text: str) -> str:
    """``--invert`` values: auto, true or false (yes/no, on/off, 1/0 accepted)."""
    t = text.strip().lower()
    if t == "auto":
        return "auto"
    if t in ("true", "yes", "on", "1"):
        return "true"
    if t in ("false", "no", "off", "0"):
        return "false"
    raise argparse.ArgumentTypeError(f"--invert takes auto, true or false, not {text!r} (to give FRAMES "
                                     f"after a bare --invert, write --invert true)")


def size_choice(text: str) -> str | float:
    """``--size`` values: a positive number of px, or auto."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size takes a number of px or auto, not {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"--size must be positive, got {text!r}")
    return v


def register(sub, common) -> None:
    p = sub.add_parser("locate", parents=[common], help="locate bead centres in a movie (any frame source)",
                       description="Binarise each frame and locate the bead centres (sub-pixel); write /features "
                                   "(frame, x_px, y_px, mass, area_px; with the dense method also diameter_px, "
                                   "resolved and class) to OUT.h5.")
    p.add_argument("frames", metavar="FRAMES", help="a directory of images, a multipage TIFF, a .cine, a .mraw/.cih or a video file (.avi, .mp4, .mov, ...)")
    p.add_argument("--out", required=True, metavar="OUT.h5", help="output file")
    p.add_argument("--invert", nargs="?", const="true", default="false", type=invert_choice, metavar="{auto,true,false}",
                   help="dark particles on a bright background (--invert alone: true; auto: decided from the "
                        "first frames)")
    p.add_argument("--size", type=size_choice, default=None, metavar="PX",
                   help="typical particle (blob) diameter in px, or auto: from the first frames (default 5)")
    p.add_argument("--method", choices=METHODS,
                   help="centroid estimator (default auto: gaussian below 8 px, disc from 8 px, dense (touching "
                        "discs) from 15 px; with --size auto, the guessed one)")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.set_defaults(func=main)


def resolve_choices(args: argparse.Namespace, source) -> tuple[float, bool, str, str]:
    """(size_px, invert, method, how): the command's choices with "auto" decided from the first frames.

    An explicit ``--invert`` choice the frames clearly contradict is warned about (one line).
    """
    from pipeline.slice.autoparams import MAX_FRAMES, guess_parameters, polarity_warning

    size, invert, method = args.size, args.invert, args.method or "auto"
    if size == "auto" or invert == "auto":
        first = [source.get_frame(i) for i in range(min(len(source), MAX_FRAMES))]
        g = guess_parameters(first)
        size = g.size_px if size == "auto" else size
        invert_b = g.invert if invert == "auto" else invert == "true"
        method = g.method if method == "auto" and args.size == "auto" else method
        log.info(f"locate: chose size {size:g} px, invert {'on' if invert_b else 'off'}, method {method} "
                 f"({g.reasons})")
        return float(size), invert_b, method, "guessed"
    size = float(size or 5.0)
    invert_b = invert == "true"
    warning = polarity_warning(source.get_frame(0), invert_b, size) if len(source) else None
    if warning:
        log.warning(f"warning: {args.frames}: {warning}")
    return size, invert_b, method, "given"


def main(args: argparse.Namespace) -> int:
    from pipeline.cli.main import progress_enabled
    from pipeline.frames import open_frames
    from pipeline.store.writer import ColumnWriter, atomic_h5, check_target, write_root_attrs
    from pipeline.config.schema import config_hash, dump_toml
    from pipeline.slice.slice_stage import frame_settings, locate_image
    from pipeline.errors import InputError

    out = check_target(args.out, args.force)
    source = open_frames(args.frames)
    size_px, invert, method, how = resolve_choices(args, source)
    # the defaults of pipeline.locate: the same beads from the command and the Python API
    binarise_settings, locate_settings = frame_settings(size_px, invert=invert, method=method)
    doc = {"binarise": {k: v for k, v in vars(binarise_settings).items() if v is not None},
           "locate": dict(vars(locate_settings))}
    dense = locate_settings.method == "dense"
    frames = source
    if progress_enabled(args):
        from tqdm import tqdm

        frames = tqdm(source, total=len(source), desc="locate", unit="frame", leave=False)
    t0 = time.perf_counter()
    n = 0
    columns = {"frame": ("i4", "1"), "x_px": ("f8", "px"), "y_px": ("f8", "px"), "mass": ("f4", "grey level"),
               "area_px": ("i4", "px")}
    if dense:
        columns.update(diameter_px=("f8", "px"), resolved=("i1", "0 isolated, 1 split"))
    diameters = []
    with atomic_h5(out, args.force) as f:
        g = f.create_group("features")
        cols = ColumnWriter(g, columns)
        for k, frame in enumerate(frames):
            feats = locate_image(frame, binarise_settings, locate_settings)
            if len(feats) == 0:
                raise InputError(f"{source.name(k)}: no particles found (check --invert and --size, or try "
                                 f"--size auto --invert auto)")
            extra = {}
            if dense:
                extra = {"diameter_px": feats.diameter_px, "resolved": feats.resolved}
                diameters.append(feats.diameter_px)
            cols.append(frame=np.full(len(feats), k, np.int32), x_px=feats.x_px, y_px=feats.y_px, mass=feats.mass,
                        area_px=feats.area_px, **extra)
            n += len(feats)
        cols.flush()
        if dense:
            from pipeline.slice.separate import classify_sizes

            klass, class_d = classify_sizes(np.concatenate(diameters))
            ds = g.create_dataset("class", data=klass.astype(np.int8))
            ds.attrs["units"] = "1"
            g.attrs["class_diameters_px"] = np.asarray(class_d, np.float64)
        g.attrs["method"] = locate_settings.method
        g.attrs["size_px"] = locate_settings.size_px
        g.attrs["invert"] = bool(invert)
        g.attrs["size_px_chosen"] = float(size_px)
        g.attrs["invert_chosen"] = bool(invert)
        g.attrs["method_chosen"] = locate_settings.method
        g.attrs["parameters_from"] = how
        write_root_attrs(f, config_text=dump_toml(doc), config_hash=config_hash(doc), source=str(args.frames),
                         products=["features"])
    dt = time.perf_counter() - t0
    summary = ""
    if dense:
        summary = f"; bead classes of diameter {', '.join(f'{d:.1f}' for d in class_d)} px"
    print(f"{n} features in {len(source)} frames ({n / len(source):.1f} per frame, {len(source) / dt:.0f} frames/s)"
          f"{summary}\nwritten {out}")
    return 0
