"""The Dask engine for real: a `dask scheduler` and two `dask worker` processes on 127.0.0.1.

A campaign through the cluster stores the same rows as the serial local engine (same draws,
same results whatever the engine or the number of workers), and a campaign that loses a worker
for good mid-way (worker and nanny SIGKILLed, nothing restarts it) still finishes with every
run stored exactly once and equal to the local reference. A worker with two threads gives the
same rows too (each thread loads its own FMU instances).
"""

from __future__ import annotations

import io
import math
import os
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from contextlib import closing, contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from distributed import (  # declared dependency: missing means fail, not skip
    Client,
    get_task_stream,
)
from waiting import DEADLINE_S, wait_until

from analysis.metrics import METRIC_NAMES
from analysis.traces import TRACES, read_traces
from orchestrator.campaign import CampaignSettings, run_campaign
from orchestrator.controllers import DEFAULT_CONTROLLERS
from orchestrator.store import COLUMNS, COST_METRICS

# The paper's two designs (HGO-FL Table 2 and the PID) keep the cluster tests' run counts small;
# the default comparison also holds the EHGO-FL design (tests/test_campaign.py covers it).
TWO = (DEFAULT_CONTROLLERS[0], DEFAULT_CONTROLLERS[-1])
TWO_TOML = "".join(f'[[campaign.controllers]]\nname = "{c.name}"\nkind = "{c.kind}"\n' for c in TWO)

DASK = Path(sys.executable).with_name("dask")
# The kill tests' campaign, 12 runs of about 0.4 s of a worker each (10 s of simulated time took 1.1 s):
# a kill after the first finished run still finds most of it out, on a loaded machine too, and the
# three tests share one serial local reference.
RUNS_KILLED, STOP_KILLED = 6, 4.0
# The run's costs are measurements, not results; every other column must be identical.
COMPARED = tuple(c for c in COLUMNS if c not in COST_METRICS)


@dataclass
class Cluster:
    address: str
    root: Path
    client: Client
    processes: dict = field(default_factory=dict)  # name -> Popen (its own process group)
    logs: dict = field(default_factory=dict)  # name -> log path

    def tail(self, name: str, lines: int = 30) -> str:
        text = self.logs[name].read_text(errors="replace").splitlines()
        return f"--- {name} log ---\n" + "\n".join(text[-lines:])

    def all_logs(self) -> str:
        return "\n".join(self.tail(name) for name in self.logs)

    def workers(self) -> dict[str, dict]:
        """Worker name -> scheduler info (address included)."""
        info = self.client.scheduler_info(n_workers=-1)["workers"]
        return {str(w["name"]): {**w, "address": address} for address, w in info.items()}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _kill_group(process: subprocess.Popen, timeout: float = 10.0) -> None:
    with suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGKILL)
    with suppress(subprocess.TimeoutExpired):
        process.wait(timeout=timeout)


def _wait_until(predicate, what: str, cluster: Cluster | None = None, interval: float = 0.1):
    """Poll until predicate() holds (a generous deadline: a loaded machine is slow, not wrong)."""
    return wait_until(predicate, what, interval=interval, details=lambda: cluster.all_logs() if cluster else "")


