"""Every command line of README.md's ```bash blocks runs as printed in a fresh shell: the README's own activation
line first (for the lines after it), a clean environment (only PATH and HOME), the project root as working
directory. Heavy commands run in a light form given by the explicit mapping below; a README line the mapping does
not know fails, and so does a mapping entry the README no longer has, so a README that drifts from the code fails.
"""

from __future__ import annotations

import os
import re
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ACTIVATE = "source .venv/bin/activate"
PATH = "/usr/local/bin:/usr/bin:/bin"  # a fresh login shell's, without the environment's bin folder

# The install itself (minutes, network) is not run: the venv module, the dev extra it names and this checkout's
# editable install are checked instead.
INSTALLED = (
    'python3 -m venv --help >/dev/null && .venv/bin/python -c "import evsteer, pathlib, tomllib; '
    "project = tomllib.loads(pathlib.Path('pyproject.toml').read_text())['project']; "
    "assert 'dev' in project['optional-dependencies']; "
    'assert pathlib.Path(evsteer.__file__).is_relative_to(pathlib.Path.cwd())"'
)
CFG = " paths.root_dir={tmp} --cfg job"  # composes the config the command would run, and stops there
HELP = " --help >/dev/null"
TABLE = "command -v evsteer-reproduce >/dev/null && evsteer-train"  # a table's sweep: its config, composed
TOOLS = (
    "evsteer-inspect evsteer-calibrate evsteer-card evsteer-synth evsteer-prepare evsteer-probe evsteer-train "
    "evsteer-reproduce evsteer-table evsteer-clean evsteer-predict pytest mlflow ruff"
)

LAUNCHER = " paths.root_dir={tmp} --cfg hydra | grep -q "  # the launcher a sweep of this command would run on
PLUGINS = {
    "parallel": "hydra_plugins.hydra_joblib_launcher",
    "slurm": "hydra_plugins.hydra_submitit_launcher",
    "ray": "hydra_plugins.hydra_ray_launcher, ray",
    "optuna": "hydra_plugins.hydra_optuna_sweeper, optuna",
}

