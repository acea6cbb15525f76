"""Batch: campaign files and sweeps, identical results sequentially / on processes / on dask,
skipping finished scenes, reporting failures without stopping the others."""
import h5py
import numpy as np
import pytest

from pipeline.run.campaign import jobs_from, run_batch
from pipeline.cli.main import main
from synthetic import render_movie as render_doc
from pipeline.errors import ConfigError

DOC = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
       "beads": {"diameter_mm": 3.0}, "render": {"seed": 9, "n_frames": 30},
       "output": {"features": False, "tracks": False}}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    root = tmp_path_factory.mktemp("batch")
    render_doc({k: dict(v) for k, v in DOC.items()}, root / "movie")
    (root / "bad.toml").write_text('[scene]\nkind = "slice"\nframes = "nothing-here"\nfps = 1000.0\n'
                                   'pixel_size_mm = 0.227\n[beads]\ndiameter_mm = 3.0\n')
    camp = root / "camp.toml"
    camp.write_text('[campaign]\ntemplate = "movie/scene.toml"\n[sweep]\n"track.window" = [8, 10]\n'
                    '[[scenes]]\nconfig = "bad.toml"\n')
    return camp


def fitted(path):
    with h5py.File(path) as f:
        s = f["slice"]
        return {k: float(s.attrs[k]) for k in ("theta_deg", "gamma_dot_per_s", "R_mm")}, s["profile/vx_mm_per_s"][:]


def test_sweep_names_and_validation(campaign, tmp_path):
    jobs = jobs_from([campaign], tmp_path)
    assert [j.name for j in jobs] == ["camp_window-8", "camp_window-10", "bad"]
    assert jobs[0].out.endswith("camp_window-8.h5") and jobs[0].doc["track"]["window"] == 8
    bad = tmp_path / "c.toml"
    bad.write_text('[campaign]\ntemplate = "x.toml"\ncolour = 1\n')
    with pytest.raises(ConfigError, match="campaign.colour"):
        jobs_from([bad], tmp_path)


def test_sequential_and_processes_agree_skip_and_report(campaign, tmp_path, capsys):
    seq, par = tmp_path / "seq", tmp_path / "par"
    assert main(["batch", str(campaign), "--out-dir", str(seq), "-q"]) == 1  # the bad scene fails
    out = capsys.readouterr().out
    assert "failed   bad" in out and "2 done, 0 skipped, 1 failed" in out and "nothing-here" in out
    assert main(["batch", str(campaign), "--out-dir", str(par), "--workers", "2", "-q"]) == 1
    capsys.readouterr()
    for name in ("camp_window-8.h5", "camp_window-10.h5"):
        a, pa = fitted(seq / name)
        b, pb = fitted(par / name)
        assert a == b and np.array_equal(pa, pb, equal_nan=True)
    assert not list(seq.glob(".*tmp*")) and not (seq / "bad.h5").exists()
    # a second run skips what is done (same config_hash), --force redoes it
    main(["batch", str(campaign), "--out-dir", str(seq), "-q"])
    assert "0 done, 2 skipped, 1 failed" in capsys.readouterr().out
    main(["batch", str(campaign), "--out-dir", str(seq), "--force", "-q"])
    assert "2 done, 0 skipped, 1 failed" in capsys.readouterr().out


def test_dask_local_cluster_gives_identical_results(campaign, tmp_path, dask_cluster):
    jobs = [j for j in jobs_from([campaign], tmp_path / "dask") if j.name != "bad"]
    seq = run_batch([j for j in jobs_from([campaign], tmp_path / "seq") if j.name != "bad"])
    outcomes = run_batch(jobs, scheduler=dask_cluster(workers=2).address)
    assert [o.status for o in outcomes] == ["done", "done"] and [o.status for o in seq] == ["done", "done"]
    for j in jobs:
        name = j.out.split("/")[-1]
        assert fitted(tmp_path / "dask" / name)[0] == fitted(tmp_path / "seq" / name)[0]


def test_ctrl_c_stops_cleanly(campaign, tmp_path):
    """SIGINT during a batch: exit status 130, finished outputs intact, no partial file."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "int"
    many = tmp_path / "many.toml"
    many.write_text(f'[campaign]\ntemplate = "{(campaign.parent / "movie" / "scene.toml").as_posix()}"\n'
                    '[sweep]\n"track.window" = [6, 7, 8, 9, 10, 11, 12, 13]\n')
    # as a foreground command gets Ctrl-C: a test run started in the background inherits SIGINT ignored
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli.main", "batch", str(many), "--out-dir", str(out), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while time.time() < deadline and not list(out.glob("*.h5")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, (stdout, stderr)
    assert "Traceback" not in stderr
    done = list(out.glob("*.h5"))
    assert 1 <= len(done) < 8
    for path in done:
        with h5py.File(path) as f:
            assert "slice" in f and f.attrs["config_hash"]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def cold_cache_env(tmp_path):
    """The environment of a process that finds numba's cache empty (a fresh install)."""
    import os

    return {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}


def assert_no_line_twice(text):
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == len(set(lines)), text


@pytest.mark.slow
def test_two_runs_at_once_on_a_cold_numba_cache_both_succeed_and_print_nothing_twice(campaign, tmp_path):
    """Two processes compiling the same kernels into an empty cache at the same time (numba writes
    each cache file under a temporary name, then renames it)."""
    import subprocess
    import sys

    scene = campaign.parent / "movie" / "scene.toml"
    env = cold_cache_env(tmp_path)
    procs = [subprocess.Popen([sys.executable, "-m", "pipeline.cli.main", "run", str(scene), "--out",
                               str(tmp_path / f"run{k}.h5")], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for k in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
        assert "Traceback" not in err and "warning" not in err.lower()
        assert_no_line_twice(out + err)
    assert fitted(tmp_path / "run0.h5")[0] == fitted(tmp_path / "run1.h5")[0]
    assert list((tmp_path / "numba-cache").rglob("*.nbi"))  # the kernels were cached


@pytest.mark.slow
def test_batch_on_processes_on_a_cold_numba_cache_works_and_prints_nothing_twice(campaign, tmp_path):
    import subprocess
    import sys

    camp = tmp_path / "two.toml"
    camp.write_text(f'[campaign]\ntemplate = "{campaign.parent / "movie" / "scene.toml"}"\n'
                    '[sweep]\n"track.window" = [8, 10]\n')
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli.main", "batch", str(camp), "--out-dir",
                           str(tmp_path / "out"), "--workers", "2"], env=cold_cache_env(tmp_path),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "2 done, 0 skipped, 0 failed" in proc.stdout and "Traceback" not in proc.stderr
    assert_no_line_twice(proc.stdout + proc.stderr)