@contextmanager
def _dask_cluster(root: Path, workers: dict[str, int]):
    """A `dask scheduler` and one `dask worker` per name (with that many threads), loopback only;
    every process in its own group, all killed on the way out whatever happened."""
    assert DASK.exists(), f"{DASK} not found: dask[distributed] is a declared dependency"
    root.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    processes: dict[str, subprocess.Popen] = {}
    logs: dict[str, Path] = {}
    handles = []
    client = None
    # Scratch space in the test's folder; every listening socket (including the HTTP servers
    # that --no-dashboard still starts for /health) on the loopback interface.
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "DASK_TEMPORARY_DIRECTORY": str(root)}
    loopback = ["--host", "127.0.0.1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"]

    def start(name: str, argv: list[str]) -> None:
        logs[name] = root / f"{name}.log"
        handle = open(logs[name], "wb")  # noqa: SIM115  (the process writes to it; closed at teardown)
        handles.append(handle)
        processes[name] = subprocess.Popen(
            argv,
            stdout=handle,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=root,
            env=env,
            start_new_session=True,
        )

    try:
        start("scheduler", [str(DASK), "scheduler", "--port", str(port), *loopback])
        for name, threads in workers.items():
            start(
                name,
                [
                    str(DASK),
                    "worker",
                    address,
                    "--nthreads",
                    str(threads),
                    "--nworkers",
                    "1",
                    "--name",
                    name,
                    *loopback,
                    "--death-timeout",
                    "60",
                ],
            )
        cluster = Cluster(address, root, None, processes, logs)

        def alive():
            dead = [n for n, p in processes.items() if p.poll() is not None]
            assert not dead, f"{dead} exited during start-up\n{cluster.all_logs()}"

        deadline = time.monotonic() + DEADLINE_S
        while client is None:
            alive()
            assert time.monotonic() < deadline, f"no scheduler at {address}\n{cluster.all_logs()}"
            try:
                client = Client(address, timeout=5)
            except OSError:
                time.sleep(0.2)
        cluster.client = client
        _wait_until(
            lambda: alive() or len(cluster.workers()) == len(workers),
            f"{len(workers)} workers at the scheduler",
            cluster,
            interval=0.2,
        )
        assert sorted(cluster.workers()) == sorted(workers)
        yield cluster
    finally:
        if client is not None:
            with suppress(Exception):
                client.close(timeout=5)
        for name in (*workers, "scheduler"):
            if name in processes:
                _kill_group(processes[name])
        for handle in handles:
            handle.close()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory, fmu_dir):
    with _dask_cluster(tmp_path_factory.mktemp("cluster"), {"w1": 1, "w2": 1}) as two_workers:
        yield two_workers


def _rows(db: Path) -> list[dict]:
    with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as connection:
        cursor = connection.execute(f"SELECT {', '.join(COLUMNS)} FROM runs ORDER BY controller, run")
        return [dict(zip(COLUMNS, values, strict=True)) for values in cursor]


def _assert_same_rows(got: list[dict], want: list[dict], what: str) -> None:
    assert [(r["controller"], r["run"]) for r in got] == [(r["controller"], r["run"]) for r in want], what
    differences = []
    for mine, theirs in zip(got, want, strict=True):
        for column in COMPARED:
            a, b = mine[column], theirs[column]
            same = a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))
            if not same:
                differences.append(f"{mine['controller']} run {mine['run']} {column}: {a!r} != {b!r}")
    assert not differences, f"{what}: {len(differences)} differences, e.g.\n" + "\n".join(differences[:10])


_references: dict[str, list[dict]] = {}


def _local_reference(settings: CampaignSettings, out: Path, fmu_dir: Path) -> list[dict]:
    """The rows of the serial local engine on these settings (computed once per module)."""
    if settings.campaign_id not in _references:
        run_campaign(settings, out, fmu_dir=fmu_dir, workers=1, stream=io.StringIO())
        _references[settings.campaign_id] = _rows(out / "campaign.sqlite")
    return _references[settings.campaign_id]


def test_cluster_campaign_stores_the_rows_of_the_local_engine(cluster, fmu_dir, tmp_path):
    settings = CampaignSettings(controllers=TWO, runs=6, stop=2.0, batch=1)
    started = time.perf_counter()
    with get_task_stream(client=cluster.client) as stream:
        summary = run_campaign(
            settings, tmp_path / "dask", fmu_dir=fmu_dir, scheduler=cluster.address, stream=io.StringIO()
        )
    dask_time = time.perf_counter() - started
    got = _rows(tmp_path / "dask" / "campaign.sqlite")
    assert len(got) == 12 and all(r["status"] == "ok" for r in got), [(r["run"], r["reason"]) for r in got]
    assert all(r[m] is not None for r in got for m in ("rmse", "mae", "max_abs_e", "iae"))
    assert all(entry["runs"] == 6 and entry["failed"] == 0 for entry in summary["controllers"].values())
    assert sorted(read_traces(tmp_path / "dask")) == sorted((r["controller"], r["run"]) for r in got)
    # Every batch ran on a worker of the cluster, one task each. Which worker takes which batch is the
    # scheduler's choice: on a loaded machine one worker has been seen to take all 12 while the
    # other was slow to start, so spreading is not asserted here; the killed-worker tests below show
    # the batches moving to the other worker.
    names = {w["address"]: name for name, w in cluster.workers().items()}
    batches = [names.get(t["worker"], t["worker"]) for t in stream.data if str(t["key"]).startswith("run_batch")]
    assert len(batches) == 12 and set(batches) <= {"w1", "w2"}, batches

    want = _local_reference(settings, tmp_path / "local", fmu_dir)
    _assert_same_rows(got, want, f"Dask ({dask_time:.1f} s) vs serial local engine")


