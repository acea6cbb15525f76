"""``drumflow render``: a synthetic movie rendered from the model, with its ground truth."""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from pipeline.errors import InputError


def register(sub, common) -> None:
    p = sub.add_parser("render", parents=[common], help="render a synthetic movie from the model",
                       description="Render SCENE.toml's [render] model into DIR: frames/, scene.toml (ready for "
                                   "drumflow run) and truth.h5 (the ground truth).")
    p.add_argument("config", help="scene config with a [render] table")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.set_defaults(func=main)


def render_doc(doc: dict, out: Path, force: bool = False, progress: bool = False) -> Path:
    """Render a scene document into ``out`` (atomically: a temporary folder renamed when complete)."""
    from pipeline.config.scene import scene_from_doc

    scene = scene_from_doc(doc)
    out = Path(out)
    if out.exists() and not force:
        raise InputError(f"{out}: output exists (use --force to replace it)")
    tmp = out.with_name(f".{out.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        if scene.scene.kind == "slice":
            from synthetic.slice_movie import render
        else:
            from synthetic.drum_movie import render
        render(doc, tmp, **({"progress": progress} if scene.scene.kind == "slice" else {}))
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return out / "scene.toml"


def main(args: argparse.Namespace) -> int:
    from pipeline.cli.main import progress_enabled
    from pipeline.config.schema import apply_overrides, read_toml

    doc = apply_overrides(read_toml(args.config), args.set)
    path = render_doc(doc, Path(args.out), args.force, progress_enabled(args))
    print(f"rendered {path.parent} (run it with: drumflow run {path})")
    return 0
