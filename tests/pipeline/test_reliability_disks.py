"""A full disk or a read-only folder under ``run``, ``fit`` and ``report``: one line naming the
output, exit status 2, the old output intact and no temporary file left.

The disk is a small tmpfs mounted in a private mount namespace (``unshare -rm``); where the machine
does not allow one, the tests are skipped with the reason.
"""
from __future__ import annotations

import functools
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pipeline.config.scene import load_scene
from pipeline.run.scene_runner import run_scene
from synthetic import render_movie

DOC = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
       "beads": {"diameter_mm": 3.0}, "render": {"seed": 5, "n_frames": 30}}
PY = f"{sys.executable} -m pipeline.cli.main"


@functools.lru_cache(maxsize=None)
def namespace_ok() -> str | None:
    """Why a private tmpfs cannot be mounted here, or None."""
    if shutil.which("unshare") is None:
        return "no unshare command"
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", 'd=$(mktemp -d) && mount -t tmpfs -o size=1m tmpfs "$d" '
                            '&& umount "$d"; r=$?; rmdir "$d"; exit $r'], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"cannot mount a tmpfs in a user namespace ({(probe.stderr or probe.stdout).strip()[:120]})"
    return None


pytestmark = pytest.mark.skipif(namespace_ok() is not None, reason=str(namespace_ok()))


def in_tmpfs(script: str, mount: Path, options: str) -> subprocess.CompletedProcess:
    """Run ``script`` (sh) with a fresh tmpfs mounted on ``mount`` in a private mount namespace."""
    return subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o {options} tmpfs {mount} && {script}"],
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def movie(tmp_path_factory):
    scene = render_movie({k: dict(v) for k, v in DOC.items()}, tmp_path_factory.mktemp("disks") / "movie")
    out = scene.parent / "run.h5"
    run_scene(load_scene(scene), out)
    return scene, out


def failing(command: str, target: str, mount: Path, tmp: Path, options: str) -> tuple[str, str, list[str]]:
    """Run ``drumflow COMMAND`` onto ``mount/target`` after an old output was put there; return its
    exit status, its stderr and what the folder holds afterwards."""
    script = textwrap.dedent(f"""
        mkdir -p {mount}/old && echo old > {mount}/{target} 2>/dev/null
        sha256sum {mount}/{target} > {tmp}/before 2>/dev/null
        {PY} {command} -q 2> {tmp}/err
        echo $? > {tmp}/status
        sha256sum {mount}/{target} > {tmp}/after 2>/dev/null
        ls -A {mount} > {tmp}/listing
    """)
    proc = in_tmpfs(script, mount, options)
    assert proc.returncode == 0, proc.stderr
    return ((tmp / "status").read_text().strip(), (tmp / "err").read_text(),
            (tmp / "listing").read_text().split())


def one_line(err: str, *needles: str) -> bool:
    lines = err.strip().splitlines()
    return len(lines) == 1 and "Traceback" not in err and all(n in err for n in needles)


def test_run_on_a_full_disk_is_one_line_and_keeps_the_old_output(movie, tmp_path):
    scene, _ = movie
    mount = tmp_path / "disk"
    mount.mkdir()
    status, err, listing = failing(f"run {scene} --out {mount}/out.h5 --force", "out.h5", mount, tmp_path,
                                   "size=48k")
    assert status == "2" and one_line(err, "out.h5"), err
    assert (tmp_path / "before").read_text() == (tmp_path / "after").read_text()
    assert sorted(listing) == ["old", "out.h5"]                   # no temporary file left


def test_fit_on_a_full_disk_is_one_line(movie, tmp_path):
    _, run = movie
    mount = tmp_path / "disk"
    mount.mkdir()
    status, err, listing = failing(f"fit {run} --out {mount}/table.h5 --force", "table.h5", mount, tmp_path,
                                   "size=16k")
    assert status == "2" and one_line(err, "table"), err
    assert (tmp_path / "before").read_text() == (tmp_path / "after").read_text()
    assert not [n for n in listing if ".tmp" in n]


def test_report_on_a_full_disk_is_one_line_and_leaves_no_partial_folder(movie, tmp_path):
    _, run = movie
    mount = tmp_path / "disk"
    mount.mkdir()
    status, err, listing = failing(f"report {run} --out {mount}/report", "old/keep", mount, tmp_path, "size=64k")
    assert status == "2" and one_line(err, "report"), err
    assert "report" not in listing and not [n for n in listing if ".tmp" in n]


@pytest.mark.parametrize("command", ["run {scene} --out {mount}/out.h5", "fit {run} --out {mount}/table.h5",
                                     "report {run} --out {mount}/report"])
def test_a_read_only_folder_is_one_line(movie, tmp_path, command):
    scene, run = movie
    mount = tmp_path / "ro"
    mount.mkdir()
    script = (f"{PY} {command.format(scene=scene, run=run, mount=mount)} -q 2> {tmp_path}/err; "
              f"echo $? > {tmp_path}/status")
    proc = in_tmpfs(script, mount, "ro,size=1m")
    assert proc.returncode == 0, proc.stderr
    err = (tmp_path / "err").read_text()
    assert (tmp_path / "status").read_text().strip() == "2" and one_line(err, "Read-only"), err
