"""Campaigns that go wrong end safely: names that would leave --out-dir and unknown keys are refused,
a skip needs the same inputs, a huge sweep is refused up front, SIGTERM and SIGHUP stop cleanly,
dask failures end in a per-scene summary or one line, a worker's result is checked before it is
written, a full disk stops the batch in one line and a failing scene does not stop the others."""
import contextlib
import dataclasses
import errno
import io
import os
import shutil
import signal
import subprocess
import sys
import time

import h5py
import pytest

from pipeline.cli.main import main
from pipeline.errors import ConfigError
from pipeline.run import campaign as cp
from pipeline.run.campaign import MAX_SCENES, jobs_from, run_batch
from synthetic import render_movie

DOC = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
       "beads": {"diameter_mm": 3.0}, "render": {"seed": 9, "n_frames": 30},
       "output": {"features": False, "tracks": False}}

# a valid scene whose frames are not there: enough for what is refused before anything runs
SCENE_TOML = ('[scene]\nkind = "slice"\nframes = "nothing-here"\nfps = 1000.0\npixel_size_mm = 0.227\n'
              '[beads]\ndiameter_mm = 3.0\n')


@pytest.fixture(scope="module")
def movie(tmp_path_factory):
    """A rendered 30-frame slice movie: its ``scene.toml``."""
    return render_movie({k: dict(v) for k, v in DOC.items()}, tmp_path_factory.mktemp("reliability") / "movie")


def error_line(capsys) -> str:
    """The one line a refused command printed on stderr."""
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


def dot_files(folder):
    return [p.name for p in folder.iterdir() if p.name.startswith(".")] if folder.exists() else []


def sweep_file(path, template, values, extra=""):
    path.write_text(f'[campaign]\ntemplate = "{template.as_posix()}"\n{extra}[sweep]\n"track.window" = {list(values)}\n')
    return path


# -- names and keys ---------------------------------------------------------------------------

@pytest.mark.parametrize("body, key", [
    ('[[scenes]]\nconfig = "s.toml"\nname = "../../escaped"\n', "scenes[0].name"),
    ('[[scenes]]\nconfig = "s.toml"\nname = "{absolute}"\n', "scenes[0].name"),
    ('[campaign]\nname = "../../x"\ntemplate = "s.toml"\n[sweep]\n"drum.omega_rpm" = [1.0]\n', "campaign.name"),
    ('[[scenes]]\nconfig = "s.toml"\nname = ".hidden"\n', "scenes[0].name"),
    ('[[scenes]]\nconfig = "s.toml"\nname = 7\n', "scenes[0].name"),
    ('[[scenes]]\nconfig = "s.toml"\ncolour = "red"\n', "scenes[0].colour"),
    ('[[scenes]]\nconfig = "s.toml"\nset = "track.window=8"\n', "scenes[0].set"),
    ('[campaign]\ntemplate = "s.toml"\nnmae = "x"\n', "campaign.nmae"),
])
def test_names_that_leave_the_out_dir_and_unknown_keys_are_refused(tmp_path, capsys, body, key):
    here = tmp_path / "a" / "b"
    here.mkdir(parents=True)
    (here / "s.toml").write_text(SCENE_TOML)
    camp = here / "camp.toml"
    camp.write_text(body.replace("{absolute}", (tmp_path / "abs" / "escaped").as_posix()))
    assert main(["batch", str(camp), "--out-dir", str(here / "out")]) == 2
    assert key in error_line(capsys)
    assert not list(tmp_path.rglob("*.h5")) and not (here / "out").exists()


# -- skipping -----------------------------------------------------------------------------------