def test_a_worker_with_two_threads_stores_the_rows_of_the_local_engine(fmu_dir, tmp_path):
    settings = CampaignSettings(controllers=TWO, runs=6, stop=2.0, batch=1)  # test 1's settings: its local reference
    with _dask_cluster(tmp_path / "cluster", {"t1": 2}) as threaded:
        run_campaign(settings, tmp_path / "dask", fmu_dir=fmu_dir, scheduler=threaded.address, stream=io.StringIO())
    got = _rows(tmp_path / "dask" / "campaign.sqlite")
    want = _local_reference(settings, tmp_path / "local", fmu_dir)
    _assert_same_rows(got, want, "one Dask worker with two threads vs serial local engine")


def test_dask_batches_hold_two_runs_by_default(cluster, fmu_dir, tmp_path):
    """README: through a cluster the runs go in batches of 2 (one task per batch)."""
    settings = CampaignSettings(controllers=TWO, runs=4, stop=1.0)  # 8 runs, batch left at its default
    with get_task_stream(client=cluster.client) as stream:
        run_campaign(settings, tmp_path / "dask", fmu_dir=fmu_dir, scheduler=cluster.address, stream=io.StringIO())
    batches = [t for t in stream.data if str(t["key"]).startswith("run_batch")]
    assert len(batches) == 4, [t["key"] for t in stream.data]
    assert len(_rows(tmp_path / "dask" / "campaign.sqlite")) == 8


def test_a_cluster_campaign_stores_each_run_as_it_finishes(cluster, fmu_dir, tmp_path):
    """Each finished run reaches the store within about a flush of its batch's end on a worker, as
    on the local pool (a kill loses little finished work); the first flush once waited seconds for
    an import pyarrow made of pandas, while the runs finished meanwhile waited with it."""
    config = tmp_path / "campaign.toml"
    config.write_text("[campaign]\nruns = 4\nstop = 2.0\nbatch = 1\n" + TWO_TOML)
    db = tmp_path / "dask" / "campaign.sqlite"
    argv = [*_campaign_command(config, fmu_dir), "--scheduler", cluster.address, "--out", str(tmp_path / "dask")]
    stored_at: list[float] = []  # wall time at which the k-th row was first seen
    with get_task_stream(client=cluster.client) as stream:
        cli = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        try:
            while cli.poll() is None or len(stored_at) < _stored_runs(db):
                now, count = time.time(), _stored_runs(db)
                stored_at.extend([now] * (count - len(stored_at)))
                time.sleep(0.02)
        finally:
            _, stderr = cli.communicate(timeout=DEADLINE_S)
    assert cli.returncode == 0, stderr
    ends = sorted(max(s["stop"] for s in t["startstops"]) for t in stream.data if str(t["key"]).startswith("run_batch"))
    assert len(ends) == len(stored_at) == 8, (ends, stored_at)
    late = [round(stored - end, 2) for stored, end in zip(stored_at, ends, strict=True)]
    assert max(late) < 2.0, f"seconds from each run's end on a worker to its row in the store: {late}"


