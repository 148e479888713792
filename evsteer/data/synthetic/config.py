"""Condition and preset configs of the generator: loaded from conf/synth, validated against dataclass schemas.

The YAML files are the single source of the parameter values (with their physical meaning); the dataclasses
only fix names and types, so a misspelt or missing parameter is an error that names the file. A condition file
may start from another with ``defaults: [<name>, _self_]`` as in Hydra.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from evsteer.data.synthetic.aps import ApsParams
from evsteer.data.synthetic.dvs import DvsParams
from evsteer.data.synthetic.render import Light
from evsteer.data.synthetic.road import check_scenes
from evsteer.paths import CONF_DIR

CONDITION_DIR = CONF_DIR / "synth" / "condition"
PRESET_DIR = CONF_DIR / "synth" / "preset"
GENERATOR_VERSION = 2  # bump when the generator's output for a given config changes


@dataclass
class SceneParams:
    scenes: list[str] = MISSING
    texture: float = MISSING
    lane_width: float = MISSING
    pitch_std_deg: float = MISSING
    pitch_hz: float = MISSING


@dataclass
class Condition:
    name: str = MISSING
    scene: SceneParams = MISSING
    light: Light = MISSING
    aps: ApsParams = MISSING
    dvs: DvsParams = MISSING


@dataclass
class Preset:
    name: str = MISSING
    seed: int = MISSING
    seconds: float = MISSING
    recordings_per_subset: int = MISSING
    conditions: list[str] = field(default_factory=lambda: MISSING)


def condition_names() -> list[str]:
    return sorted(p.stem for p in CONDITION_DIR.glob("*.yaml"))


def _load_yaml(folder: Path, name: str, kind: str) -> DictConfig:
    path = folder / f"{name}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in folder.glob("*.yaml")))
        raise ValueError(f"unknown {kind} '{name}' (no {path}; choose from {known})")
    cfg = OmegaConf.load(path)
    bases = [b for b in cfg.pop("defaults", []) if b != "_self_"]
    merged = OmegaConf.merge(*(_load_yaml(folder, b, kind) for b in bases), cfg) if bases else cfg
    return merged


def _validate(schema: type, cfg, source: str):
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), cfg)
        return OmegaConf.to_object(merged)
    except OmegaConfBaseException as exc:
        raise ValueError(f"{source}: invalid {schema.__name__.lower()} config: {exc}".splitlines()[0]) from None


def condition_config(condition: str | Mapping) -> DictConfig:
    """Plain config of a condition: a name in conf/synth/condition, or a mapping (``base: <name>`` to extend one)."""
    if isinstance(condition, str):
        return _load_yaml(CONDITION_DIR, condition, "condition")
    if not isinstance(condition, Mapping | DictConfig):
        raise ValueError(f"condition must be a name or a mapping, got {type(condition).__name__}")
    cfg = OmegaConf.create(dict(condition))
    base = cfg.pop("base", None)
    return OmegaConf.merge(condition_config(base), cfg) if base else cfg


def load_condition(condition: str | Mapping) -> Condition:
    """Validated condition (unknown names, unknown or missing parameters raise ValueError)."""
    source = condition if isinstance(condition, str) else "condition mapping"
    cond = _validate(Condition, condition_config(condition), str(source))
    check_scenes(cond.scene.scenes, str(source))
    return cond


def load_preset(name: str) -> Preset:
    preset = _validate(Preset, _load_yaml(PRESET_DIR, name, "preset"), str(PRESET_DIR / f"{name}.yaml"))
    if preset.seconds <= 0 or preset.recordings_per_subset < 1:
        raise ValueError(f"{PRESET_DIR / name}.yaml: seconds must be > 0 and recordings_per_subset >= 1")
    return preset


def dataset_config(preset: str) -> dict:
    """Everything that determines a dataset's bytes: generator version, preset, and each condition used."""
    p = load_preset(preset)
    conditions = {c: OmegaConf.to_container(condition_config(c), resolve=True) for c in p.conditions}
    for c in p.conditions:
        load_condition(c)  # validate
    return {"version": GENERATOR_VERSION, "preset": OmegaConf.to_container(OmegaConf.structured(p)), "conditions": conditions}


def config_hash(config: Mapping) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]
