"""The command line: an end-to-end run, and bad input (one line, exit status 2, nothing half-written)."""
import subprocess
import sys

import cv2
import h5py
import numpy as np
import pytest

from pipeline.cli.main import main
from synthetic import render_movie as render_doc

DOC = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
       "beads": {"diameter_mm": 3.0}, "drum": {"gap_mm": 7.0},
       "render": {"seed": 7, "n_frames": 40}}


@pytest.fixture(scope="module")
def movie(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "movie"
    return render_doc({k: dict(v) for k, v in DOC.items()}, out)


def run_cli(argv, capsys):
    status = main(argv)
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_render_run_and_read_the_output(movie, capsys, tmp_path):
    out = tmp_path / "res.h5"
    status, stdout, _ = run_cli(["run", str(movie), "--out", str(out), "-q"], capsys)
    assert status == 0 and "gamma_dot" in stdout and out.exists()
    with h5py.File(out) as f:
        assert f.attrs["products"].split(",") == ["features", "tracks", "slice", "timing", "frames"]
        assert f["frames"].attrs["fps"] == 1000.0 and f["frames"].attrs["fps_source"] == "config"
        assert "config" in f.attrs and f["slice"].attrs["n_frames"] == 40
        assert f["slice/profile/z_mm"].attrs["units"] == "mm"
        assert abs(f["slice"].attrs["theta_deg"] - 35.0) < 0.5
        assert len(f["tracks/track"]) > 0 and f["features/x_px"].attrs["units"] == "px"
    # an existing output is kept without --force, replaced with it
    before = out.stat().st_mtime_ns
    status, _, err = run_cli(["run", str(movie), "--out", str(out), "-q"], capsys)
    assert status == 2 and "exists" in err and out.stat().st_mtime_ns == before
    status, _, _ = run_cli(["run", str(movie), "--out", str(out), "-q", "--force", "--set", "output.tracks=false"], capsys)
    with h5py.File(out) as f:
        assert status == 0 and "tracks" not in f and "tracks" not in f.attrs["products"]


def test_bare_frames_directory(movie, capsys, tmp_path):
    frames = movie.parent / "frames"
    status, _, err = run_cli(["run", str(frames), "--fps", "1000"], capsys)
    assert status == 2 and "--pixel-size" in err and "bare frames" in err
    out = tmp_path / "bare.h5"
    status, _, _ = run_cli(["run", str(frames), "--fps", "1000", "--pixel-size", "0.227", "--bead-diameter", "3",
                            "--out", str(out), "-q"], capsys)
    assert status == 0
    with h5py.File(out) as f:
        assert "pixel_size_mm = 0.227" in f.attrs["config"]


def write_frames(folder, frames):
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), f)


@pytest.mark.parametrize("problem, message", [
    ("missing", "not found"), ("empty", "no image files"), ("corrupt", "not a readable image"),
    ("sizes", "differs"), ("few", "too few to track"), ("dark", "no beads found"), ("config", "scene.fps"),
])
def test_bad_input_is_one_line_and_status_2(problem, message, movie, capsys, tmp_path):
    good = sorted((movie.parent / "frames").glob("*.png"))
    frames = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in good[:12]]
    folder = tmp_path / "frames"
    if problem == "empty":
        folder.mkdir()
    elif problem == "corrupt":
        write_frames(folder, frames)
        (folder / "f005.png").write_bytes(b"\x89PNG garbage")
    elif problem == "sizes":
        write_frames(folder, frames[:6] + [frames[6][:-3]] + frames[7:])
    elif problem == "few":
        write_frames(folder, frames[:3])
    elif problem == "dark":
        write_frames(folder, [np.full_like(f, 12) for f in frames])
    elif problem != "missing":
        write_frames(folder, frames)
    config = tmp_path / "scene.toml"
    fps = "-5.0" if problem == "config" else "1000.0"
    config.write_text(f'[scene]\nkind = "slice"\nframes = "frames"\nfps = {fps}\npixel_size_mm = 0.227\n'
                      f'[beads]\ndiameter_mm = 3.0\n')
    out = tmp_path / "out.h5"
    status, _, err = run_cli(["run", str(config), "--out", str(out), "-q"], capsys)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".out.h5.tmp*"))


def test_console_script_reports_without_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli.main", "run", str(tmp_path / "nothing.toml")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "nothing.toml" in proc.stderr


def test_only_the_command_run_is_imported_and_help_lists_every_command():
    from pipeline.cli.main import COMMANDS, build_parser, command_of

    assert command_of(["run", "x.toml", "-q"]) == "run" and command_of(["-h"]) is None
    assert command_of(["nonsense", "run"]) is None  # an unknown word: the full parser reports it
    one = build_parser("run")._subparsers._group_actions[0].choices
    every = build_parser()._subparsers._group_actions[0].choices
    assert list(one) == ["run"] and set(every) <= set(COMMANDS) and {"run", "render", "bench"} <= set(every)
    proc = subprocess.run([sys.executable, "-c", "import sys; from pipeline.cli.main import build_parser; "
                           "build_parser('run'); print(sorted(m for m in sys.modules if m.startswith(('h5py', "
                           "'scipy', 'numba', 'pipeline.cli.'))))"], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "['pipeline.cli.main', 'pipeline.cli.run_command']"


def test_a_run_process_and_main_with_argv_behave_alike(movie, tmp_path, capsys):
    """The process's own command line and ``main([...])`` take the same path: the same output, file
    and status, and the same exit."""
    out = tmp_path / "process.h5"
    cmd = [sys.executable, "-m", "pipeline.cli.main", "run", str(movie), "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.rstrip().endswith(f"written {out}") and "gamma_dot" in proc.stdout
    status, stdout, _ = run_cli(["run", str(movie), "--out", str(tmp_path / "in.h5")], capsys)
    assert status == 0 and stdout.splitlines()[:4] == proc.stdout.splitlines()[:4]
    with h5py.File(out) as f, h5py.File(tmp_path / "in.h5") as g:
        assert f.attrs["products"] == g.attrs["products"] and f.attrs["products"].endswith("frames")
        np.testing.assert_array_equal(f["features/x_px"][:], g["features/x_px"][:])
    proc = subprocess.run(cmd, capture_output=True, text=True)  # exists: status 2, the message flushed
    assert proc.returncode == 2 and "exists" in proc.stderr
    assert run_cli(["run", str(movie), "--out", str(out)], capsys)[0] == 2