# This test leaves the module's cluster with one worker: keep it the last one of the module.
def test_campaign_survives_a_worker_killed_for_good_mid_campaign(cluster, fmu_dir, tmp_path):
    """SIGKILL one worker's whole process group (nanny and worker): it is really gone, nothing
    restarts it, and the scheduler must reschedule its in-flight batch on the surviving worker."""
    runs, controllers = RUNS_KILLED, 2
    total = runs * controllers
    config = tmp_path / "campaign.toml"  # runs long enough to kill a worker mid-campaign, even on a loaded machine
    config.write_text(f"[campaign]\nruns = {runs}\nstop = {STOP_KILLED}\nbatch = 1\n" + TWO_TOML)
    out = tmp_path / "dask"
    db = out / "campaign.sqlite"
    log = tmp_path / "cli.log"
    argv = [*_campaign_command(config, fmu_dir), "--scheduler", cluster.address, "--out", str(out)]

    started = time.perf_counter()
    with open(log, "wb") as handle:
        cli = subprocess.Popen(
            argv,
            stdout=handle,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=tmp_path,
            start_new_session=True,
        )
    stream = get_task_stream(client=cluster.client)
    stream.__enter__()
    try:
        finished = re.compile(r"campaign: ([1-9]\d*)/\d+ runs")  # the CLI's progress: rows wait for a flush

        def some_finished():
            assert cli.poll() is None, f"the campaign ended before the kill:\n{log.read_text()}"
            return finished.search(log.read_text()) is not None

        _wait_until(some_finished, "the first finished run", cluster, interval=0.05)
        # The victim: a worker the scheduler shows running a batch within 1 s (with one thread each
        # both are busy but between batches; on a loaded machine the snapshot can keep missing
        # them, and the campaign must not end meanwhile), else w2, busy all the same.
        processing: dict = {}
        deadline = time.perf_counter() + 1.0
        while not processing and time.perf_counter() < deadline and cli.poll() is None:
            processing = {address: keys for address, keys in cluster.client.processing().items() if keys}
            time.sleep(0.01)
        addresses = {name: w["address"] for name, w in cluster.workers().items()}
        victims = [name for name, address in addresses.items() if address in processing]
        victim = "w2" if "w2" in victims or not victims else victims[0]
        survivor = ({"w1", "w2"} - {victim}).pop()
        in_flight = set(processing.get(addresses[victim], ()))
        before_kill = max(int(k) for k in finished.findall(log.read_text()))  # runs finished
        os.killpg(cluster.processes[victim].pid, signal.SIGKILL)  # the nanny and its worker
        killed_at = time.perf_counter() - started
        cluster.processes[victim].wait(timeout=DEADLINE_S)
        assert 0 < before_kill < total, f"{before_kill} of {total} finished at the kill: too late to test anything"

        _wait_until(
            lambda: sorted(cluster.workers()) == [survivor],
            f"the scheduler to drop {victim} (and nothing to bring it back)",
            cluster,
        )
        # The serial local reference, on the core the killed worker left free.
        settings = CampaignSettings(controllers=TWO, runs=runs, stop=STOP_KILLED, batch=1)
        want = _local_reference(settings, tmp_path / "local", fmu_dir)
        try:
            code = cli.wait(timeout=DEADLINE_S)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"the campaign did not finish after {victim} was killed\n{log.read_text()}\n{cluster.all_logs()}"
            ) from None
    finally:
        if cli.poll() is None:
            _kill_group(cli)
        stream.__exit__(None, None, None)
    elapsed = time.perf_counter() - started
    done_on = {}
    for t in stream.data:
        if str(t["key"]).startswith("run_batch"):
            done_on.setdefault(t["key"], []).append(t["worker"])
    print(
        f"{victim} killed at {killed_at:.1f} s with {before_kill}/{total} runs finished and {len(in_flight)} "
        f"batch(es) on it; campaign finished at {elapsed:.1f} s (exit {code}); {len(done_on)} batches, "
        f"{sum(len(w) > 1 for w in done_on.values())} of them computed twice"
    )
    output = log.read_text()
    assert code == 0, f"exit {code}\n{output}\n{cluster.all_logs()}"
    assert sorted(cluster.workers()) == [survivor], "the killed worker came back"

    with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as connection:
        count, distinct = connection.execute(
            "SELECT count(*), count(DISTINCT controller || '/' || run) FROM runs"
        ).fetchone()
        statuses = dict(connection.execute("SELECT status, count(*) FROM runs GROUP BY status").fetchall())
        campaign_id = dict(connection.execute("SELECT key, value FROM campaign"))["campaign_id"]
    assert count == total, f"{count} rows stored, want {total}\n{output}"
    assert distinct == count, f"{count - distinct} duplicate (controller, run) rows"
    assert statuses == {"ok": total}, statuses
    # What the victim held (one batch running, one queued) and had not finished was rescheduled and
    # computed on the survivor; at least the queued one cannot have finished in the moment before the kill.
    unfinished = {key for key in in_flight if addresses[victim] not in done_on.get(key, [])}
    assert unfinished and all(addresses[survivor] in done_on.get(key, []) for key in unfinished), (in_flight, done_on)

    assert campaign_id == settings.campaign_id
    got = _rows(db)
    traces = read_traces(out)
    assert sorted(traces) == sorted((r["controller"], r["run"]) for r in got)  # each run has a trace
    lengths = {len(trace["time"]) for trace in traces.values()}  # runs of one length: one sample count
    stored = pq.read_metadata(out / TRACES).num_rows
    assert len(lengths) == 1 and stored == lengths.pop() * len(traces), (lengths, stored)  # each once
    _assert_same_rows(
        got,
        want,
        f"Dask with {victim} killed at {killed_at:.1f} s ({before_kill}/{total} stored; "
        f"campaign {elapsed:.1f} s) vs serial local engine",
    )
    assert all(r[m] is not None for r in got for m in METRIC_NAMES if m not in ("overshoot", "settling_time"))