def test_a_skip_needs_the_same_frames_in_the_same_folder(movie, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(movie.parent, a)
    shutil.copytree(movie.parent, b)  # the same TOML beside other frames (another folder)
    out = tmp_path / "out"
    args = ["--out-dir", str(out), "-q"]
    assert main(["batch", str(a / "scene.toml"), *args]) == 0
    assert "1 done" in capsys.readouterr().out
    assert main(["batch", str(a / "scene.toml"), *args]) == 0
    assert "1 skipped" in capsys.readouterr().out
    written = (out / "scene.h5").read_bytes()

    assert main(["batch", str(b / "scene.toml"), *args]) == 1
    text = capsys.readouterr().out
    assert "failed   scene" in text and "other frames" in text and "--force" in text

    frames = sorted((a / "frames").iterdir())  # frames replaced in place
    first, second = frames[0].read_bytes(), frames[1].read_bytes()
    frames[0].write_bytes(second)
    frames[1].write_bytes(first)
    stamp = time.time() + 10
    os.utime(frames[0], (stamp, stamp))
    assert main(["batch", str(a / "scene.toml"), *args]) == 1
    assert "other frames" in capsys.readouterr().out
    assert (out / "scene.h5").read_bytes() == written  # nothing overwritten without --force

    assert main(["batch", str(a / "scene.toml"), *args, "--force"]) == 0
    assert "1 done" in capsys.readouterr().out
    assert main(["batch", str(a / "scene.toml"), *args]) == 0
    assert "1 skipped" in capsys.readouterr().out


def test_a_skip_compares_config_values_not_text(movie, tmp_path, capsys):
    a = tmp_path / "a"
    shutil.copytree(movie.parent, a)
    config = a / "scene.toml"
    config.write_text(config.read_text().replace("[beads]", "[drum]\nomega_rpm = 3.0\n\n[beads]", 1))
    args = ["--out-dir", str(tmp_path / "out"), "-q"]
    assert main(["batch", str(config), *args]) == 0
    capsys.readouterr()
    config.write_text(config.read_text().replace("omega_rpm = 3.0", "omega_rpm = 3"))  # same value
    assert main(["batch", str(config), *args]) == 0
    assert "1 skipped" in capsys.readouterr().out
    config.write_text(config.read_text().replace("omega_rpm = 3", "omega_rpm = 4"))    # another value
    assert main(["batch", str(config), *args]) == 1
    assert "different config" in capsys.readouterr().out


def test_an_output_written_by_run_is_not_skipped_without_its_inputs_record(movie, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(movie), "--out", str(out / "scene.h5"), "-q"]) == 0
    capsys.readouterr()
    assert main(["batch", str(movie), "--out-dir", str(out), "-q"]) == 1
    assert "does not record which frames" in capsys.readouterr().out


# -- size of a campaign -----------------------------------------------------------------------