# README command (its comment stripped) -> what is appended to make it light ...
APPEND = {
    "evsteer-probe subset=day_sun modality=events": CFG,
    "evsteer-train model=resnet18 modality=diff subset=night": CFG,
    "evsteer-train init=imagenet init.weights_path=/path/resnet50-0676ba61.pth": CFG,
    "evsteer-train preset=smoke": CFG,
    "evsteer-train modality=voxel modality.bins=5 modality.polarity=split": CFG,
    "evsteer-train modality=time_surface modality.tau_ms=50": CFG,
    "evsteer-train modality=events_fixed_count subset=night": CFG,
    "evsteer-train modality=grayscale modality.window_events=23000": CFG,
    "evsteer-train callbacks.slim_checkpoints.keep_last=true": CFG,
    "evsteer-train dataset=ddd20 dataset.root=/path/to/ddd20 preparation=ddd20 subset=all model=resnet18": CFG,
    "evsteer-train preset=smoke preparation=ddd20": CFG,
    "evsteer-train model=resnet18 modality=events": CFG,
    "evsteer-train model=resnet18 modality=fusion subset=night": CFG,
    "evsteer-train model=resnet18_late_fusion modality=fusion": CFG,
    "evsteer-train model=resnet18 modality=fusion modality@modality.events=events modality.window_ms=25": CFG,
    # never against the checkout: the clean commands remove files
    **{f"evsteer-clean{flag}": " paths.root_dir={tmp}" for flag in (" --dry-run", "", " --data")},
    "mlflow ui --backend-store-uri sqlite:///$PWD/mlflow.db": HELP,
    'python -m pytest -m "not slow" -q': " -p no:cacheprovider --collect-only tests/test_common.py",
    "evsteer-inspect tests/data/davis346-street/davis346-street.aedat4": "",  # seconds, as printed
    "evsteer-calibrate": " --out {tmp} --step-us 4000",  # the real work at a coarser DVS step, out of results/
    "evsteer-card": " dataset.size=smoke --out {tmp} --probe-seconds 1",  # the smoke dataset, 1 s probe drives
    **{
        f"python benchmarks/{name}.py": HELP
        for name in ("run_all", "bench_decode", "bench_synth", "bench_prepare", "bench_train", "bench_store")
    },
    # Scaling out: the real runs are in tests/test_ddp.py, test_launchers.py, test_mlflow_server.py
    "evsteer-train preset=paper trainer.devices=4 trainer.strategy=ddp data.batch_size=8 "
    "trainer.sync_batchnorm=true": CFG,
    "evsteer-train preset=smoke model=pilotnet model.net.batch_norm=false trainer.devices=2 trainer.strategy=ddp": CFG,
    "export TRACKING=http://127.0.0.1:5000": "",
    "mlflow server --port 5000 --backend-store-uri sqlite:///$PWD/srv/mlflow.db "
    "--artifacts-destination $PWD/srv/art": HELP,
}
# ... or the command run in its place; {tmp} is a fresh folder.
REPLACE = {
    'python3 -m venv .venv && .venv/bin/pip install -e ".[dev]"': INSTALLED,
    ACTIVATE: f"command -v {TOOLS} | grep -c ^$PWD/.venv/bin/ | grep -qx {len(TOOLS.split())}",
    # --cfg cannot be combined with -m: one job of the sweep is composed
    "evsteer-train -m modality.window_ms=10,25,50 model=resnet18,resnet50": "evsteer-train modality.window_ms=25 "
    "model=resnet50" + CFG,
    "evsteer-reproduce table1": f"{TABLE} table=table1{CFG}",
    "evsteer-reproduce table3 seeds=3": f"{TABLE} table=table3 seed=2{CFG}",
    "evsteer-reproduce learning_curve seeds=3": f"{TABLE} table=learning_curve seed=2{CFG}",
    "evsteer-reproduce fusion seeds=3": f"{TABLE} table=fusion seed=2{CFG}",
    "evsteer-reproduce table2 dataset=ddd17 preset=paper preparation=paper hydra/launcher=submitit_slurm": f"{TABLE} "
    f"table=table2 dataset=ddd17 preset=paper preparation=paper hydra/launcher=submitit_slurm{CFG}",
    # Scaling out: each launcher's config is composed (--cfg hydra names its class; -m cannot be combined with --cfg)
    **{f'pip install -e ".[{extra}]"': f'.venv/bin/python -c "import {module}"' for extra, module in PLUGINS.items()},
    "evsteer-train -m hydra/launcher=joblib hydra.launcher.n_jobs=2 preset=smoke model=pilotnet,resnet18": (
        f"evsteer-train hydra/launcher=joblib hydra.launcher.n_jobs=2 preset=smoke{LAUNCHER}JoblibLauncher"
    ),
    "evsteer-train -m hydra/launcher=submitit_local preset=smoke model=pilotnet,resnet18": (
        f"evsteer-train hydra/launcher=submitit_local preset=smoke{LAUNCHER}LocalLauncher"
    ),
    "evsteer-reproduce table2 preset=paper hydra/launcher=submitit_slurm hydra.launcher.gpus_per_node=1": (
        f"{TABLE} table=table2 preset=paper hydra/launcher=submitit_slurm{LAUNCHER}SlurmLauncher"
    ),
    "python -c 'import secrets; print(secrets.token_hex(32))' > /tmp/ray_token && "
    "export RAY_AUTH_TOKEN_PATH=/tmp/ray_token": "python -c 'import secrets' && export RAY_AUTH_TOKEN_PATH={tmp}/t",
    "python -m ray.scripts.scripts start --head --block --node-ip-address=127.0.0.1 --port=6379 --num-cpus=2 &": (
        "python -m ray.scripts.scripts start --help >/dev/null"
    ),
    "RAY_ADDRESS=127.0.0.1:6379 evsteer-train -m hydra/launcher=ray_cluster preset=smoke model=pilotnet seed=0,1": (
        f"evsteer-train hydra/launcher=ray_cluster preset=smoke{LAUNCHER}RayLauncher"
    ),
    "evsteer-train -m hydra/launcher=ray +hydra.launcher.ray.remote.num_gpus=1 trainer=gpu model=resnet18,resnet50": (
        f"evsteer-train hydra/launcher=ray +hydra.launcher.ray.remote.num_gpus=1 trainer=gpu{LAUNCHER}'num_gpus: 1'"
    ),
    # the search's sweeper is composed (tests/test_optuna.py runs searches)
    "evsteer-train -m hparams_search=optuna model=resnet18 modality=events hydra.sweeper.n_trials=20": (
        f"evsteer-train hparams_search=optuna model=resnet18 modality=events hydra.sweeper.n_trials=20{LAUNCHER}"
        "OptunaSweeper"
    ),
    # a server URI: the experiment takes the server's artifact root
    "evsteer-reproduce table1 preset=smoke hydra/launcher=joblib hydra.launcher.n_jobs=2 "
    "logger.tracking_uri=$TRACKING": f"{TABLE} table=table1 preset=smoke logger.tracking_uri=http://127.0.0.1:5000"
    " paths.root_dir={tmp} --cfg job --resolve | grep -q 'artifact_location: null'",
    "evsteer-table table1 --tracking-uri $TRACKING": "evsteer-table" + HELP,
    "evsteer-prepare dataset.size=smoke subset=all & evsteer-prepare dataset.size=smoke subset=all & wait": (
        "evsteer-prepare dataset.size=smoke subset=all" + CFG
    ),
    "evsteer-reproduce table1 preset=smoke model=pilotnet init=random modality.window_ms=50 seeds=2 &": (
        f"{TABLE} table=table1 preset=smoke model=pilotnet init=random modality.window_ms=50 seed=1{CFG}"
    ),
    "evsteer-reproduce all": "command -v evsteer-reproduce",  # the tables one by one: each has its line above
    "evsteer-table table1 [--sweep ID] [--force]": "evsteer-table" + HELP,
    'pip install -e ".[video]"': '.venv/bin/python -c "import imageio, imageio_ffmpeg"',  # installed with dev
    # the replay itself runs in tests/test_predict.py, on a run trained there
    "evsteer-predict RUN_ID data/synthetic/default/rec1490100000.hdf5 --still 50": "evsteer-predict" + HELP,
    'pip install "evsteer[davis]"': '.venv/bin/python -c "import aedat"',  # installed with dev, as the README says
    # a wheel built offline, not installed (tests/test_install.py installs one into a fresh environment)
    "pip wheel . --no-deps -w dist && pip install dist/evsteer-*.whl": "pip wheel . --no-deps --no-build-isolation "
    "--no-index -q -w {tmp} && ls {tmp}/evsteer-*.whl >/dev/null",
    "mkdir -p ~/evsteer-work && cd ~/evsteer-work": "mkdir -p {tmp}/work && cd {tmp}/work",
    "EVSTEER_ROOT=/scratch/evsteer evsteer-reproduce table1": "command -v evsteer-reproduce >/dev/null && "
    "EVSTEER_ROOT={tmp} evsteer-train table=table1 --cfg job --resolve | grep -q 'root_dir: {tmp}$'",
    "ruff format . && ruff check .": "ruff format --check tests/test_readme.py && ruff check tests/test_readme.py",
}
LIGHT = {**{command: command + suffix for command, suffix in APPEND.items()}, **REPLACE}