def _campaign_command(config, fmu_dir) -> list[str]:
    """`orchestrator campaign` of the config on the FMUs, without the report (tests/test_report.py's)."""
    return [
        sys.executable,
        "-m",
        "orchestrator.cli",
        "campaign",
        "--no-report",
        "--config",
        str(config),
        "--fmu-dir",
        str(fmu_dir),
    ]


def _stored_runs(db: Path) -> int:
    """Rows in a campaign store that a campaign may be writing (read-only, 0 before it exists)."""
    try:
        with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1)) as connection:
            return connection.execute("SELECT count(*) FROM runs").fetchone()[0]
    except sqlite3.OperationalError:  # no file or table yet, or locked for a moment
        return 0


def test_a_cluster_left_without_workers_stops_the_campaign_and_resume_completes_it(fmu_dir, tmp_path):
    """Every worker gone for good: instead of waiting forever the campaign stops after
    --worker-wait with one line and status 2, the runs done so far stay stored, and --resume on
    a new worker completes the campaign with the local engine's rows."""
    runs = RUNS_KILLED
    config = tmp_path / "campaign.toml"
    config.write_text(f"[campaign]\nruns = {runs}\nstop = {STOP_KILLED}\nbatch = 1\n" + TWO_TOML)
    out, log = tmp_path / "dask", tmp_path / "cli.log"
    db = out / "campaign.sqlite"

    with _dask_cluster(tmp_path / "cluster", {"solo": 1}) as solo:
        argv = [
            *_campaign_command(config, fmu_dir),
            "--scheduler",
            solo.address,
            "--worker-wait",
            "1",
            "--out",
            str(out),
        ]
        with open(log, "wb") as handle:
            cli = subprocess.Popen(
                argv,
                stdout=handle,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                cwd=tmp_path,
                start_new_session=True,
            )
        try:
            _wait_until(lambda: db.exists() and _stored_runs(db) >= 1, "the first stored run", solo, interval=0.05)
            os.killpg(solo.processes["solo"].pid, signal.SIGKILL)
            killed = time.monotonic()
            code = cli.wait(timeout=DEADLINE_S)
            stopped_after = time.monotonic() - killed
        finally:
            if cli.poll() is None:
                _kill_group(cli)
        lines = [line for line in log.read_text().splitlines() if "error" in line]
        assert code == 1, log.read_text()  # a RunError: the cluster's fault, not the input's
        assert len(lines) == 1 and "no worker for 1 s" in lines[0] and "--resume" in lines[0], log.read_text()
        assert "Traceback" not in log.read_text()
        assert stopped_after >= 1.0, stopped_after  # it waited out --worker-wait (how much longer is load)
        kept = _stored_runs(db)
        assert 1 <= kept < 2 * runs

        # A new worker joins the same scheduler; --resume completes what is missing.
        with open(tmp_path / "fresh.log", "wb") as handle:
            fresh = subprocess.Popen(
                [
                    str(DASK),
                    "worker",
                    solo.address,
                    "--nthreads",
                    "1",
                    "--name",
                    "fresh",
                    "--host",
                    "127.0.0.1",
                    "--no-dashboard",
                ],
                stdout=handle,
                stderr=subprocess.STDOUT,
                cwd=tmp_path,
                start_new_session=True,
            )
        try:
            _wait_until(lambda: "fresh" in solo.workers(), "the fresh worker", solo, interval=0.2)
            resumed = subprocess.run(
                [*argv, "--resume"], capture_output=True, text=True, timeout=DEADLINE_S, cwd=tmp_path
            )
        finally:
            _kill_group(fresh)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    want = _local_reference(
        CampaignSettings(controllers=TWO, runs=runs, stop=STOP_KILLED, batch=1), tmp_path / "local", fmu_dir
    )
    _assert_same_rows(_rows(db), want, f"stopped with {kept} runs stored, then resumed on a new worker")


