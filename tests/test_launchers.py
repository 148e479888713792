"""The Hydra launchers of the optional extras run our sweeps end to end on the smoke preset: joblib (processes on one
machine), submitit_local (the SLURM launcher's path, run here) and Ray (a local head on 127.0.0.1 standing in for a
cluster), each landing FINISHED runs in MLflow; ``evsteer-reproduce`` passes a launcher on; and two sweeps of one
table run at once never train a cell twice (``evsteer.training.claims``).

The jobs read one synthetic dataset and sample cache, prepared once for the module, so that they time training."""

from __future__ import annotations

import os
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from server_helpers import free_ports, stop_group

from evsteer.common import LAUNCHER_PID
from evsteer.tables.spec import compose_job
from evsteer.training.signals import DieWithSweep
from evsteer.training.tracking import COMMAND_ENV, CreateExperiment

SWEEP = ["preset=smoke", "model=pilotnet", "seed=0,1"]  # two cells, the cheapest model
# Table 1's grid narrowed to two PilotNet cells at one integration time (one sample cache).
TABLE = ["table1", "preset=smoke", "model=pilotnet", "init=random", "modality.window_ms=50", "seeds=2"]
RAY_START_S = 60


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke dataset's day_sun recording and its sample cache for the smoke preset, made once."""
    root = tmp_path_factory.mktemp("launch-data")
    out = subprocess.run(
        [sys.executable, "-m", "evsteer.cli.prepare", "+preset=smoke", "subset=day_sun", "preparation=cpu"]
        + [f"paths.root_dir={root}"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return root / "data"


def write_token(folder: Path) -> Path:
    """A Ray authentication token (Ray 2.61 has token authentication on by default), for RAY_AUTH_TOKEN_PATH: else
    Ray makes one in ~/.ray."""
    token = folder / "auth_token"
    token.write_text(secrets.token_hex(32))
    return token


def short_temporary_folder(request: pytest.FixtureRequest) -> Path:
    """A folder for Ray's files, removed at the end: short, as Ray's socket paths must fit in 107 bytes."""
    folder = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))
    request.addfinalizer(lambda: shutil.rmtree(folder, ignore_errors=True))
    return folder


