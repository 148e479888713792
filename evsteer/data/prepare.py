"""The front door of preparation: a dataset, a subset, a representation and the protocol in, samples out."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from evsteer.data.cache import ensure_caches
from evsteer.data.manifest import ALL, select_subset
from evsteer.data.protocol import assemble
from evsteer.data.representations import Representation
from evsteer.data.samples import PreparedData
from evsteer.data.settings import PreparationError, protocol, recording_spec

__all__ = ["PreparationError", "PreparedData", "prepare"]


def component(node: DictConfig) -> Any:
    """The object that a config node's ``_target_`` builds; an invalid setting raises its own error (a
    ``ValueError`` naming the key), not Hydra's wrapper around it."""
    try:
        return instantiate(node)
    except InstantiationException as exc:
        if isinstance(exc.__cause__, ValueError):
            raise exc.__cause__ from None
        raise


def prepare(dataset: DictConfig, subset: str, modality: DictConfig, preparation: DictConfig) -> PreparedData:
    """Prepared samples of ``subset`` of the ``dataset`` node for the ``modality`` node (a representation, by
    ``_target_``) under the ``preparation`` node, preparing (in parallel) only the recordings whose cache is
    missing or damaged. A synthetic dataset is generated on first use by its own component. Splits with NaN or
    constant labels are refused here (``PreparedData.check_labels``), before anything trains on them."""
    representation: Representation = component(modality)
    prep: Mapping = OmegaConf.to_container(preparation, resolve=True)
    spec = recording_spec(prep, representation)
    rules = protocol(prep)
    source = component(dataset)
    subsets = None if subset == ALL else [subset]
    manifest = source.manifest_path(subsets)
    chosen = select_subset(source.entries(subsets), subset, source=manifest)
    source.require_files(chosen)
    files = [Path(e.file) for e in chosen]
    cache_dir = Path(prep["cache_dir"])
    rotations = [bool(e.rotate180) for e in chosen]
    caches, timing = ensure_caches(files, spec, representation, cache_dir, prep["n_jobs"], rotations)
    cuts = [e.cuts_s for e in chosen]
    data = assemble(caches, spec, representation, rules, cuts)
    data.info.update(
        {
            "dataset": str(dataset.name),
            "manifest": str(manifest),
            "subset": subset,
            "recordings": [str(f) for f in files],
            "subsets": [e.subset for e in chosen],
            "rotate180": rotations,
            "cuts_s": cuts,
            "cache_dir": str(cache_dir),
            "prepared_now": len(timing) > 0,
            "prepare_timing_s": timing,
            "config": {"modality": OmegaConf.to_container(modality, resolve=True), "preparation": prep},
        }
    )
    data.check_labels()
    return data
