"""`swarm experiment --executor dask`: the local pool's rows from a local cluster and from a scheduler
and workers in their own processes, resume by key after an interrupt, the option checks."""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import distributed
import pytest

import swarm.experiments.dask_executor as dx
from swarm.cli import main
from swarm.core.errors import ConfigError
from swarm.core.transport import free_loopback_port
from swarm.experiments.dask_executor import DaskExecutor, DaskOptions, dask_client
from swarm.experiments.runner import LocalPool, run_trials
from swarm.experiments.spec import ExperimentSpec, build_trials, builtin_names, load_spec
from swarm.experiments.trials import run_trial
from swarm.experiments.zenoh_trials import ZenohOptions

WAIT_S = 120.0  # any one wait of these tests (a sweep, a cluster coming up, a process ending)
TIMING = ("wall_s", "solve_ms_median")
# 8 trials in 6 runs: at P = 0, DA and FP of a seed are one computation (Trial.computation_key)
GRID = ExperimentSpec(name="dask", kind="trajopt", methods=("da", "fp"), delay_prob=(0.0, 0.4), max_delay=(1,), trials=2, agents=3, iterations=6)
GRID_TOML = 'name = "dask"\nkind = "trajopt"\nmethods = ["da", "fp"]\ndelay_prob = [0.0, 0.4]\nmax_delay = [1]\ntrials = 2\nagents = 3\niterations = 6\n'


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _by_key(rows: list[dict]) -> dict[str, dict]:
    """Rows by key, timing fields dropped (the only ones that may differ between two runs)."""
    out = {r["key"]: {k: v for k, v in r.items() if k not in TIMING} for r in rows}
    assert len(out) == len(rows), "a key twice"
    return out


@pytest.fixture(scope="module")
def client():
    """A local cluster of 2 single-threaded worker processes, as `--executor dask --workers 2` starts it."""
    with dask_client(DaskOptions(workers=2, dashboard=None)) as c:
        yield c


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory) -> list[dict]:
    path = tmp_path_factory.mktemp("local") / "trials.csv"
    run_trials(build_trials(GRID), path, executor=LocalPool(1))
    return _rows(path)


def _n_tasks(dask_scheduler) -> int:
    """How many tasks the scheduler holds (run on the scheduler): waiting, running or in memory."""
    return len(dask_scheduler.tasks)


def _wait_until(cond, timeout: float) -> bool:
    """Poll `cond` until it holds or `timeout` s pass; whether it held."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def _logged_trial(log_dir: str, t) -> dict:
    """run_trial, leaving a file named by the trial's key behind (counts the runs on the workers)."""
    (Path(log_dir) / hashlib.sha1(t.key.encode()).hexdigest()).write_text(t.key)
    return run_trial(t)


def test_a_local_cluster_gives_the_local_pools_rows(client, local_rows, tmp_path):
    assert len(client.scheduler_info()["workers"]) == 2
    path = tmp_path / "trials.csv"
    trials = build_trials(GRID)
    assert run_trials(trials, path, executor=DaskExecutor(client, timeout_s=WAIT_S)) == len(trials) == 8
    rows = _rows(path)
    assert list(rows[0]) == trials[0].fields
    assert _by_key(rows) == _by_key(local_rows)
    assert len({r["cost"] for r in rows}) > 1  # the rows differ between trials: a mixed-up key would show
    # one run for DA and FP at P = 0: their rows share its timing
    for seed in ("0", "1"):
        walls = {r["wall_s"] for r in rows if r["seed"] == seed and r["delay_prob"] == "0.0"}
        assert len(walls) == 1


