"""Where things are: the configs, shipped inside the package, and the workspace, the folder that data, outputs, the
MLflow store and results go into; and the resolvers configs use: ``${project_root:}`` (the workspace) and
``${basename:path}``.

The workspace is ``EVSTEER_ROOT`` when set, else the evsteer checkout the current directory is in (so a run from a
checkout finds its committed ``results/``), else the current directory: never the install location.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from importlib.resources import files
from pathlib import Path

from omegaconf import OmegaConf

from evsteer import schema

# The top-level conf/ folder ships as this package (pyproject.toml's package-dir); experiments/ ships as
# evsteer.experiments, which conf/train.yaml's hydra.searchpath names.
CONF_PACKAGE = "evsteer.conf"
CONF_SOURCE = f"pkg://{CONF_PACKAGE}"  # hydra.main's config_path


class InstallError(ImportError):
    """The installed package does not match the code that runs (e.g. an editable install older than its
    pyproject.toml)."""


def is_checkout(folder: Path) -> bool:
    """Whether ``folder`` is a source checkout of evsteer: its pyproject.toml names the project."""
    try:
        return tomllib.loads((folder / "pyproject.toml").read_text())["project"]["name"] == "evsteer"
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, KeyError, TypeError):
        return False


def find_workspace(cwd: Path, environ: Mapping[str, str]) -> Path:
    """``EVSTEER_ROOT`` if set, else the nearest enclosing evsteer checkout of ``cwd``, else ``cwd``."""
    if environ.get("EVSTEER_ROOT"):
        return Path(environ["EVSTEER_ROOT"]).expanduser().resolve()
    cwd = cwd.resolve()
    return next((folder for folder in (cwd, *cwd.parents) if is_checkout(folder)), cwd)


def source_checkout(package_dir: Path) -> Path | None:
    """The checkout the code runs from (an editable install or PYTHONPATH), or None for a wheel's install."""
    return package_dir.parent if is_checkout(package_dir.parent) else None


def config_dir(checkout: Path | None) -> Path:
    """The folder of the ``evsteer.conf`` package, checked to be the running checkout's conf/ when there is one
    (an editable install of another checkout would give that one's configs)."""
    try:
        folder = Path(str(files(CONF_PACKAGE))).resolve()
    except ModuleNotFoundError as exc:
        fix = f"install this checkout (pip install -e {checkout})" if checkout else "reinstall evsteer"
        raise InstallError(
            f"evsteer: its configs ({CONF_PACKAGE}) are not installed (an editable install older than the packaged "
            f"configs, or a checkout on PYTHONPATH): {fix}"
        ) from exc
    if checkout is not None and folder != checkout / "conf":
        raise InstallError(
            f"evsteer: the code runs from {checkout} but its configs ({CONF_PACKAGE}) from {folder}: "
            f"install this checkout (pip install -e {checkout}) instead of putting it on PYTHONPATH"
        )
    return folder


SERVER_SCHEMES = ("http", "https")


def unless_server(tracking_uri: str, location: str) -> str | None:
    """``location``, or None where ``tracking_uri`` is an MLflow server's: its experiments then keep their
    artifacts in the server's artifact root, where every machine reads them, not in a folder of this one."""
    return None if str(tracking_uri).split(":", 1)[0].lower() in SERVER_SCHEMES else location


PROJECT_ROOT = find_workspace(Path.cwd(), os.environ)  # the workspace
RESULTS_DIR = PROJECT_ROOT / "results"
CHECKOUT = source_checkout(Path(__file__).resolve().parent)
CONF_DIR = config_dir(CHECKOUT)

schema.register()  # the config groups' schemas, which the option files name in their defaults lists
if not OmegaConf.has_resolver("project_root"):
    OmegaConf.register_new_resolver("project_root", lambda: str(PROJECT_ROOT))
if not OmegaConf.has_resolver("basename"):
    OmegaConf.register_new_resolver("basename", lambda path: os.path.basename(str(path).rstrip("/")))
if not OmegaConf.has_resolver("unless_server"):
    OmegaConf.register_new_resolver("unless_server", unless_server)
