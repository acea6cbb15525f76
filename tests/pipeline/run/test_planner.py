"""The stage planner and ``run --update``: only stages whose inputs or settings changed are recomputed."""
import h5py
import pytest

from pipeline.run.scene_runner import run_scene
from synthetic import render_movie as render_doc
from pipeline.run.planner import plan
from pipeline.config.scene import load_scene

DOC = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
       "beads": {"diameter_mm": 3.0}, "render": {"seed": 3, "n_frames": 30}}


@pytest.fixture(scope="module")
def scene_path(tmp_path_factory):
    return render_doc({k: dict(v) for k, v in DOC.items()}, tmp_path_factory.mktemp("plan") / "movie")


def actions(steps):
    return {s.stage: s.action for s in steps}


def test_slice_plan_never_extracts_interfaces(scene_path, tmp_path):
    steps = plan(load_scene(scene_path), tmp_path / "x.h5", update=False)
    a = actions(steps)
    assert a["track"] == a["profile"] == a["fit"] == "run" and a["interfaces"] == "skip"


def test_update_reuses_tracks_when_only_the_fit_changes(scene_path, tmp_path):
    out = tmp_path / "out.h5"
    run_scene(load_scene(scene_path), out)
    with h5py.File(out) as f:
        hashes = {k: g.attrs["settings_hash"] for k, g in f["stages"].items()}
        n_features = len(f["features/x_px"])
    assert set(hashes) == {"track", "profile", "fit"}
    assert actions(plan(load_scene(scene_path), out, update=True))["track"] == "reuse"
    assert "up to date" in run_scene(load_scene(scene_path), out, update=True)
    changed = load_scene(scene_path, ["drum.omega_rpm=0.01", "drum.centre_px=[240.0, -60.0]"])
    a = actions(plan(changed, out, update=True))
    assert a == {**a, "track": "reuse", "fit": "run"}
    summary = run_scene(changed, out, update=True)
    assert "reused: track" in summary
    with h5py.File(out) as f:
        assert len(f["features/x_px"]) == n_features  # carried over, not recomputed
        assert f["stages/track"].attrs["settings_hash"] == hashes["track"]
        assert f["stages/fit"].attrs["settings_hash"] != hashes["fit"]
        assert "omega_rpm = 0.01" in f.attrs["config"]
    # a locate setting changes the tracks: everything runs again
    relocated = load_scene(scene_path, ["locate.method=\"grey\""])
    assert set(actions(plan(relocated, out, update=True)).values()) >= {"run"}
    assert actions(plan(relocated, out, update=True))["track"] == "run"


def test_products_not_asked_for_are_not_stored(scene_path, tmp_path):
    out = tmp_path / "lean.h5"
    run_scene(load_scene(scene_path, ["output.features=false", "output.tracks=false"]), out)
    with h5py.File(out) as f:
        assert "features" not in f and "tracks" not in f
        assert f.attrs["products"].split(",") == ["slice", "timing", "frames"]
    # asking for them later makes the update re-track
    assert actions(plan(load_scene(scene_path), out, update=True))["track"] == "run"


def test_the_plan_onto_an_existing_output_is_the_run_s_refusal(scene_path, tmp_path, capsys):
    from pipeline.cli.main import main

    out = tmp_path / "out.h5"
    out.write_text("an earlier result")
    assert main(["run", str(scene_path), "--out", str(out), "--plan"]) == 2  # as the run itself would
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "output exists" in err[0] and "--force" in err[0]
    assert main(["run", str(scene_path), "--out", str(out), "--plan", "--force"]) == 0
    assert "track        run" in capsys.readouterr().out
    assert out.read_text() == "an earlier result"                 # a plan writes nothing