def readme_commands() -> list[tuple[str, bool]]:
    """Each command line of the README's bash blocks, without its comment, and whether it runs with the environment
    active (the activation line and those after it)."""
    blocks = re.findall(r"^```bash\n(.*?)^```", (ROOT / "README.md").read_text(), re.S | re.M)
    lines = [re.split(r"\s+# ", line, maxsplit=1)[0].strip() for block in blocks for line in block.splitlines()]
    commands = [line for line in lines if line and not line.startswith("#")]
    active = commands.index(ACTIVATE) if ACTIVATE in commands else len(commands)
    return [(command, i >= active) for i, command in enumerate(commands)]


COMMANDS = readme_commands()


def fresh_shell(command: str, active: bool, tmp: Path) -> subprocess.CompletedProcess:
    script = f"{ACTIVATE} && {command}" if active else command
    return subprocess.run(
        ["bash", "-c", script.replace("{tmp}", str(tmp))],
        cwd=ROOT,
        env={"PATH": PATH, "HOME": os.environ["HOME"]},
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict[str, subprocess.CompletedProcess]:
    """The light form of every known README command, run in parallel (each starts Python and its imports)."""
    known = list(dict.fromkeys((command, active) for command, active in COMMANDS if command in LIGHT))
    folders = [tmp_path_factory.mktemp("readme") for _ in known]
    with ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 1)) as pool:
        runs = pool.map(lambda job: fresh_shell(LIGHT[job[0][0]], job[0][1], job[1]), zip(known, folders))
        return {command: run for (command, _), run in zip(known, runs)}


def test_the_readme_activates_the_environment_before_any_evsteer_command():
    assert COMMANDS and ACTIVATE in dict(COMMANDS)
    assert all(active for command, active in COMMANDS if command.split()[0].startswith("evsteer-"))


def test_every_mapping_entry_is_a_readme_command():
    assert set(LIGHT) - {command for command, _ in COMMANDS} == set()


@pytest.mark.parametrize("command", [command for command, _ in COMMANDS])
def test_readme_command_runs_in_a_fresh_shell(command, results):
    assert command in LIGHT, f"README command {command!r} has no light form in tests/test_readme.py: add one"
    run = results[command]
    assert run.returncode == 0, f"{command!r} ran as {LIGHT[command]!r}: exit {run.returncode}\n{run.stderr[-2000:]}"


def test_a_command_without_the_activation_is_not_found(tmp_path):
    run = fresh_shell("evsteer-table --help", active=False, tmp=tmp_path)
    assert run.returncode == 127 and "command not found" in run.stderr
