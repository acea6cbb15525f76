"""Outputs are never lost or trusted unverified: ``run --update`` rewrites only an output of the same
scene and reuses only stored data that match their checksums, two runs cannot both publish one new
output, the temporary file is created exclusively and removed on any interruption, ``fit`` refuses
incomplete or newer outputs, and configs compare by value."""
import os
import re
import shutil
import stat

import h5py
import numpy as np
import pytest

from pipeline.cli.main import main
from pipeline.config.scene import load_scene
from pipeline.errors import InputError
from pipeline.run import scene_runner
from pipeline.run.planner import plan, scene_values, values_hash
from pipeline.run.scene_runner import run_scene
from pipeline.store.writer import atomic_h5, atomic_path, write
from synthetic import render_movie

DOC = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
       "beads": {"diameter_mm": 3.0}, "render": {"seed": 3, "n_frames": 30}}


@pytest.fixture(scope="module")
def scene_path(tmp_path_factory):
    return render_movie({k: dict(v) for k, v in DOC.items()}, tmp_path_factory.mktemp("reliable") / "movie")


@pytest.fixture(scope="module")
def base(scene_path):
    """One run of the scene, copied by the tests that edit it."""
    out = scene_path.parent / "base.h5"
    run_scene(load_scene(scene_path), out)
    return out


def copy_of(base, tmp_path, name="p.h5"):
    out = tmp_path / name
    shutil.copy(base, out)
    return out


def cli(argv, capsys):
    status = main(argv)
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def one_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def actions(steps):
    return {s.stage: (s.action, s.reason) for s in steps}


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


def gamma(path):
    with h5py.File(path) as f:
        return float(f["slice"].attrs["gamma_dot_per_s"])


# -- case 1: --update rewrites only an output of the same scene ---------------------------------


@pytest.mark.parametrize("other", ["text", "other_frames", "drum_kind", "closure_table"])
def test_update_refuses_a_file_that_is_not_this_scenes_output(other, scene_path, base, tmp_path, capsys):
    out = tmp_path / "p.h5"
    if other == "text":
        out.write_text("my notes\n")
    else:
        shutil.copy(base, out)
        with h5py.File(out, "r+") as f:
            if other == "other_frames":
                f.attrs["source"] = str(tmp_path / "elsewhere" / "frames")
            elif other == "drum_kind":
                f.attrs["config"] = f.attrs["config"].replace('kind = "slice"', 'kind = "drum"')
            else:
                f.attrs["config"] = ""
    before = out.read_bytes()
    status, _, err = cli(["run", str(scene_path), "--out", str(out), "--update", "-q"], capsys)
    assert status == 2 and "--force" in one_line(err) and str(out) in err
    assert out.read_bytes() == before and not leftovers(tmp_path)
    status, _, err = cli(["run", str(scene_path), "--out", str(out), "--update", "--plan"], capsys)
    assert status == 2 and "--force" in one_line(err)
    if other == "text":  # --force replaces it
        status, stdout, _ = cli(["run", str(scene_path), "--out", str(out), "--update", "--force", "-q"], capsys)
        assert status == 0 and f"written {out}" in stdout and gamma(out) == gamma(base)


def test_update_accepts_the_same_scene_from_another_config_file(scene_path, base, tmp_path):
    """The same kind and frames is the same scene, whatever the config file and its other values."""
    moved = tmp_path / "elsewhere.toml"
    moved.write_text(scene_path.read_text().replace('frames = "frames"', f'frames = "{scene_path.parent / "frames"}"'))
    out = copy_of(base, tmp_path)
    summary = run_scene(load_scene(moved), out, update=True)  # another frames text: rewritten, nothing recomputed
    assert "reused: track, profile, fit" in summary and gamma(out) == gamma(base)


# -- case 2: two runs to one new output ---------------------------------------------------------