@pytest.fixture(scope="module")
def ray_head(request: pytest.FixtureRequest) -> Iterator[tuple[str, dict[str, str]]]:
    """A Ray head on 127.0.0.1 with free ports and its own token, started with this interpreter (its workers then
    import this checkout), stopped at the end; yields the address and the environment a client needs."""
    folder = short_temporary_folder(request)
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(write_token(folder))}
    port, client_port, dashboard_port = free_ports(3)
    head = subprocess.Popen(
        [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", "--node-ip-address=127.0.0.1"]
        + [f"--port={port}", f"--ray-client-server-port={client_port}", f"--dashboard-port={dashboard_port}"]
        + ["--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={folder / 't'}"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,  # its own process group: stopped as one at the end
    )
    try:
        wait_for_ray(f"127.0.0.1:{port}", env, head)
        yield f"127.0.0.1:{port}", env
    finally:
        stop_group(head)


def wait_for_ray(address: str, env: dict[str, str], head: subprocess.Popen) -> None:
    deadline = time.monotonic() + RAY_START_S
    while time.monotonic() < deadline:
        assert head.poll() is None, head.stdout.read()[-3000:]
        probe = subprocess.run(
            [sys.executable, "-m", "ray.scripts.scripts", "status", f"--address={address}"],
            env=env,
            capture_output=True,
            timeout=RAY_START_S,
        )
        if probe.returncode == 0:
            return
        time.sleep(1)
    raise AssertionError(f"no Ray head at {address} after {RAY_START_S} s")


def launcher_args(launcher: str, request: pytest.FixtureRequest, by_env: bool = False) -> tuple[list[str], dict]:
    """The overrides that choose ``launcher`` (two jobs at once) and the environment its jobs need; ``by_env``: the
    Ray cluster's address in RAY_ADDRESS rather than in an override."""
    if launcher == "joblib":
        return ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"], dict(os.environ)
    if launcher == "submitit_local":
        return ["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10"], dict(os.environ)
    if launcher == "ray_local":  # the driver starts a Ray of its own, stopped when it exits
        folder = short_temporary_folder(request)
        env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(write_token(folder))}
        return ["hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2"] + [
            f"+hydra.launcher.ray.init._temp_dir={folder / 't'}",
            "+hydra.launcher.ray.init.include_dashboard=false",
        ], env
    address, env = request.getfixturevalue("ray_head")
    if by_env:
        return ["hydra/launcher=ray_cluster"], {**env, "RAY_ADDRESS": address}
    return ["hydra/launcher=ray_cluster", f"hydra.launcher.ray.init.address={address}"], env


def store(root: Path) -> tuple[MlflowClient, list]:
    client = MlflowClient(tracking_uri=f"sqlite:///{root}/mlflow.db")
    return client, client.search_runs([e.experiment_id for e in client.search_experiments()])


def start(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(process: subprocess.Popen) -> tuple[str, str]:
    stdout, stderr = process.communicate(timeout=600)
    assert process.returncode == 0, stderr[-3000:]
    return stdout, stderr


# What each launcher logs as it launches the sweep's jobs (the basic launcher: "Launching 2 jobs locally").
LAUNCHED = {
    "joblib": "Joblib.Parallel(n_jobs=2,backend=loky",
    "submitit_local": "Submitit 'local' sweep output dir",
    "ray": "Ray Launcher is launching 2 jobs",
    "ray_local": "Ray Launcher is launching 2 jobs",
}


LAUNCHERS = [
    "joblib",
    pytest.param("submitit_local", marks=pytest.mark.slow),
    pytest.param("ray", marks=pytest.mark.slow),
    pytest.param("ray_local", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("launcher", LAUNCHERS)
def test_a_launcher_runs_a_two_cell_sweep_to_finished_runs(launcher, data_dir, tmp_path, request):
    """The launcher launched the jobs, each trains in a process other than the sweep's own (the basic launcher would
    train both in it), and each records the command that launched it."""
    overrides, env = launcher_args(launcher, request)
    args = ["-m", *overrides, *SWEEP, f"paths.root_dir={tmp_path}", f"paths.data_dir={data_dir}"]
    sweep = start([sys.executable, "-m", "evsteer.training.train", *args], env)
    stdout, stderr = finish(sweep)
    assert LAUNCHED[launcher] in stdout + stderr
    if launcher == "submitit_local":  # submitit's own folder of each job's pickles and logs
        assert len(list(tmp_path.glob("multirun/*/*/*/.submitit/*/*_result.pkl"))) == 2
    _, runs = store(tmp_path)
    assert sorted(r.data.tags["seed"] for r in runs) == ["0", "1"]
    assert all(r.info.status == "FINISHED" and "test/rmse_deg" in r.data.metrics for r in runs)
    pids = {r.data.tags["pid"] for r in runs}
    assert str(sweep.pid) not in pids and len({r.data.tags["host"] for r in runs}) == 1
    commands = {r.data.tags["command"] for r in runs}
    if launcher == "ray":  # a Ray worker's command line is Ray's: each run names its own job
        task = " ".join(a for a in args[1:] if not a.startswith("hydra"))
        assert commands == {"evsteer-train " + task.replace("seed=0,1", f"seed={s}") for s in (0, 1)}
    else:  # the launcher's processes inherit the sweep's command
        assert commands == {"evsteer-train " + " ".join(args)}
    for r in runs:
        assert (Path(r.data.params["paths.output_dir"]) / "test_predictions.csv").is_file()


def reproduce(root: Path, overrides: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "evsteer.cli.reproduce", *TABLE, *overrides, f"paths.root_dir={root}"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["joblib", "submitit_local", "ray"])
def test_reproduce_passes_a_launcher_on(launcher, data_dir, tmp_path, request):
    overrides, env = launcher_args(launcher, request, by_env=True)
    stdout, _ = finish(reproduce(tmp_path, [*overrides, f"paths.data_dir={data_dir}"], env))
    assert "2 runs in the grid, 2 to train, 0 already finished" in stdout
    _, runs = store(tmp_path)
    assert sorted(r.data.tags["seed"] for r in runs) == ["0", "1"] and all(r.info.status == "FINISHED" for r in runs)
    assert "Sweep: table1-" in (tmp_path / "results" / "table1.md").read_text()


def test_two_reproduce_runs_of_one_table_at_once_train_each_cell_once(data_dir, tmp_path):
    """Both sweeps start with nothing finished and mean to train both cells; each cell is trained once, by one of
    them, and the other waits for its claim and adopts the run: every run counts in both sweeps. (Hydra's basic
    launcher, one job after another: the claims are the same with any launcher, and it starts no worker
    processes.)"""
    overrides = [f"paths.data_dir={data_dir}"]
    first, second = (reproduce(tmp_path, overrides, dict(os.environ)) for _ in range(2))
    outputs = [finish(first), finish(second)]
    for stdout, _ in outputs:
        assert "2 runs in the grid, 2 to train, 0 already finished" in stdout
    _, runs = store(tmp_path)
    assert all(n == 1 for n in Counter(r.data.tags["config_hash"] for r in runs).values()) and len(runs) == 2
    assert all(r.info.status == "FINISHED" for r in runs)
    sweeps = {s for r in runs for s in r.data.tags["sweeps"].split(",")}
    assert len(sweeps) == 2 and all(len(r.data.tags["sweeps"].split(",")) == 2 for r in runs)
    assert sum("another sweep is training this config" in stderr + stdout for stdout, stderr in outputs) >= 1


def children(pid: int) -> list[int]:
    """The live child processes of ``pid`` (from /proc: Linux)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            state, ppid = stat.read_text().rsplit(")", 1)[1].split()[:2]
        except OSError:
            continue
        if int(ppid) == pid and state not in ("Z", "X"):
            kids.append(int(stat.parent.name))
    return kids


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; the kernel's parent-death signal")
def test_joblib_workers_die_with_a_killed_sweep(data_dir, tmp_path):
    """SIGKILL of the sweep's process (which no handler sees) takes its training workers with it."""
    log = tmp_path / "sweep.log"
    args = ["-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", *SWEEP, f"paths.root_dir={tmp_path}"]
    with open(log, "w") as out:
        sweep = subprocess.Popen(
            [sys.executable, "-m", "evsteer.training.train", *args, f"paths.data_dir={data_dir}"],
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while log.read_text().count("Seed set to") < 2:  # both jobs have started (their workers set the signal)
            assert sweep.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.2)
        workers = [p for p in children(sweep.pid) if "popen_loky" in Path(f"/proc/{p}/cmdline").read_text()]
        assert len(workers) == 2
        sweep.kill()
        sweep.wait(timeout=30)
        deadline = time.monotonic() + 10
        while any(alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(p) for p in workers)
    finally:
        for pid in [sweep.pid, *workers]:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_sweep_takes_its_command_and_pid_out_of_the_environment_when_it_ends(tmp_path, monkeypatch):
    """Two sweeps in one process (the Hydra callbacks' calls, in order): the second records its own command, not
    the first's, and after both the environment is as before (a command set by evsteer-reproduce stays)."""
    cfg = compose_job([f"paths.root_dir={tmp_path}"])
    monkeypatch.delenv(COMMAND_ENV, raising=False)
    monkeypatch.delenv(LAUNCHER_PID, raising=False)
    for argv in (["evsteer-train", "-m", "seed=0,1"], ["evsteer-train", "-m", "seed=2,3"]):
        monkeypatch.setattr(sys, "argv", argv)
        callbacks = [CreateExperiment(), DieWithSweep()]
        for callback in callbacks:
            callback.on_multirun_start(cfg)
        assert os.environ[COMMAND_ENV] == "evsteer-train " + shlex.join(argv[1:])
        assert os.environ[LAUNCHER_PID] == str(os.getpid())
        for callback in callbacks:
            callback.on_multirun_end(cfg)
        assert COMMAND_ENV not in os.environ and LAUNCHER_PID not in os.environ
    monkeypatch.setenv(COMMAND_ENV, "evsteer-reproduce table1")
    sweep = CreateExperiment()
    sweep.on_multirun_start(cfg)
    assert os.environ[COMMAND_ENV] == "evsteer-reproduce table1"
    sweep.on_multirun_end(cfg)
    assert os.environ[COMMAND_ENV] == "evsteer-reproduce table1"