def test_a_huge_sweep_is_refused_up_front_with_its_count(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(SCENE_TOML)
    camp = tmp_path / "huge.toml"
    values = [float(v) for v in range(1, 101)]
    camp.write_text(f'[campaign]\ntemplate = "s.toml"\n[sweep]\n"drum.omega_rpm" = {values}\n'
                    f'"drum.gap_mm" = {values}\n"beads.diameter_mm" = {values}\n')
    t0 = time.perf_counter()
    assert main(["batch", str(camp), "--out-dir", str(tmp_path / "out")]) == 2
    assert time.perf_counter() - t0 < 5
    line = error_line(capsys)
    assert "1000000" in line and str(MAX_SCENES) in line


def test_the_scene_limit_and_duplicate_scenes(tmp_path):
    (tmp_path / "s.toml").write_text(SCENE_TOML)
    camp = tmp_path / "c.toml"
    camp.write_text('[campaign]\ntemplate = "s.toml"\n[sweep]\n"drum.omega_rpm" = [1.0, 2.0, 3.0]\n')
    assert len(jobs_from([camp], tmp_path, max_scenes=3)) == 3
    with pytest.raises(ConfigError, match="3 combinations.*more than the 2 scenes"):
        jobs_from([camp], tmp_path, max_scenes=2)
    # the same value written twice (3 and 3.0) is the same scene, under two names
    camp.write_text('[campaign]\ntemplate = "s.toml"\n[sweep]\n"drum.omega_rpm" = [3, 3.0]\n')
    with pytest.raises(ConfigError, match="same scene"):
        jobs_from([camp], tmp_path)


def test_the_duplicate_check_is_linear():
    """20 000 jobs are checked in a second or so (a pairwise check would take minutes)."""
    from pipeline.config.scene import scene_from_doc

    base = scene_from_doc({"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227},
                           "beads": {"diameter_mm": 3.0}})
    scenes = [dataclasses.replace(base, drum=dataclasses.replace(base.drum, omega_rpm=float(k)))
              for k in range(20_000)]
    jobs = [cp.Job(f"s{k}", {}, ".", "", f"s{k}.h5") for k in range(len(scenes))]
    t0 = time.perf_counter()
    cp.check_unique(jobs, scenes)
    assert time.perf_counter() - t0 < 10
    with pytest.raises(ConfigError, match="s0 and s20000"):
        cp.check_unique(jobs + [cp.Job("s20000", {}, ".", "", "x.h5")], scenes + [scenes[0]])


# -- signals ----------------------------------------------------------------------------------

def descendants(pid):
    """The pids of every process below ``pid`` (read from /proc)."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            parents[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out += kids
        todo += kids
    return out


def alive(pid):
    """A process that exists and is not a zombie waiting to be reaped."""
    try:
        state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def cmdline(pid):
    try:
        return open(f"/proc/{pid}/cmdline").read().replace("\0", " ")
    except OSError:
        return ""


@pytest.mark.skipif(not os.path.isdir("/proc") or not hasattr(os, "mkfifo"), reason="reads /proc, makes FIFOs")
def test_sigterm_to_a_batch_on_processes_stops_its_workers_and_leaves_no_temp_file(tmp_path):
    """The scenes' frames are FIFOs nobody writes to: each worker blocks opening them, as a worker
    busy with a long scene (or blocked on a pipe) would, until the batch stops it."""
    out = tmp_path / "out"
    lines = []
    for k in range(3):
        folder = tmp_path / f"blocked{k}"
        folder.mkdir()
        os.mkfifo(folder / "frames.tif")
        (folder / "scene.toml").write_text(SCENE_TOML.replace("nothing-here", "frames.tif"))
        lines.append(f'[[scenes]]\nconfig = "{folder.name}/scene.toml"\nname = "blocked{k}"\n')
    camp = tmp_path / "blocked.toml"
    camp.write_text("".join(lines))
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli.main", "batch", str(camp), "--out-dir", str(out),
                             "--workers", "2", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        workers = []
        while time.time() < deadline and len(workers) < 2 and proc.poll() is None:
            workers = [p for p in descendants(proc.pid) if "spawn_main" in cmdline(p)]
            time.sleep(0.05)
        assert len(workers) == 2, "the batch never started its two workers"
        time.sleep(1.5)  # they import the pipeline and block on their frames
        below = descendants(proc.pid)
        assert all(alive(p) for p in workers)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            for p in descendants(proc.pid):
                with contextlib.suppress(OSError):
                    os.kill(p, signal.SIGKILL)
    assert proc.returncode == 128 + signal.SIGTERM, (stdout, stderr)
    assert "Traceback" not in stderr and "interrupted (SIGTERM)" in stdout
    deadline = time.time() + 5
    while time.time() < deadline and any(alive(p) for p in below):
        time.sleep(0.1)
    assert not [p for p in below if alive(p)], [cmdline(p) for p in below if alive(p)]
    assert not dot_files(out) and not list(out.glob("*.h5"))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_stop_run_and_leave_no_temp_file(movie, tmp_path, monkeypatch, capsys, sig):
    from pipeline.run import scene_runner

    if signal.getsignal(sig) == signal.SIG_IGN:
        pytest.skip(f"{signal.Signals(sig).name} is ignored here (nohup), as drumflow leaves it")
    seen = []

    def stopped_mid_analysis(*args, **kwargs):
        seen.extend(p.name for p in tmp_path.iterdir())
        os.kill(os.getpid(), sig)
        time.sleep(30)
        raise AssertionError("the signal did not stop the run")

    monkeypatch.setattr(scene_runner, "analyse_into", stopped_mid_analysis)
    before = signal.getsignal(sig)
    assert main(["run", str(movie), "--out", str(tmp_path / "x.h5"), "-q"]) == 128 + sig
    assert [n for n in seen if n.startswith(".")], "no temporary file when the signal came"
    assert list(tmp_path.iterdir()) == []
    assert f"interrupted ({signal.Signals(sig).name})" in error_line(capsys)
    assert signal.getsignal(sig) == before


# -- dask ---------------------------------------------------------------------------------------

def test_a_scheduler_with_a_bad_address_is_one_line(tmp_path, drumflow_command):
    (tmp_path / "s.toml").write_text(SCENE_TOML)
    done = drumflow_command("batch", tmp_path / "s.toml", "--out-dir", tmp_path / "out", "--scheduler", "garbage://x")
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "garbage://x" in lines[0] and "Traceback" not in done.stderr


@pytest.mark.parametrize("flags, words", [
    (["--tls-cert", "c.pem"], "for a dask scheduler"),
    (["--scheduler", "tls://127.0.0.1:1", "--tls-key", "k.pem"], "--tls-ca-file"),
    (["--scheduler", "tls://127.0.0.1:1", "--tls-ca-file", "missing.pem"], "missing.pem: file not found"),
    (["--scheduler", "tcp://127.0.0.1:1", "--timeout", "-1"], "--timeout"),
])
def test_bad_dask_options_are_one_line(tmp_path, capsys, flags, words):
    (tmp_path / "s.toml").write_text(SCENE_TOML)
    assert main(["batch", str(tmp_path / "s.toml"), "--out-dir", str(tmp_path / "out"), *flags]) == 2
    assert words in error_line(capsys)


def test_dask_with_no_worker_gives_up_after_the_timeout(movie, tmp_path, dask_cluster, drumflow_command):
    cluster = dask_cluster(workers=0)
    t0 = time.monotonic()
    done = drumflow_command("batch", movie, "--out-dir", tmp_path / "out", "--scheduler", cluster.address,
                            "--timeout", "1", "-q")
    elapsed = time.monotonic() - t0
    assert done.returncode == 1 and elapsed < 30, done.stderr
    assert "failed   scene" in done.stdout and "no worker for 1 s" in done.stdout
    assert not list((tmp_path / "out").iterdir())


def test_a_scheduler_lost_mid_campaign_fails_the_scenes_not_done_and_keeps_the_rest(movie, tmp_path, dask_cluster):
    out = tmp_path / "out"
    camp = sweep_file(tmp_path / "four.toml", movie, (6, 8, 10, 12))
    cluster = dask_cluster(workers=1)
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli.main", "batch", str(camp), "--out-dir", str(out),
                             "--scheduler", cluster.address, "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list(out.glob("*.h5")) and proc.poll() is None:
            time.sleep(0.01)
        cluster.kill_scheduler()
        text, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, (text, err)
    assert "Traceback" not in err and "Traceback" not in text
    assert "connection to the dask scheduler was lost" in text
    done = list(out.glob("*.h5"))
    assert 1 <= len(done) < 4 and f"{len(done)} done, 0 skipped, {4 - len(done)} failed" in text
    for path in done:
        with h5py.File(path) as f:
            assert "slice" in f and f.attrs["inputs_hash"]
    assert not dot_files(out)


def self_signed_certificate(tmp_path):
    openssl = shutil.which("openssl")
    if openssl is None:
        pytest.skip("needs openssl to make a certificate")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run([openssl, "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert),
                    "-days", "1", "-subj", "/CN=dask-internal"], check=True, capture_output=True)
    return cert, key


def test_a_tls_scheduler_takes_the_client_certificates(movie, tmp_path, dask_cluster, drumflow_command):
    cert, key = self_signed_certificate(tmp_path)
    out = tmp_path / "out"
    cluster = dask_cluster(workers=1, tls=(cert, key))
    assert cluster.address.startswith("tls://")
    refused = drumflow_command("batch", movie, "--out-dir", out, "--scheduler", cluster.address, "-q")
    lines = refused.stderr.strip().splitlines()
    assert refused.returncode == 2 and len(lines) == 1 and cluster.address in lines[0], refused.stderr
    done = drumflow_command("batch", movie, "--out-dir", out, "--scheduler", cluster.address, "--tls-ca-file", cert,
                            "--tls-cert", cert, "--tls-key", key, "-q")
    assert done.returncode == 0 and "1 done" in done.stdout, done.stderr
    with h5py.File(out / "scene.h5") as f:
        assert "slice" in f


# -- results checked before they are written --------------------------------------------------

@pytest.fixture(scope="module")
def good_result(movie, tmp_path_factory):
    job = jobs_from([movie], tmp_path_factory.mktemp("good"))[0]
    job = dataclasses.replace(job, inputs=cp.inputs_hash(job.scene()))
    status, data, reason = cp.compute(job)
    assert status == "done", reason
    return data


def edited(data, edit):
    buf = io.BytesIO(data)
    with h5py.File(buf, "r+") as f:
        edit(f)
    return buf.getvalue()


DAMAGES = {
    "garbage": lambda d: b"this is not HDF5",
    "truncated": lambda d: d[: len(d) // 2],
    "another config": lambda d: edited(d, lambda f: f.attrs.__setitem__("config_hash", "0" * 16)),
    "other frames": lambda d: edited(d, lambda f: f.attrs.__setitem__("inputs_hash", "0" * 16)),
    "another format version": lambda d: edited(d, lambda f: f.attrs.__setitem__("format_version", "99")),
    "no /slice": lambda d: edited(d, lambda f: f.__delitem__("slice")),
    "nothing": lambda d: None,
}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_result_that_does_not_verify_is_a_failed_scene_and_is_not_written(movie, good_result, tmp_path,
                                                                           monkeypatch, damage):
    payload = DAMAGES[damage](good_result)
    monkeypatch.setattr(cp, "compute", lambda job: ("done", payload, ""))
    outcomes = run_batch(jobs_from([movie], tmp_path / "out"))
    assert [o.status for o in outcomes] == ["failed"]
    assert outcomes[0].reason.startswith("not written: ")
    assert not list((tmp_path / "out").iterdir())


def test_the_dask_path_checks_the_result_too(movie, good_result, tmp_path, dask_cluster):
    """The worker computes a result of another config: the batch's check refuses it. The worker
    gets that ``compute`` from a preload, since the batch sends ``campaign.compute`` by name."""
    payload = tmp_path / "payload.h5"
    payload.write_bytes(DAMAGES["another config"](good_result))
    preload = tmp_path / "another_config.py"
    preload.write_text("from pathlib import Path\n\nimport pipeline.run.campaign as cp\n\n"
                       f"PAYLOAD = Path({str(payload)!r}).read_bytes()\n"
                       "cp.compute = lambda job: ('done', PAYLOAD, '')\n")
    cluster = dask_cluster(workers=1, preload=preload)
    outcomes = run_batch(jobs_from([movie], tmp_path / "out"), scheduler=cluster.address)
    assert [o.status for o in outcomes] == ["failed"] and "config_hash" in outcomes[0].reason
    assert not list((tmp_path / "out").iterdir())


# -- failures: one scene, or the whole folder --------------------------------------------------

def test_a_full_disk_stops_the_batch_in_one_line(movie, tmp_path, monkeypatch, capsys):
    def full(path, data):
        with open(path, "wb") as fh:
            fh.write(data[:100])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(cp, "_write_bytes", full)
    out = tmp_path / "out"
    camp = sweep_file(tmp_path / "two.toml", movie, (8, 10))
    assert main(["batch", str(camp), "--out-dir", str(out), "-q"]) == 2
    line = error_line(capsys)
    assert "No space left on device" in line and "the batch stops" in line
    assert not list(out.iterdir())


def test_a_scene_with_corrupt_frames_fails_and_the_others_are_done(movie, tmp_path, capsys):
    bad = tmp_path / "corrupt"
    shutil.copytree(movie.parent, bad)
    frames = sorted((bad / "frames").iterdir())
    frames[len(frames) // 2].write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    camp = tmp_path / "mixed.toml"
    camp.write_text(f'[[scenes]]\nconfig = "{movie.as_posix()}"\nname = "good-a"\n'
                    f'[[scenes]]\nconfig = "{(bad / "scene.toml").as_posix()}"\nname = "corrupt"\n'
                    f'[[scenes]]\nconfig = "{movie.as_posix()}"\nname = "good-b"\nset = ["track.window=8"]\n')
    out = tmp_path / "out"
    assert main(["batch", str(camp), "--out-dir", str(out), "-q"]) == 1
    text = capsys.readouterr().out
    assert "done     good-a" in text and "done     good-b" in text and "2 done, 0 skipped, 1 failed" in text
    failed = [ln for ln in text.splitlines() if ln.startswith("failed")]
    assert len(failed) == 1 and failed[0].startswith("failed   corrupt: ")
    assert sorted(p.name for p in out.iterdir()) == ["good-a.h5", "good-b.h5"]