def test_of_two_writers_of_one_new_output_the_second_refuses(tmp_path):
    out = tmp_path / "o.h5"
    with pytest.raises(InputError, match="appeared while this run was writing"):
        with atomic_h5(out) as f:
            write(f, "first", np.arange(3), "1")
            with atomic_h5(out) as g:  # a second run, started at the same time, finishes first
                write(g, "second", np.arange(3), "1")
    with h5py.File(out) as f:
        assert list(f) == ["second"]
    assert leftovers(tmp_path) == []


def test_two_runs_of_one_scene_to_one_new_output_one_refuses(scene_path, base, tmp_path, monkeypatch):
    out = tmp_path / "new.h5"
    real = scene_runner.analyse_into

    def other_run_finishes_first(*args, **kw):
        summary = real(*args, **kw)
        shutil.copy(base, out)
        return summary

    monkeypatch.setattr(scene_runner, "analyse_into", other_run_finishes_first)
    with pytest.raises(InputError, match="another run"):
        run_scene(load_scene(scene_path), out)
    assert out.read_bytes() == base.read_bytes() and leftovers(tmp_path) == []


def test_an_update_does_not_replace_an_output_rewritten_meanwhile(scene_path, base, tmp_path, monkeypatch):
    out = copy_of(base, tmp_path)
    real = scene_runner.analyse_into
    rewritten = tmp_path / "rewritten.h5"
    shutil.copy(base, rewritten)

    def rewrite_meanwhile(*args, **kw):
        summary = real(*args, **kw)
        os.replace(rewritten, out)
        return summary

    monkeypatch.setattr(scene_runner, "analyse_into", rewrite_meanwhile)
    with pytest.raises(InputError, match="changed while"):
        run_scene(load_scene(scene_path, ["drum.omega_rpm=0.01", "drum.centre_px=[240.0, -60.0]"]), out, update=True)
    assert leftovers(tmp_path) == []


# -- case 3: the temporary file ----------------------------------------------------------------


