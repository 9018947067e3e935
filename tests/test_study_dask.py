"""coop_study on Dask distributed for real (issue 15): a `dask scheduler` and two
`dask worker` processes on localhost, started from the venv as separate OS processes;
one worker is killed (SIGKILL) while it runs a task (here of two cases); the study
completes with every case exactly once and the rows of the local engine, bit for bit,
for the same seed."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from coop_bringup import study_engine
from coop_bringup.study import StudyOptions, run_study

DASK = Path(sys.executable).with_name("dask")
CASES = 16
LAWS = ("joint_space", "object_space")
STUDY = """
model:
  object.radius: {plant: {distribution: uniform, low: 0.095, high: 0.11}, belief: base}
sensors:
  encoder_noise: 1.0e-5
  ft_force_noise: 0.5
actuation:
  delay_periods: {distribution: uniform, low: 0, high: 1}
  viscous_friction: {distribution: uniform, low: 0.0, high: 0.5, shared: true}
"""

pytestmark = pytest.mark.skipif(not DASK.exists(), reason="the venv has no dask command")


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture
def cluster(tmp_path):
    """(address, {worker pid: Popen}) of a scheduler and two workers, each its own
    process group; all killed at the end, whatever happened."""
    processes: list[subprocess.Popen] = []
    log = (tmp_path / "dask.log").open("w")

    def start(*args: str) -> subprocess.Popen:
        process = subprocess.Popen([str(DASK), *args], stdout=log, stderr=subprocess.STDOUT,
                                   cwd=tmp_path, start_new_session=True)
        processes.append(process)
        return process

    try:
        port = _free_port()
        address = f"tcp://127.0.0.1:{port}"
        start("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard")
        workers = {}
        for name in ("w1", "w2"):
            worker = start("worker", address, "--name", name, "--nthreads", "1", "--no-nanny",
                           "--no-dashboard", "--host", "127.0.0.1")
            workers[worker.pid] = worker
        from distributed import Client
        deadline = time.monotonic() + 90.0
        client = None
        while client is None:
            try:
                client = Client(address, timeout=5)
            except OSError:
                assert time.monotonic() < deadline, (tmp_path / "dask.log").read_text()
                time.sleep(0.2)
        try:
            client.wait_for_workers(2, timeout=90)
        finally:
            client.close()
        yield address, workers
    finally:
        for process in processes:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
            process.wait()
        log.close()


def _options(spec: Path, **changes) -> StudyOptions:
    values = dict(study_file=spec, cases=CASES, laws=LAWS, duration=0.5, seed=15, jobs=2)
    values.update(changes)
    return StudyOptions(**values)


def test_a_task_is_a_few_cases_and_every_worker_gets_many_tasks():
    assert [study_engine.cases_per_task(n, 2) for n in (1, 16, 31, 32, 64, 96, 1024, 10**6)] == \
        [1, 1, 1, 1, 2, 3, 8, 8]
    assert study_engine.cases_per_task(1024, 0) == study_engine.cases_per_task(1024, 1) == 8
    assert study_engine.cases_per_task(1024, 64) == 1


def test_a_study_survives_a_killed_worker_and_gives_the_local_engines_rows(cluster, tmp_path,
                                                                             monkeypatch):
    address, workers = cluster
    monkeypatch.setattr(study_engine, "TASKS_PER_WORKER", CASES // 4)     # tasks of 2 cases
    assert study_engine.cases_per_task(CASES, 2) == 2
    spec = tmp_path / "study.yaml"
    spec.write_text(STUDY)
    from distributed import Client
    observer = Client(address, timeout=10)
    pid_of = observer.run(os.getpid)          # {worker address: its process id}
    assert set(pid_of.values()) == set(workers)
    killed = {}

    def kill_a_busy_worker(done: int, total: int) -> None:
        if killed or done < 3:
            return
        for worker_address, keys in observer.processing().items():
            pid = pid_of.get(worker_address)
            if keys and pid in workers:
                os.kill(pid, signal.SIGKILL)
                workers[pid].wait()
                killed.update(pid=pid, keys=list(keys), done=done)
                return

    try:
        on_dask = run_study(_options(spec, engine="dask", scheduler=address), tmp_path / "dask",
                            progress=False, plots=False, on_result=kill_a_busy_worker)
    finally:
        observer.close()
    assert killed and killed["done"] < CASES, "no worker was running a case mid-study"
    assert sorted((r["case"], r["law"]) for r in on_dask.rows) == \
        sorted((c, law) for c in range(CASES) for law in LAWS)      # every case exactly once
    assert not any(r["status"] == "error" for r in on_dask.rows)
    assert on_dask.computed == CASES
    journal = [json.loads(p.read_text()) for p in (tmp_path / "dask" / "cases").glob("*/*.json")]
    assert sorted(doc["index"] for doc in journal) == list(range(CASES))
    pids = {int(doc["worker"].rsplit(":", 1)[1]) for doc in journal}
    # the cluster's workers ran them (the killed one may not have finished any: a cold
    # numba cache can keep its first case compiling until it is killed)
    assert pids <= set(workers)
    # the cases the killed worker held (a task: two cases from the one in its key) were
    # run again, on the other one
    lost = {int(key.rsplit("-", 1)[1]) + i for key in killed["keys"] for i in range(2)}
    by_index = {doc["index"]: doc for doc in journal}
    assert all(int(by_index[i]["worker"].rsplit(":", 1)[1]) != killed["pid"] for i in lost)

    local = run_study(_options(spec), tmp_path / "local", progress=False, plots=False)
    assert local.rows == on_dask.rows
    dask_table = pq.read_table(tmp_path / "dask" / "results.parquet")
    local_table = pq.read_table(tmp_path / "local" / "results.parquet")
    assert dask_table.equals(local_table, check_metadata=True)
