"""Sweeps on real Dask processes: a scheduler and two workers in another folder, a worker killed, Ctrl-C and --resume.

Every process is started with a timeout and stopped in a ``finally``; the
scheduler picks a free port itself (``--port 0``) and writes its address to a
file. One local-cluster sweep is the reference the others must equal, to the
byte of their ``sweep.json``.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed", reason="dask[distributed] runs the sweeps")

from stlqp.cli import main
from stlqp.sweep import run_sweep
from stlqp.sweep_chunk import ChunkJob, SpecContent
from stlqp.sweep_dask import run_chunks

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "examples" / "scenario2.toml"
DASK = Path(sys.executable).with_name("dask")
TIMEOUT = 60.0
SAMPLES = 30  # ten chunks of 3, 0.2-0.4 s each at dt = 0.05: a sweep lasts long enough to be interrupted
SETTINGS = dict(outside=["S1"], box=([-10.0, -10.0], [30.0, 20.0]), seed=3, dt=0.05, chunk_size=3)
CLI_SETTINGS = ["--outside", "S1", "--box", "-10,30,-10,20", "--seed", "3", "--dt", "0.05", "--chunk-size", "3"]


@contextmanager
def _inside(folder: Path) -> Iterator[None]:
    before = os.getcwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(before)


def _wait(condition, what: str) -> None:
    deadline = time.monotonic() + TIMEOUT
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"waited {TIMEOUT} s for {what}")
        time.sleep(0.05)


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)


@pytest.fixture(scope="module")
def client_folder(tmp_path_factory) -> Path:
    """Where the client runs: the spec is ``mission.toml`` here, and only here."""
    folder = tmp_path_factory.mktemp("client")
    shutil.copy(SCENARIO, folder / "mission.toml")
    return folder


@pytest.fixture(scope="module")
def reference(client_folder):
    """The sweep on a local cluster: what every other way of running it must give."""
    with _inside(client_folder):
        return run_sweep("mission.toml", SAMPLES, workers=2, **SETTINGS)


@dataclass
class Cluster:
    address: str
    folder: Path
    workers: list[subprocess.Popen]


def _scheduler_address(path: Path) -> str | None:
    try:
        return json.loads(path.read_text())["address"]
    except (OSError, ValueError, KeyError):
        return None  # not written yet, or half written


@pytest.fixture(scope="module")
def cluster(tmp_path_factory) -> Iterator[Cluster]:
    """``dask scheduler`` and two ``dask worker`` processes on the loopback address, in a folder without the spec."""
    if not DASK.exists():
        pytest.skip(f"no dask command beside {sys.executable}")
    from distributed import Client

    folder = tmp_path_factory.mktemp("cluster")
    scheduler_file = folder / "scheduler.json"
    processes: list[subprocess.Popen] = []

    def start(args: list[str], log: str) -> subprocess.Popen:
        with open(folder / log, "w") as out:
            process = subprocess.Popen([str(DASK), *args], cwd=folder, stdout=out, stderr=subprocess.STDOUT)
        processes.append(process)
        return process

    try:
        start(
            [
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(scheduler_file),
            ],
            "scheduler.log",
        )
        _wait(lambda: _scheduler_address(scheduler_file) is not None, "the scheduler's address")
        address = _scheduler_address(scheduler_file)
        assert address is not None and address.startswith("tcp://127.0.0.1:")
        common = ["--scheduler-file", str(scheduler_file), "--nthreads", "1", "--no-nanny", "--no-dashboard"]
        workers = [
            start(
                ["worker", *common, "--host", "127.0.0.1", "--name", f"w{i}", "--local-directory", f"w{i}"], f"w{i}.log"
            )
            for i in range(2)
        ]
        with Client(address, timeout=TIMEOUT) as client:
            client.wait_for_workers(2, timeout=TIMEOUT)
        yield Cluster(address, folder, workers)
    finally:
        for process in reversed(processes):
            _stop(process)


def _same(a, b) -> bool:
    return json.dumps(a.to_dict()) == json.dumps(b.to_dict())


def test_a_real_scheduler_and_two_workers_in_another_folder_give_the_local_report(cluster, client_folder, reference):
    # the client names the spec by a path relative to its own folder; the workers run elsewhere
    assert not (cluster.folder / "mission.toml").exists()
    with _inside(client_folder):
        remote = run_sweep("mission.toml", SAMPLES, scheduler=cluster.address, **SETTINGS)
    assert _same(remote, reference)
    assert [r.index for r in remote.records] == list(range(SAMPLES)) and remote.failed == 0


def test_a_chunk_that_fails_as_a_whole_records_every_start_with_its_message(cluster):
    good = SpecContent.read(SCENARIO)
    broken = SpecContent("gone.toml", {"name": "no system"}, "gone")  # the worker's spec reader refuses it
    starts = np.array([[-5.0, -5.0], [0.0, -8.0]])
    jobs = [ChunkJob(0, good, 0.1, 0, 0, starts), ChunkJob(1, broken, 0.1, 0, 2, starts)]
    seen: dict[int, tuple] = {}
    run_chunks(
        jobs,
        lambda job, records, evaluated: seen.setdefault(job.chunk, (records, evaluated)),
        scheduler=cluster.address,
    )
    (ok, ok_evaluated), (bad, bad_evaluated) = seen[0], seen[1]
    assert ok_evaluated and [r.failed for r in ok] == [False, False] and all(r.satisfied for r in ok)
    assert not bad_evaluated and [r.index for r in bad] == [2, 3]
    assert all(r.failed and not r.satisfied and r.robustness == -np.inf for r in bad)
    assert bad[0].error.startswith("SpecError: gone.toml: system: ")


def test_a_worker_killed_in_the_middle_of_a_sweep_loses_nothing(cluster, client_folder, reference, tmp_path):
    victim = cluster.workers[1]
    finished_after_the_kill = []

    def kill_at_the_first_chunk(done: int, total: int) -> None:
        if victim.poll() is None:
            os.kill(victim.pid, signal.SIGKILL)
            victim.wait(TIMEOUT)
        else:
            finished_after_the_kill.append(done)

    with _inside(client_folder):
        report = run_sweep(
            "mission.toml",
            SAMPLES,
            scheduler=cluster.address,
            progress=kill_at_the_first_chunk,
            out=tmp_path,
            **SETTINGS,
        )
    assert victim.returncode == -signal.SIGKILL
    assert len(finished_after_the_kill) == SAMPLES // 3 - 1  # the other nine chunks came back after the kill
    assert _same(report, reference)
    lines = [json.loads(line) for line in (tmp_path / "sweep-records.jsonl").read_text().splitlines()]
    assert sorted(line["index"] for line in lines) == list(range(SAMPLES))  # none missing, none twice


def test_ctrl_c_keeps_the_chunks_done_and_resume_computes_only_the_rest(cluster, client_folder, reference, tmp_path):
    out = tmp_path / "sweep"
    records = out / "sweep-records.jsonl"
    command = [sys.executable, "-m", "stlqp.cli", "sweep", "mission.toml", "--samples", str(SAMPLES), *CLI_SETTINGS]
    command += ["--workers", "1", "--out", str(out)]
    # a session of its own, so that SIGINT goes to its whole process group, as Ctrl-C at a terminal does
    process = subprocess.Popen(
        command, cwd=client_folder, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        _wait(lambda: records.exists() and records.read_text().count("\n") >= 3, "the first chunk's records")
        os.killpg(process.pid, signal.SIGINT)
        stdout, stderr = process.communicate(timeout=TIMEOUT)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(10)
    assert process.returncode == 130
    message = stderr.strip().splitlines()
    assert len(message) == 1 and message[0].startswith("stlqp: sweep interrupted: "), stderr
    kept = int(message[0].split(": ")[2].split()[0])
    assert 1 <= kept < SAMPLES // 3 and f"of {SAMPLES // 3} chunks kept in {records}" in message[0]
    assert records.read_text().count("\n") == 3 * kept
    kept_lines = records.read_text().splitlines()

    with _inside(client_folder):
        # resumed on the running cluster (no local one to start): the rest, and the same report
        resume = ["--out", str(out), "--resume", "--scheduler", cluster.address]
        code = main(["sweep", "mission.toml", "--samples", str(SAMPLES), *CLI_SETTINGS, *resume])
    assert code in (0, 1)
    assert json.loads((out / "sweep.json").read_text()) == json.loads(json.dumps(reference.to_dict()))
    lines = records.read_text().splitlines()
    assert lines[: len(kept_lines)] == kept_lines  # the kept chunks were not computed again
    assert sorted(json.loads(line)["index"] for line in lines) == list(range(SAMPLES))
