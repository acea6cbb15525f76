"""``drumflow render``: a synthetic movie rendered from the model, with its ground truth."""
from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.errors import InputError


def register(sub, common) -> None:
    p = sub.add_parser("render", parents=[common], help="render a synthetic movie from the model",
                       description="Render SCENE.toml's [render] model into DIR: frames/, scene.toml (ready for "
                                   "drumflow run) and truth.h5 (the ground truth).")
    p.add_argument("config", metavar="SCENE.toml", help="scene config with a [render] table")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for frames/, scene.toml and truth.h5")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key with a TOML value, e.g. drum.omega_rpm=3 (repeatable)")
    p.set_defaults(func=main)


def render_doc(doc: dict, out: Path, force: bool = False, progress: bool = False) -> Path:
    """Validate a scene document as drumflow reads it, then render it into ``out``
    (:func:`synthetic.render_movie`: atomically, a temporary folder renamed when complete)."""
    from pipeline.config.scene import scene_from_doc
    from pipeline.config.schema import section
    from synthetic import DrumRender, RenderError, SliceRender, render_movie

    scene = scene_from_doc(doc)
    section(SliceRender if scene.scene.kind == "slice" else DrumRender, doc.get("render"), "render")
    try:
        return render_movie(doc, Path(out), force=force, progress=progress)
    except RenderError as exc:
        raise InputError(str(exc)) from None


def main(args: argparse.Namespace) -> int:
    from pipeline.cli.main import progress_enabled
    from pipeline.config.schema import apply_overrides, read_toml

    doc = apply_overrides(read_toml(args.config), args.set)
    path = render_doc(doc, Path(args.out), args.force, progress_enabled(args))
    print(f"rendered {path.parent} (run it with: drumflow run {path})")
    return 0
