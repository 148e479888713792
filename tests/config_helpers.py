"""Compose the evsteer-train config as a Hydra run would see it, for tests that call the code in process."""

from __future__ import annotations

from collections.abc import Sequence

from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from evsteer.paths import CONF_DIR


def compose_train(overrides: Sequence[str] = ()) -> DictConfig:
    """The composed train config; Hydra's runtime config is set, so that ``${hydra:runtime.choices.preset}``
    resolves, and its node is dropped from the result, as in the config a job receives."""
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=list(overrides), return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg
