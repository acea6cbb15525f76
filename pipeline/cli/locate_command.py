"""``drumflow locate``: binarise and locate the beads of every frame (this stage alone)."""
from __future__ import annotations

import argparse
import time

import numpy as np


def register(sub, common) -> None:
    p = sub.add_parser("locate", parents=[common], help="locate bead centres in a movie (any frame source)",
                       description="Binarise each frame and locate the bead centres (sub-pixel); write /features "
                                   "(frame, x_px, y_px, mass, area_px) to OUT.h5.")
    p.add_argument("frames", metavar="FRAMES", help="a directory of images, a multipage TIFF, a .cine, a .mraw/.cih or a video file (.avi, .mp4, .mov, ...)")
    p.add_argument("--out", required=True, metavar="OUT.h5", help="output file")
    p.add_argument("--invert", action="store_true", help="dark particles on a bright background")
    p.add_argument("--size", type=float, default=None, metavar="PX", help="typical particle (blob) diameter in px (default 5)")
    p.add_argument("--method", choices=["auto", "binary", "grey", "gaussian", "disc", "trackpy"],
                   help="centroid estimator (default auto: gaussian below 8 px, disc from 8 px)")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from pipeline.cli.main import progress_enabled
    from pipeline.frames import open_frames
    from pipeline.store.writer import ColumnWriter, atomic_h5, check_target, write_root_attrs
    from pipeline.config.schema import config_hash, dump_toml
    from pipeline.slice.slice_stage import frame_settings, locate_image
    from pipeline.errors import InputError

    # the defaults of pipeline.locate: the same beads from the command and the Python API
    binarise_settings, locate_settings = frame_settings(args.size or 5.0, invert=bool(args.invert),
                                                        method=args.method or "auto")
    doc = {"binarise": {k: v for k, v in vars(binarise_settings).items() if v is not None},
           "locate": dict(vars(locate_settings))}
    out = check_target(args.out, args.force)
    source = open_frames(args.frames)
    frames = source
    if progress_enabled(args):
        from tqdm import tqdm

        frames = tqdm(source, total=len(source), desc="locate", unit="frame", leave=False)
    t0 = time.perf_counter()
    n = 0
    with atomic_h5(out, args.force) as f:
        g = f.create_group("features")
        cols = ColumnWriter(g, {"frame": ("i4", "1"), "x_px": ("f8", "px"), "y_px": ("f8", "px"),
                                "mass": ("f4", "grey level"), "area_px": ("i4", "px")})
        for k, frame in enumerate(frames):
            feats = locate_image(frame, binarise_settings, locate_settings)
            if len(feats) == 0:
                raise InputError(f"{source.name(k)}: no particles found (check --invert and --size)")
            cols.append(frame=np.full(len(feats), k, np.int32), x_px=feats.x_px, y_px=feats.y_px, mass=feats.mass,
                        area_px=feats.area_px)
            n += len(feats)
        cols.flush()
        g.attrs["method"] = locate_settings.method
        g.attrs["size_px"] = locate_settings.size_px
        g.attrs["invert"] = bool(args.invert)
        write_root_attrs(f, config_text=dump_toml(doc), config_hash=config_hash(doc), source=str(args.frames),
                         products=["features"])
    dt = time.perf_counter() - t0
    print(f"{n} features in {len(source)} frames ({n / len(source):.1f} per frame, {len(source) / dt:.0f} frames/s)\n"
          f"written {out}")
    return 0
