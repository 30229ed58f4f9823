"""Dask as the execution engine: a real ``dask scheduler`` and two ``dask worker`` processes on
127.0.0.1; ``--cluster`` gives what ``--jobs 1`` gives, byte for byte, a worker lost in the middle of
the run changes nothing, and an unreachable scheduler is one line."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from helpers import ROBOT
from iscr_fusion.cli import main
from iscr_fusion.parallel import Engine, run_tasks

pytestmark = pytest.mark.slow

DASK = Path(sys.executable).with_name("dask")
N_RECORDINGS = 6


def tree_bytes(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` by its relative path."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


class Cluster:
    """A scheduler and its workers as separate processes (each worker without a nanny, so killing
    its process loses the worker and its running task)."""

    def __init__(self, root: Path, workers: int = 2) -> None:
        self.file = root / "scheduler.json"
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
        self.scheduler = subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                           "--no-dashboard", "--scheduler-file", str(self.file)], **quiet)
        deadline = time.monotonic() + 120
        while not self.file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        self.workers = [subprocess.Popen([str(DASK), "worker", "--scheduler-file", str(self.file), "--nthreads", "1",
                                          "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"], **quiet)
                        for _ in range(workers)]
        from distributed import Client
        self.client = Client(scheduler_file=str(self.file), timeout=60)
        self.client.wait_for_workers(workers, timeout=120)

    def close(self) -> None:
        self.client.close()
        for p in [*self.workers, self.scheduler]:
            p.terminate()
        for p in [*self.workers, self.scheduler]:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    yield c
    c.close()


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    d = tmp_path_factory.mktemp("recs")
    for i in range(N_RECORDINGS):
        assert main(["simulate", "--robot", ROBOT, "--out", str(d / f"r{i}"), "--duration", "1", "--rate", "20",
                     "--seed", str(i), "--quiet"]) == 0
    return d


def smooth(recs: Path, out: Path, *engine: str) -> int:
    return main(["smooth", *(str(recs / f"r{i}") for i in range(N_RECORDINGS)), "--robot", ROBOT,
                 "--out-dir", str(out), "--quiet", *engine])


def test_smooth_on_the_cluster_equals_one_at_a_time(cluster, recs, tmp_path, capsys):
    assert smooth(recs, tmp_path / "one", "--jobs", "1") == 0
    assert smooth(recs, tmp_path / "cluster", "--cluster", str(cluster.file)) == 0
    out = capsys.readouterr().out
    assert f"{N_RECORDINGS} of {N_RECORDINGS} inputs done" in out and "cluster" in out
    one = tree_bytes(tmp_path / "one")
    assert one and one == tree_bytes(tmp_path / "cluster")
    assert sorted(p.name for p in (tmp_path / "cluster").iterdir()) == [f"r{i}" for i in range(N_RECORDINGS)]


def test_simulate_seeds_on_the_cluster_equals_one_at_a_time(cluster, tmp_path):
    base = ["simulate", "--robot", ROBOT, "--duration", "0.5", "--rate", "10", "--seeds", "3..5", "--quiet"]
    assert main([*base, "--out", str(tmp_path / "one")]) == 0
    assert main([*base, "--out", str(tmp_path / "cl"), "--cluster", str(cluster.file)]) == 0
    one = tree_bytes(tmp_path / "one")
    assert sorted({k.split(os.sep)[0] for k in one}) == ["seed3", "seed4", "seed5"]
    assert one == tree_bytes(tmp_path / "cl")


def _slow_square(x: int) -> int:
    time.sleep(1.5)
    return x * x


def test_a_worker_lost_in_the_middle_of_the_run_changes_nothing(tmp_path, recs):
    """One of two workers is killed while it runs a task: the scheduler runs that task again on the
    other worker, the run completes with the same results, nothing is written twice."""
    c = Cluster(tmp_path, workers=2)
    try:
        killed: list[int] = []

        def kill_a_busy_worker() -> None:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                busy = [w for w, keys in c.client.processing().items() if keys]
                if busy:
                    pid = c.client.run(os.getpid, workers=[busy[0]])[busy[0]]  # runs beside the task
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    return
                time.sleep(0.05)

        t = threading.Thread(target=kill_a_busy_worker)
        t.start()
        got = run_tasks(_slow_square, [(i,) for i in range(6)], Engine(cluster=str(c.file)))
        t.join()
        assert killed and got == [i * i for i in range(6)]

        # the same through the command: smooth of six recordings while a worker dies
        assert smooth(recs, tmp_path / "one", "--jobs", "1") == 0
        c.workers.append(subprocess.Popen([str(DASK), "worker", "--scheduler-file", str(c.file), "--nthreads", "1",
                                           "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                          env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))))
        c.client.wait_for_workers(2, timeout=120)
        killed.clear()
        t = threading.Thread(target=kill_a_busy_worker)
        t.start()
        assert smooth(recs, tmp_path / "cl", "--cluster", str(c.file)) == 0
        t.join()
        assert killed
        assert tree_bytes(tmp_path / "one") == tree_bytes(tmp_path / "cl")
        assert not [p for p in (tmp_path / "cl").iterdir() if p.name.startswith(".")]
    finally:
        c.close()


def test_an_unreachable_scheduler_is_one_line(recs, tmp_path):
    """Nothing listens on the port: one line, exit 2, within the connect timeout; nothing written."""
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "iscr_fusion", "smooth", str(recs / "r0"), str(recs / "r1"), "--robot",
                        ROBOT, "--out-dir", str(tmp_path / "o"), "--quiet", "--cluster", "tcp://127.0.0.1:9"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in p.stderr
    assert time.monotonic() - t0 < 60
    assert not (tmp_path / "o").exists()
    missing = subprocess.run([sys.executable, "-m", "iscr_fusion", "smooth", str(recs / "r0"), str(recs / "r1"),
                              "--robot", ROBOT, "--out-dir", str(tmp_path / "o"), "--quiet", "--cluster",
                              str(tmp_path / "nope.json")], capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2 and missing.stderr.count("\n") == 1 and "scheduler file" in missing.stderr


def test_design_on_the_cluster_equals_in_process(cluster, tmp_path):
    """design's optimiser starts on the cluster: the same designed description, byte for byte
    after its provenance line (which names the output)."""
    base = ["design", "--robot", ROBOT, "--strings", "5", "--shapes", "3", "--starts", "3", "--quiet"]
    assert main([*base, "--out", str(tmp_path / "one.yaml")]) == 0
    assert main([*base, "--out", str(tmp_path / "cl.yaml"), "--cluster", str(cluster.file)]) == 0
    one, cl = ((tmp_path / f"{n}.yaml").read_text().split("\n", 1)[1] for n in ("one", "cl"))
    assert one == cl
    assert (tmp_path / "one_tip_std.png").exists() and (tmp_path / "cl_tip_std.png").exists()


def _running(pid: str) -> bool:
    """Whether the process is alive (an exited one waiting to be reaped -- pytest is the subreaper of
    the processes the tests start, tests/children.py -- is not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def test_ctrl_c_cancels_the_run_and_leaves_nothing(recs, tmp_path):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) once the first task is
    done: the run's tasks are cancelled, the workers stop, one line, nothing written."""
    inputs = []
    for k in range(4):  # 24 tasks: many are still to run when the first is done, however fast the machine
        for i in range(N_RECORDINGS):
            inputs.append(tmp_path / "in" / f"c{k}_{i}")
            shutil.copytree(recs / f"r{i}", inputs[-1])
    p = subprocess.Popen([sys.executable, "-m", "iscr_fusion", "smooth", *map(str, inputs),
                          "--robot", ROBOT, "--out-dir", str(tmp_path / "o"), "--jobs", "2"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    assert p.stderr is not None
    seen = []
    for line in p.stderr:
        seen.append(line)
        if line.startswith(f"[1/{len(inputs)}]"):
            os.killpg(p.pid, signal.SIGINT)
            break
    err = "".join(seen) + p.stderr.read()
    assert p.wait(timeout=120) == 130, err
    assert "Traceback" not in err and err.rstrip().endswith("interrupted; nothing written"), err
    assert not (tmp_path / "o").exists()
    deadline = time.monotonic() + 30  # the workers are stopped by the command; give them time to exit
    while True:
        left = [q for q in subprocess.run(["pgrep", "-g", str(p.pid)], capture_output=True, text=True).stdout.split()
                if _running(q)]
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert left == [], left  # no worker outlives the run