@pytest.mark.parametrize("stop", ["ctrl-c", "sigterm"])
def test_an_interrupted_dask_sweep_resumes_without_rerunning_finished_trials(client, local_rows, tmp_path, stop):
    trials = build_trials(GRID)
    path = tmp_path / "trials.csv"
    k = 3

    def interrupt(n: int, _todo: int, _row: dict) -> None:
        if n == k:
            if stop == "ctrl-c":
                raise KeyboardInterrupt
            os.kill(os.getpid(), signal.SIGTERM)  # the runner's handler: SystemExit(143) in this thread

    started, ran = tmp_path / "started", tmp_path / "ran"
    started.mkdir()
    ran.mkdir()
    runs = len({t.computation_key for t in trials})
    with pytest.raises(KeyboardInterrupt if stop == "ctrl-c" else SystemExit):
        run_trials(trials, path, fn=functools.partial(_logged_trial, str(started)), progress=interrupt, executor=DaskExecutor(client, timeout_s=WAIT_S))
    # the interrupt cancelled the sweep's tasks (a message the scheduler handles soon after): none
    # is left waiting, running or holding a result, and those not started by then never start
    # (each run takes ~0.3 s; at row 3 at least one of the 6 runs has not begun)
    assert _wait_until(lambda: client.run_on_scheduler(_n_tasks) == 0, WAIT_S), client.run_on_scheduler(_n_tasks)
    assert len(list(started.iterdir())) < runs
    first = _rows(path)
    assert k <= len(first) < len(trials)
    done = {r["key"] for r in first}

    fn = functools.partial(_logged_trial, str(ran))
    assert run_trials(trials, path, fn=fn, executor=DaskExecutor(client, timeout_s=WAIT_S)) == len(trials) - len(first)
    ran = [p.read_text() for p in ran.iterdir()]
    assert ran and done.isdisjoint(ran)  # nothing finished was run again
    assert len(ran) == len({t.computation_key for t in trials if t.key not in done})  # and each missing run once
    rows = _rows(path)
    assert rows[: len(first)] == first
    assert _by_key(rows) == _by_key(local_rows)


def _paths(obj) -> list:
    """Every path in a trial's fields, however deep."""
    if isinstance(obj, os.PathLike):
        return [obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return [p for f in dataclasses.fields(obj) for p in _paths(getattr(obj, f.name))]
    if isinstance(obj, (list, tuple)):
        return [p for v in obj for p in _paths(v)]
    if isinstance(obj, dict):
        return [p for v in obj.values() for p in _paths(v)]
    return []


def test_trials_pickle_and_name_no_file_of_the_client(tmp_path):
    """A worker on another machine gets a pickled Trial and the package, nothing of the client's disk."""
    for name in builtin_names():
        for t in build_trials(load_spec(name)):
            assert pickle.loads(pickle.dumps(t)) == t
            assert _paths(t) == [], t.key
    zt = build_trials(GRID, zenoh=ZenohOptions(root=tmp_path))[0]
    assert _paths(zt) == [tmp_path]  # the one trial that names a folder: zenoh, refused with dask


def _stop(procs: list[subprocess.Popen]) -> None:
    """SIGTERM to each process group, SIGKILL to one still there after the deadline."""
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=15)


