"""Fixtures of the run tests: a dask cluster in processes of its own, and drumflow run as a command.

The dask tests never run a scheduler or a worker inside pytest's process: an in-process cluster
shares its event loop machinery with the batch's client, and closing one (which has no time limit)
can hang the whole test session. Here every dask process is a child that the fixture kills, and a
command that hangs fails its test after ``timeout`` seconds.
"""
import contextlib
import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field

import pytest


@dataclass
class DaskCluster:
    """A scheduler (and its workers) started as ``python -m distributed.cli.dask_*`` children."""

    address: str
    scheduler: subprocess.Popen
    workers: list = field(default_factory=list)

    def kill_scheduler(self) -> None:
        """Stop the scheduler at once, as a lost machine would."""
        self.scheduler.send_signal(signal.SIGKILL)
        self.scheduler.wait(10)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.fixture
def dask_cluster(tmp_path):
    """``dask_cluster(workers=1, tls=None, preload=None) -> DaskCluster``.

    ``tls`` is ``(cert, key)`` of a self-signed certificate that is its own CA; ``preload`` a Python
    file each worker runs at start (``dask worker --preload``)."""
    procs: list[subprocess.Popen] = []

    def start(workers: int = 1, tls=None, preload=None) -> DaskCluster:
        sched_file = tmp_path / f"scheduler-{len(procs)}.json"
        security = ["--protocol", "tls", "--tls-ca-file", str(tls[0]), "--tls-cert", str(tls[0]),
                    "--tls-key", str(tls[1])] if tls else []
        scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                      "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file), *security],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(scheduler)
        deadline = time.monotonic() + 60
        address = None
        while address is None:
            with contextlib.suppress(OSError, ValueError, KeyError):  # not there yet, or half written
                address = json.loads(sched_file.read_text())["address"]
            if address is None and (scheduler.poll() is not None or time.monotonic() > deadline):
                raise RuntimeError("the dask scheduler did not start")
            time.sleep(0.05)
        cluster = DaskCluster(address, scheduler)
        for k in range(workers):
            extra = ["--preload", str(preload)] if preload else []
            worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                       "--no-nanny", "--no-dashboard", "--name", f"w{k}", *security, *extra],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            procs.append(worker)
            cluster.workers.append(worker)
        return cluster

    yield start
    for proc in reversed(procs):
        with contextlib.suppress(OSError):
            _stop(proc)


@pytest.fixture
def drumflow_command():
    """``drumflow_command(*args, timeout=180) -> CompletedProcess``: the ``drumflow`` command in a
    process of its own (text stdout and stderr); a run that outlives ``timeout`` fails the test."""

    def run(*args, timeout: float = 180) -> subprocess.CompletedProcess:
        try:
            return subprocess.run([sys.executable, "-m", "pipeline.cli.main", *map(str, args)],
                                  capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"drumflow {' '.join(map(str, args))} did not end within {timeout:g} s")

    return run
