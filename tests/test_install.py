"""The package installs and runs from any folder: configs and experiment files ship inside it (sdist and wheel), and
outputs go to the workspace (EVSTEER_ROOT, else the checkout the current directory is in, else that directory),
never to the install location."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from setuptools import find_packages

from evsteer.paths import CHECKOUT, CONF_DIR, InstallError, config_dir, find_workspace, is_checkout
from evsteer.training import tracking

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "evsteer", "conf", "experiments")  # what an sdist is built from
ROOT_DIR = "from evsteer.tables.spec import compose_train; print(compose_train().paths.root_dir)"


def test_the_package_list_names_every_package_folder():
    """pyproject.toml lists the packages (discovery cannot see conf/ and experiments/ under their package names): a
    new package folder left off the list would be missing from the wheel."""
    listed = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    assert sorted(listed) == sorted(
        [*find_packages(str(ROOT), include=["evsteer*"]), "evsteer.conf", "evsteer.experiments"]
    )


def clean_env(**extra: str) -> dict[str, str]:
    """This environment without what would choose the code or the workspace for the child."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "EVSTEER_ROOT")}
    return {**env, **extra}


def run(command: list[str], cwd: Path, **env: str) -> subprocess.CompletedProcess:
    done = subprocess.run(command, cwd=cwd, env=clean_env(**env), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"{command}: {done.stderr[-3000:]}"
    return done


def pyproject(folder: Path, name: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "pyproject.toml").write_text(f'[project]\nname = "{name}"\n')
    return folder


def test_workspace_is_evsteer_root_when_set(tmp_path):
    inside = pyproject(tmp_path / "checkout", "evsteer") / "sub"
    inside.mkdir()
    assert find_workspace(inside, {"EVSTEER_ROOT": str(tmp_path / "ws")}) == tmp_path / "ws"


def test_workspace_is_the_enclosing_checkout(tmp_path):
    checkout = pyproject(tmp_path / "checkout", "evsteer")
    pyproject(checkout / "nested", "other-project")
    deep = checkout / "nested" / "deeper"
    deep.mkdir()
    assert find_workspace(deep, {}) == checkout
    assert find_workspace(checkout, {"EVSTEER_ROOT": ""}) == checkout


def test_workspace_is_the_current_folder_outside_a_checkout(tmp_path):
    pyproject(tmp_path, "other-project")
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "pyproject.toml").write_text("not toml [")
    assert find_workspace(tmp_path / "broken", {}) == tmp_path / "broken"
    assert not is_checkout(tmp_path / "broken")


def test_configs_of_another_checkout_are_refused(tmp_path):
    """Code run from one checkout (on PYTHONPATH) with evsteer.conf installed from another would compose the other's
    configs: refused, with the fix."""
    with pytest.raises(
        InstallError,
        match=rf"runs from {re.escape(str(tmp_path))} but its configs .*pip install -e {re.escape(str(tmp_path))}\)",
    ):
        config_dir(tmp_path)


def test_the_checkout_configs_are_the_package():
    assert CHECKOUT == ROOT and CONF_DIR == ROOT / "conf"


def composed_root(python: Path | str, cwd: Path, **env: str) -> str:
    """paths.root_dir as a fresh process of ``python`` composes the train config in ``cwd`` with ``env``."""
    return run([str(python), "-c", ROOT_DIR], cwd, **env).stdout.strip()


def test_a_fresh_process_takes_the_workspace_from_its_folder_and_environment(tmp_path):
    assert composed_root(sys.executable, tmp_path) == str(tmp_path)
    assert composed_root(sys.executable, tmp_path, EVSTEER_ROOT=str(tmp_path / "chosen")) == str(tmp_path / "chosen")
    assert composed_root(sys.executable, ROOT / "tests") == str(ROOT)


def copy_sources(dest: Path) -> None:
    dest.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(ROOT / name, dest / name)


@pytest.fixture(scope="module")
def wheel_venv(tmp_path_factory) -> Path:
    """A fresh virtual environment with evsteer installed from a wheel built from an sdist of this checkout; the
    dependencies come from this interpreter's site-packages, listed after the venv's own by a .pth file."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    copy_sources(src)
    run([sys.executable, "-c", "import setuptools.build_meta as b; b.build_sdist('dist')"], src)
    (sdist,) = (src / "dist").glob("evsteer-*.tar.gz")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    run([*pip, "wheel", str(sdist), "--no-deps", "--no-build-isolation", "--no-index", "-w", str(tmp / "wheels")], tmp)
    (wheel,) = (tmp / "wheels").glob("evsteer-*.whl")
    venv = tmp / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp)
    python = venv / "bin" / "python"
    purelib = Path(
        run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp).stdout.strip()
    )
    deps = [entry for entry in sys.path if Path(entry).name in ("site-packages", "dist-packages")]
    (purelib / "evsteer-deps.pth").write_text("\n".join(deps) + "\n")
    run([str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--ignore-installed", str(wheel)], tmp)
    return venv


def test_the_wheel_runs_from_any_folder(wheel_venv, tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    where = run(
        [
            str(wheel_venv / "bin" / "python"),
            "-c",
            "import evsteer.paths as p; print(p.__file__, p.CHECKOUT, p.CONF_DIR)",
        ],
        ws,
    )
    module, checkout, conf = where.stdout.split()
    assert Path(module).is_relative_to(wheel_venv) and Path(conf).is_relative_to(wheel_venv) and checkout == "None"
    job = run([str(wheel_venv / "bin" / "evsteer-train"), "--cfg", "job", "--resolve", "table=table1"], ws).stdout
    assert "\nmodel:\n" in job and "name: table1" in job and f"root_dir: {ws}\n" in job
    assert f"tracking_uri: sqlite:///{ws}/mlflow.db" in job
    chosen = tmp_path / "chosen"
    assert composed_root(wheel_venv / "bin" / "python", ws, EVSTEER_ROOT=str(chosen)) == str(chosen)


def test_calibrate_asks_for_the_recording_outside_a_checkout(wheel_venv, tmp_path):
    done = subprocess.run(
        [str(wheel_venv / "bin" / "evsteer-calibrate")], cwd=tmp_path, env=clean_env(), capture_output=True, text=True
    )
    assert done.returncode == 2 and "give the DAVIS346 recording to compare with" in done.stderr


def test_a_checkout_on_pythonpath_without_its_install_is_refused(wheel_venv, tmp_path):
    """The checkout's code on PYTHONPATH beside an installed wheel: its own configs are not importable, and the
    wheel's would not be its own."""
    done = subprocess.run(
        [str(wheel_venv / "bin" / "python"), "-c", "import evsteer.paths"],
        cwd=tmp_path,
        env=clean_env(PYTHONPATH=str(ROOT)),
        capture_output=True,
        text=True,
    )
    assert done.returncode == 1 and "not installed (an editable install" in done.stderr
    assert done.stderr.strip().splitlines()[-1].endswith(f"install this checkout (pip install -e {ROOT})")


def test_an_installed_wheel_names_no_commit(monkeypatch):
    """Runs name the commit of the checkout they run from; a wheel's code has none, even where its venv lies inside
    some other git checkout."""
    assert re.fullmatch(r"[0-9a-f]{12}(-dirty)?", tracking.code_version())
    monkeypatch.setattr(tracking, "CHECKOUT", None)
    assert tracking.code_version.__wrapped__() == "unknown"  # the cached value is this process's