def test_a_scheduler_killed_mid_campaign_is_a_fault_in_one_line_and_resume_completes_it(fmu_dir, tmp_path):
    """The scheduler itself killed while runs are out: one line naming it and --resume, status 1
    (the cluster's fault, not the input's), no traceback; the runs stored stay, and --resume with
    the local engine completes the campaign with the local engine's rows."""
    runs = RUNS_KILLED
    config = tmp_path / "campaign.toml"  # runs long enough that the scheduler dies with most of them out
    config.write_text(f"[campaign]\nruns = {runs}\nstop = {STOP_KILLED}\nbatch = 1\n" + TWO_TOML)
    out, log = tmp_path / "dask", tmp_path / "cli.log"
    db = out / "campaign.sqlite"

    base = _campaign_command(config, fmu_dir)
    with _dask_cluster(tmp_path / "cluster", {"solo": 1}) as solo:
        argv = [*base, "--scheduler", solo.address, "--worker-wait", "3", "--out", str(out)]
        with open(log, "wb") as handle:
            cli = subprocess.Popen(
                argv, stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
            )
        try:
            # the first finished run, by the CLI's progress line: its row may wait for the next flush
            finished = re.compile(r"campaign: [1-9]\d*/\d+ runs")
            _wait_until(lambda: finished.search(log.read_text()) is not None, "the first finished run", solo, 0.05)
            os.killpg(solo.processes["scheduler"].pid, signal.SIGKILL)
            code = cli.wait(timeout=DEADLINE_S)
        finally:
            if cli.poll() is None:
                _kill_group(cli)
    text = log.read_text()
    lines = [line for line in text.splitlines() if "error" in line]
    assert code == 1, text
    assert len(lines) == 1 and solo.address in lines[0] and "--resume" in lines[0], text
    assert "Traceback" not in text
    kept = _stored_runs(db)
    assert 1 <= kept < 2 * runs, kept
    resumed = subprocess.run(
        [*base, "--workers", "1", "--out", str(out), "--resume"], capture_output=True, text=True, timeout=DEADLINE_S
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    want = _local_reference(
        CampaignSettings(controllers=TWO, runs=runs, stop=STOP_KILLED, batch=1), tmp_path / "local", fmu_dir
    )
    _assert_same_rows(_rows(db), want, f"the scheduler killed with {kept} runs stored, then resumed locally")
