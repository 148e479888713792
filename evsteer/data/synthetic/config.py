"""The generator's config schemas (condition, size) and their validation, with conditions composed by Hydra.

The condition files of conf/synth/condition are the single source of the parameter values (with their physical
meaning); one may extend another through its Hydra defaults list. The dataset node composes them (see
conf/dataset/synthetic.yaml); ``load_condition`` composes one by name. The dataclasses only fix names and types, so a
misspelt or missing parameter is a ValueError that names the condition.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, TypeVar

from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import MissingConfigException
from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from evsteer.data.manifest import SUBSETS
from evsteer.data.synthetic.aps import ApsParams
from evsteer.data.synthetic.dvs import DvsParams
from evsteer.data.synthetic.render import Light
from evsteer.data.synthetic.road import check_scenes
from evsteer.paths import CONF_PACKAGE

CONDITION_GROUP = "synth/condition"
GENERATOR_VERSION = 4  # bump when the generator's output for a given config changes

Schema = TypeVar("Schema")


@dataclass
class SceneParams:
    scenes: list[str] = MISSING
    texture: float = MISSING
    lane_width: float = MISSING
    pitch_std_deg: float = MISSING
    pitch_hz: float = MISSING


@dataclass
class Condition:
    scene: SceneParams = MISSING
    light: Light = MISSING
    aps: ApsParams = MISSING
    dvs: DvsParams = MISSING


@dataclass
class Size:
    """How much a synthetic dataset holds: ``recordings_per_subset`` recordings of ``seconds`` per condition."""

    seed: int = MISSING
    seconds: float = MISSING
    recordings_per_subset: int = MISSING
    conditions: list[str] = field(default_factory=lambda: MISSING)


@contextmanager
def _hydra_on_conf_dir() -> Iterator[GlobalHydra]:
    """Hydra initialised on conf/ for ``compose``; a running app's global Hydra is put aside and restored."""
    running = GlobalHydra.instance().hydra if GlobalHydra.instance().is_initialized() else None
    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module=CONF_PACKAGE, version_base="1.3"):
            yield GlobalHydra.instance()
    finally:
        if running is not None:
            GlobalHydra.instance().clear()
            GlobalHydra.instance().initialize(running)


def compose_config(config_name: str, overrides: Sequence[str] = ()) -> DictConfig:
    """``hydra.compose`` of ``config_name`` (e.g. ``"synth"``, ``"train"``) from conf/ with command-line overrides."""
    with _hydra_on_conf_dir():
        return compose(config_name, overrides=list(overrides))


def condition_names() -> list[str]:
    """The condition configs of conf/synth/condition."""
    with _hydra_on_conf_dir() as gh:
        return gh.config_loader().get_group_options(CONDITION_GROUP)


def condition_config(name: str) -> DictConfig:
    """The composed (defaults-list inheritance applied) config of the condition called ``name``."""
    try:
        cfg = compose_config(f"{CONDITION_GROUP}/{name}")
    except MissingConfigException:
        known = ", ".join(condition_names())
        raise ValueError(
            f"unknown condition '{name}' (no {CONDITION_GROUP}/{name}.yaml; choose from {known})"
        ) from None
    return OmegaConf.create(OmegaConf.to_container(OmegaConf.select(cfg, CONDITION_GROUP.replace("/", "."))))


def validate(schema: type[Schema], cfg: Any, source: str) -> Schema:
    """``cfg`` as a ``schema`` object; an unknown, missing or mistyped key is a ValueError naming ``source``."""
    try:
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(schema), cfg))
    except OmegaConfBaseException as exc:
        where = f" (at {exc.full_key})" if getattr(exc, "full_key", None) else ""
        reason = str(exc).splitlines()[0]
        raise ValueError(f"{source}: invalid {schema.__name__.lower()} config: {reason}{where}") from None


def validate_condition(cfg: Any, source: str) -> Condition:
    """A composed condition config (a mapping) as a checked ``Condition``."""
    cond = validate(Condition, cfg, source)
    check_scenes(cond.scene.scenes, source)
    return cond


def validate_size(cfg: Any, source: str, conditions: Sequence[str]) -> Size:
    """A size definition as a checked ``Size`` whose conditions are lighting subsets among ``conditions``."""
    size = validate(Size, cfg, source)
    if size.seconds <= 0 or not 1 <= size.recordings_per_subset <= 100:
        raise ValueError(f"{source}: seconds must be > 0 and recordings_per_subset in 1..100")
    if len(set(size.conditions)) != len(size.conditions):
        raise ValueError(f"{source}: a condition is listed twice in {size.conditions}")
    for c in size.conditions:
        if c not in SUBSETS:
            raise ValueError(f"{source}: condition '{c}' is not a lighting subset ({', '.join(SUBSETS)})")
        if c not in conditions:
            raise ValueError(f"{source}: condition '{c}' is not configured (have {', '.join(conditions)})")
    return size


def load_condition(condition: str | Mapping | Condition) -> Condition:
    """A validated condition: a name of conf/synth/condition, a mapping of parameters (``base: <name>`` to extend a
    named one), or a ``Condition`` (returned as is). Unknown names, unknown or missing parameters raise ValueError."""
    if isinstance(condition, Condition):
        return condition
    if isinstance(condition, str):
        return validate_condition(condition_config(condition), f"condition '{condition}'")
    if not isinstance(condition, Mapping | DictConfig):
        raise ValueError(f"condition must be a name or a mapping, got {type(condition).__name__}")
    cfg = OmegaConf.create(dict(condition))
    base = cfg.pop("base", None)
    return validate_condition(OmegaConf.merge(condition_config(base), cfg) if base else cfg, "condition mapping")