def test_a_scheduler_and_two_workers_in_their_own_processes_give_the_same_rows(local_rows, tmp_path):
    """`dask scheduler` and two `dask worker`s, as on two machines (workers in their own empty folder):
    `swarm experiment --executor dask --scheduler` writes the local pool's rows."""
    addr = f"tcp://127.0.0.1:{free_loopback_port()}"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"OPENBLAS_NUM_THREADS": "1"}
    dask = [sys.executable, "-m", "dask"]
    local_http = ["--dashboard-address", "127.0.0.1:0"]  # its HTTP server on the loopback too
    cmds = [dask + ["scheduler", "--host", "127.0.0.1", "--port", addr.rsplit(":", 1)[1], "--no-dashboard", *local_http]]
    cmds += [dask + ["worker", addr, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1", "--no-dashboard", *local_http, "--name", f"w{i}"] for i in range(2)]
    procs: list[subprocess.Popen] = []
    try:
        for i, cmd in enumerate(cmds):
            cwd = tmp_path / f"proc{i}"
            cwd.mkdir()
            with (cwd / "log.txt").open("w") as log:
                procs.append(subprocess.Popen(cmd, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        with distributed.Client(addr, timeout=WAIT_S, set_as_default=False) as c:
            c.wait_for_workers(2, timeout=WAIT_S)
        cfg = tmp_path / "grid.toml"
        cfg.write_text(GRID_TOML)
        out = tmp_path / "out"
        r = subprocess.run([sys.executable, "-m", "swarm.cli", "experiment", "--config", str(cfg), "--executor", "dask", "--scheduler", addr, "--out", str(out)],
                           check=False, capture_output=True, text=True, env=env, timeout=WAIT_S)
        assert r.returncode == 0, r.stderr
        assert "8/8 trials (8 run now" in r.stdout
        assert _by_key(_rows(out / "trials.csv")) == _by_key(local_rows)
        assert (out / "report.md").exists()
        assert all(p.poll() is None for p in procs), "a cluster process died"
    finally:
        _stop(procs)


@pytest.mark.parametrize("args,names", [
    (["--executor", "spark"], "--executor='spark'"),
    (["--scheduler", "tcp://127.0.0.1:8786"], "--scheduler='tcp://127.0.0.1:8786' is invalid: allowed only with --executor dask"),
    (["--executor", "dask", "--scheduler", "127.0.0.1:8786"], "tcp://HOST:PORT"),
    (["--executor", "dask", "--scheduler", "tcp://127.0.0.1:99999"], "tcp://HOST:PORT"),
    (["--executor", "dask", "--scheduler", "tcp://127.0.0.1:8786", "--workers", "2"], "--workers=2"),
    (["--executor", "dask", "--workers", "0"], "--workers=0"),
    (["--executor", "dask", "--transport", "zenoh"], "--transport='zenoh' is invalid: allowed inproc with --executor dask"),
])
def test_bad_executor_options_are_refused_in_one_line(capsys, args, names):
    assert main(["experiment", "trajopt", *args]) == 2
    err = capsys.readouterr().err
    assert names in err and "Traceback" not in err


def test_dask_without_its_package_names_the_install(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` raises ImportError
    assert main(["experiment", "trajopt", "--executor", "dask"]) == 2
    err = capsys.readouterr().err
    assert "--executor='dask'" in err and "pip install 'swarm[dask]'" in err


def test_an_unreachable_scheduler_is_a_one_line_error(capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(dx, "CONNECT_TIMEOUT_S", 1.0)
    addr = f"tcp://127.0.0.1:{free_loopback_port()}"  # nothing listens there
    assert main(["experiment", "trajopt", "--executor", "dask", "--scheduler", addr, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"--scheduler='{addr}'" in err and "dask scheduler" in err


def _sigint_ignored() -> bool:
    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN


def test_a_terminals_ctrl_c_is_left_to_the_client(client):
    """Ctrl-C sends SIGINT to the whole process group: the local cluster's workers ignore it (the
    client cancels the sweep and closes them) instead of each dying with a traceback."""
    assert client.run(_sigint_ignored) == {w: True for w in client.scheduler_info()["workers"]}
    assert not _sigint_ignored()  # and this process still takes Ctrl-C


def test_workers_without_this_swarm_are_named(client):
    from importlib.metadata import PackageNotFoundError

    dx.check_workers(client, "tcp://127.0.0.1:1")  # the local cluster: this very installation

    class Workers:  # what client.run gives from a worker without swarm, and one with another version
        def run(self, fn, *args, on_error):
            return {"tcp://10.0.0.2:4000": PackageNotFoundError("swarm"), "tcp://10.0.0.3:4000": "0.0.9", "tcp://10.0.0.4:4000": fn(*args)}

    with pytest.raises(ConfigError, match=r"tcp://10\.0\.0\.2:4000: not installed, tcp://10\.0\.0\.3:4000: 0\.0\.9$"):
        dx.check_workers(Workers(), "tcp://10.0.0.1:8786")
