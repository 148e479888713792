"""Where the project lives, and the resolvers configs use: ``${project_root:}`` and ``${basename:path}``."""

from __future__ import annotations

import os
from pathlib import Path

from omegaconf import OmegaConf

from evsteer import schema

PROJECT_ROOT = Path(os.environ.get("EVSTEER_ROOT", Path(__file__).resolve().parents[1]))
CONF_DIR = PROJECT_ROOT / "conf"
EXPERIMENTS_DIR = PROJECT_ROOT / "experiments"
RESULTS_DIR = PROJECT_ROOT / "results"

schema.register()  # the config groups' schemas, which the option files name in their defaults lists
if not OmegaConf.has_resolver("project_root"):
    OmegaConf.register_new_resolver("project_root", lambda: str(PROJECT_ROOT))
if not OmegaConf.has_resolver("basename"):
    OmegaConf.register_new_resolver("basename", lambda path: os.path.basename(str(path).rstrip("/")))