def test_a_planted_link_at_the_temporary_name_is_never_written_through(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    out = tmp_path / "out.h5"
    planted = tmp_path / f".out.h5.tmp-{os.getpid()}"
    planted.symlink_to(victim)
    names = []
    for _ in range(2):
        with atomic_path(out, force=True) as tmp:
            names.append(tmp.name)
            assert tmp.parent == tmp_path and tmp.is_file() and not tmp.is_symlink()
            tmp.write_bytes(b"data")
    assert victim.read_text() == "precious\n" and planted.is_symlink() and names[0] != names[1]
    assert out.read_bytes() == b"data" and not out.is_symlink()
    mask = os.umask(0o022)
    os.umask(mask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~mask


def test_a_temporary_file_swapped_for_a_link_is_not_published(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    with pytest.raises(InputError, match="replaced while writing"):
        with atomic_path(tmp_path / "out.h5") as tmp:
            tmp.unlink()
            tmp.symlink_to(victim)
    assert not (tmp_path / "out.h5").exists() and victim.read_text() == "precious\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["victim.txt"]


# -- case 4: --update verifies each stage's stored data ------------------------------------------


def test_stage_records_carry_a_checksum_of_their_data(base):
    from pipeline.run import stages
    from pipeline.slice import slice_stage

    assert stages.RAW_WINDOW_COLUMNS == slice_stage.RAW_WINDOW_COLUMNS  # what read_tracking reads is covered
    with h5py.File(base) as f:
        for name in ("track", "profile", "fit"):
            attrs = f["stages"][name].attrs
            assert {"settings_hash", "action", "reason", "data_sha256"} <= set(attrs)
            assert len(attrs["data_sha256"]) == 64


def test_update_recomputes_edited_tracks_and_fits(scene_path, base, tmp_path, capsys):
    edited = copy_of(base, tmp_path, "edited.h5")
    with h5py.File(edited, "r+") as f:
        w = f["slice/windows/vx_px"]
        w[...] = w[...] * 2
        f["slice"].attrs["gamma_dot_per_s"] = 999.0
    a = actions(plan(load_scene(scene_path), edited, update=True))
    assert a["track"] == ("run", "its stored data does not match its checksum (edited or damaged)")
    status, stdout, err = cli(["run", str(scene_path), "--out", str(edited), "--update", "-q"], capsys)
    assert status == 0 and "up to date" not in stdout and gamma(edited) == gamma(base)
    status, stdout, _ = cli(["run", str(scene_path), "--out", str(edited), "--update", "-q"], capsys)
    assert status == 0 and "up to date" in stdout  # what it wrote verifies

    fit_only = copy_of(base, tmp_path, "fit_only.h5")
    with h5py.File(fit_only, "r+") as f:
        f["slice"].attrs["gamma_dot_per_s"] = 999.0
    status, stdout, _ = cli(["run", str(scene_path), "--out", str(fit_only), "--update", "--plan"], capsys)
    assert status == 0 and re.search(r"^fit +run +its stored data does not match its checksum", stdout, re.M)
    assert re.search(r"^track +reuse", stdout, re.M)
    summary = run_scene(load_scene(scene_path), fit_only, update=True)
    assert "reused: track" in summary and gamma(fit_only) == gamma(base)

    # a changed setting re-fits from verified tracks only: the edited ones are recomputed first
    moved = ["drum.omega_rpm=0.01", "drum.centre_px=[240.0, -60.0]"]
    clean, dirty = copy_of(base, tmp_path, "clean.h5"), copy_of(base, tmp_path, "dirty.h5")
    with h5py.File(dirty, "r+") as f:
        w = f["slice/windows/vx_px"]
        w[...] = w[...] * 2
    assert "reused: track" in run_scene(load_scene(scene_path, moved), clean, update=True)
    assert "reused" not in run_scene(load_scene(scene_path, moved), dirty, update=True)
    assert gamma(dirty) == gamma(clean)


# -- case 5: damaged outputs ---------------------------------------------------------------------


def damage(path, how):
    if how == "scrambled_header":
        with open(path, "r+b") as fh:
            fh.write(os.urandom(512))
        return
    with h5py.File(path, "r+") as f:
        if how == "missing_group":
            del f["slice/profile"]
        elif how == "missing_stages":
            del f["stages"]
        elif how == "wrong_length":
            short = f["slice/windows/vx_px"][:-3]
            del f["slice/windows/vx_px"]
            f["slice/windows"].create_dataset("vx_px", data=short)
        elif how == "scrambled_chunk":
            info = f["features/x_px"].id.get_chunk_info(0)
            offset, size = info.byte_offset, info.size
    if how == "scrambled_chunk":
        with open(path, "r+b") as fh:
            fh.seek(offset + size // 4)
            fh.write(os.urandom(size // 2))


@pytest.mark.parametrize("how, stage, reason", [
    ("missing_group", "profile", "its stored data is incomplete (no /slice/profile)"),
    ("missing_stages", "track", "no previous output to reuse"),
    ("wrong_length", "track", "its stored data does not match its checksum"),
    ("scrambled_chunk", "track", ("its stored data cannot be read", "its stored data does not match")),
])
def test_update_on_a_damaged_output_recomputes_what_does_not_verify(how, stage, reason, scene_path, base, tmp_path,
                                                                     capsys):
    out = copy_of(base, tmp_path)
    damage(out, how)
    a = actions(plan(load_scene(scene_path), out, update=True))
    assert a[stage][0] == "run" and a[stage][1].startswith(reason), a[stage]
    status, stdout, err = cli(["run", str(scene_path), "--out", str(out), "--update", "-q"], capsys)
    assert status == 0 and f"written {out}" in stdout and "Traceback" not in err
    assert gamma(out) == gamma(base) and leftovers(tmp_path) == []


def test_update_on_a_damaged_output_without_its_frames_is_one_line(scene_path, base, tmp_path, capsys):
    out = copy_of(base, tmp_path)
    damage(out, "missing_group")
    before = out.read_bytes()
    frames = scene_path.parent / "frames"
    hidden = scene_path.parent / "frames-hidden"
    frames.rename(hidden)
    try:
        status, _, err = cli(["run", str(scene_path), "--out", str(out), "--update", "-q"], capsys)
    finally:
        hidden.rename(frames)
    assert status == 2 and "are not there" in one_line(err) and out.read_bytes() == before


def test_update_on_a_file_hdf5_cannot_read_is_one_line(scene_path, base, tmp_path, capsys):
    out = copy_of(base, tmp_path)
    damage(out, "scrambled_header")
    before = out.read_bytes()
    status, _, err = cli(["run", str(scene_path), "--out", str(out), "--update", "-q"], capsys)
    assert status == 2 and "not an HDF5 file" in one_line(err) and out.read_bytes() == before


# -- case 6: fit refuses incomplete and newer outputs --------------------------------------------


@pytest.mark.parametrize("how, message", [("no_slice_attrs", "has no 'theta_deg'"),
                                          ("format_99", "format_version 99.0 is newer"),
                                          ("no_root_attrs", "not a drumflow output")])
def test_fit_refuses_an_incomplete_or_newer_output(how, message, base, tmp_path, capsys):
    run = copy_of(base, tmp_path, "run.h5")
    with h5py.File(run, "r+") as f:
        if how == "no_slice_attrs":
            for k in list(f["slice"].attrs):
                del f["slice"].attrs[k]
        elif how == "format_99":
            f.attrs["format_version"] = "99.0"
        else:
            for k in list(f.attrs):
                del f.attrs[k]
    table = tmp_path / "table.h5"
    status, _, err = cli(["fit", str(run), "--out", str(table)], capsys)
    assert status == 2 and message in one_line(err) and not table.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]


# -- case 7: configs compare by value ------------------------------------------------------------


def test_configs_compare_by_value_not_text(scene_path, base, tmp_path):
    three, three_0 = load_scene(scene_path, ["drum.omega_rpm=3"]), load_scene(scene_path, ["drum.omega_rpm=3.0"])
    assert three.doc["drum"]["omega_rpm"] == 3 and isinstance(three.doc["drum"]["omega_rpm"], int)
    assert values_hash(three) == values_hash(three_0) != values_hash(load_scene(scene_path, ["drum.omega_rpm=4"]))
    # an omitted key and its default stated are the same config
    assert scene_values(load_scene(scene_path)) == scene_values(load_scene(scene_path, ["locate.size_px=5"]))
    out = copy_of(base, tmp_path)
    run_scene(three_0, out, update=True)
    assert "up to date" in run_scene(three, out, update=True)
    # a value that no stage reads still changes the stored config: the output is rewritten
    summary = run_scene(load_scene(scene_path, ["drum.omega_rpm=3", "drum.diameter_mm=400"]), out, update=True)
    assert "reused: track, profile, fit" in summary
    with h5py.File(out) as f:
        assert "diameter_mm = 400" in f.attrs["config"]


# -- case 8: interrupted writes leave no temporary file ------------------------------------------


@pytest.mark.parametrize("exc", [KeyboardInterrupt, SystemExit, RuntimeError, MemoryError])
def test_the_writer_removes_its_temporary_file_on_any_exception(exc, tmp_path):
    out = tmp_path / "o.h5"
    with pytest.raises(exc):
        with atomic_h5(out) as f:
            write(f, "a", np.arange(10), "1")
            raise exc()
    with pytest.raises(exc):
        with atomic_path(tmp_path / "t.csv") as tmp:
            tmp.write_text("x")
            raise exc()
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_run_leaves_no_temporary_file_and_the_old_output(scene_path, base, tmp_path, monkeypatch):
    out = copy_of(base, tmp_path)
    real = scene_runner.analyse_into

    def interrupted(scene, f, **kw):
        real(scene, f, **kw)
        raise KeyboardInterrupt

    monkeypatch.setattr(scene_runner, "analyse_into", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_scene(load_scene(scene_path), out, force=True)
    assert out.read_bytes() == base.read_bytes() and leftovers(tmp_path) == []
