"""The stage planner: which stages a scene needs, and which an existing output already holds.

A slice scene runs ``track`` (frames -> binarise -> locate -> link), ``profile`` (orient, free
surface, layer profiles) and ``fit``; it never extracts interfaces.  A drum scene runs the interface
stages and never tracks beads.  Each stage's settings hash chains the hashes of the stages it reads,
so a change upstream invalidates everything after it; ``drumflow run --update`` reuses the stages
whose hash matches the one recorded in the existing output (``/stages/<name>`` attr
``settings_hash``), so changing a fit setting does not re-locate beads.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import h5py

from pipeline.config.schema import config_hash
from pipeline.config.scene import Scene

SLICE_STAGES = ("track", "profile", "fit")
DRUM_STAGES = ("interfaces", "curvilinear", "closures")
FRAME_STAGES = (SLICE_STAGES[0], DRUM_STAGES[0])  # the stages that read the frames (and need the kernels)


@dataclass(frozen=True)
class Step:
    stage: str
    action: str      # "run", "reuse" or "skip"
    reason: str
    settings_hash: str = ""


def frames_identity(path: Path) -> dict:
    """What identifies the frames cheaply: file names, sizes and modification times."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file())
        return {"dir": str(path.resolve()), "files": [(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in files]}
    if path.exists():
        # a camera file and its header siblings (a Photron .mraw comes with a .cih or .cihx)
        parts = [path] + [path.with_suffix(s) for s in (".cih", ".cihx", ".mraw") if path.with_suffix(s) != path]
        return {"files": [(str(p.resolve()), p.stat().st_size, p.stat().st_mtime_ns) for p in parts if p.exists()]}
    return {"missing": str(path)}


def slice_hashes(scene: Scene) -> dict[str, str]:
    """Chained settings hashes of the slice stages."""
    from pipeline.slice.slice_stage import slice_settings

    s = slice_settings(scene)
    track = config_hash({"frames": frames_identity(scene.frames_path), "binarise": asdict(s.binarise),
                         "locate": asdict(s.locate), "link": asdict(s.link), "stride": s.stride,
                         "frame_fraction": s.frame_fraction})
    profile = config_hash({"track": track, "px": s.pixel_size_mm, "fps": s.fps, "d": s.diameter_mm, "gap": s.gap_mm,
                           "layer": s.layer_mm, "porthole": s.porthole})
    fit = config_hash({"profile": profile, "omega": s.omega_rpm, "centre": s.centre_px})
    return {"track": track, "profile": profile, "fit": fit}


def recorded_hashes(path: Path) -> dict[str, str]:
    """The stage hashes an existing output recorded (empty if none or unreadable)."""
    try:
        with h5py.File(path, "r") as f:
            if "stages" not in f:
                return {}
            return {k: str(g.attrs.get("settings_hash", "")) for k, g in f["stages"].items()}
    except OSError:
        return {}


def plan(scene: Scene, out: Path, update: bool) -> list[Step]:
    """The stages a run of ``scene`` into ``out`` would run, reuse or skip, and why."""
    steps: list[Step] = []
    if scene.scene.kind == "slice":
        hashes = slice_hashes(scene)
        old = recorded_hashes(out) if update and Path(out).exists() else {}
        stale = False
        for name in SLICE_STAGES:
            h = hashes[name]
            if not update:
                steps.append(Step(name, "run", "a new output", h))
            elif not old:
                steps.append(Step(name, "run", "no previous output to reuse", h))
                stale = True
            elif stale:
                steps.append(Step(name, "run", "an earlier stage is recomputed", h))
            elif old.get(name) != h:
                steps.append(Step(name, "run", "its inputs or settings changed", h))
                stale = True
            else:
                steps.append(Step(name, "reuse", "inputs and settings unchanged", h))
        # profile and fit are cheap and written together: recompute the profile with a changed fit
        if steps[1].action == "reuse" and steps[2].action == "run":
            steps[1] = Step("profile", "run", "recomputed with the fit (cheap)", steps[1].settings_hash)
        if update and old and steps[0].action == "reuse":
            with h5py.File(out, "r") as f:
                lacks = [g for g, wanted in (("features", scene.output.features), ("tracks", scene.output.tracks))
                         if wanted and g not in f]
            if lacks:
                steps = [Step(s.stage, "run", f"{', '.join(lacks)} asked for but not stored" if s.stage == "track"
                              else "an earlier stage is recomputed", s.settings_hash) for s in steps]
        steps += [Step(name, "skip", "a slice scene has no interfaces to extract") for name in DRUM_STAGES]
    else:
        steps += [Step("track", "skip", "a drum scene never tracks beads")]
        steps += [Step(name, "run", "the drum stage is always recomputed") for name in DRUM_STAGES]
    return steps


def format_plan(steps: list[Step]) -> str:
    width = max(len(s.stage) for s in steps)
    return "\n".join(f"{s.stage:<{width}}  {s.action:<6} {s.reason}" for s in steps)
