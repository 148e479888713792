"""The synthetic dataset component: a size's recordings under the configured conditions plus the manifest, made once.

``conf/dataset/synthetic.yaml`` instantiates ``SyntheticDataset``; ``manifest_path()`` makes the dataset on first use.
The manifest is written last and carries the hash of everything that determines the bytes (generator version, size
definition, the parameters of each condition used); a dataset whose manifest lists the planned files with the current
hash is complete. Recordings are written under temporary names and renamed, so a killed run leaves at most temporary
files (removed by the next run) and no manifest that could vouch for them.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import ClassVar

from omegaconf import DictConfig, OmegaConf

from evsteer.common import leftover_temporaries, parallel_map, resolve_n_jobs, stable_hash
from evsteer.data.manifest import ManifestDataset, ManifestEntry, ManifestError, read_manifest, write_manifest
from evsteer.data.synthetic.config import GENERATOR_VERSION, Condition, Size, validate_condition, validate_size
from evsteer.data.synthetic.recording import generate_recording, recording_name


@dataclass(frozen=True)
class Job:
    file: str
    subset: str
    seed: int
    seconds: float


def _plain(node: Mapping | DictConfig) -> dict:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)


class SyntheticDataset(ManifestDataset):
    """Synthetic recordings of the size ``size`` (a key of ``sizes``) under ``conditions`` (subset -> condition
    parameters), written to ``root`` with their manifest at ``manifest`` by ``n_jobs`` processes (-1: all cores).

    The arguments are the keys of the ``dataset`` config node; they are validated on first use, so that a config
    error is a plain ValueError that names the size or condition."""

    kind: ClassVar[str] = "synthetic"

    def __init__(
        self,
        name: str,
        root: str | os.PathLike,
        manifest: str | os.PathLike,
        size: str,
        sizes: Mapping[str, Mapping],
        conditions: Mapping[str, Mapping],
        n_jobs: int | str = 1,
    ) -> None:
        super().__init__(name, manifest, root)
        self.size, self.n_jobs = str(size), n_jobs
        self._sizes, self._conditions = _plain(sizes), _plain(conditions)

    @cached_property
    def conditions(self) -> dict[str, Condition]:
        """Every configured condition, validated."""
        return {c: validate_condition(cfg, f"dataset.conditions.{c}") for c, cfg in self._conditions.items()}

    @cached_property
    def size_definition(self) -> Size:
        if self.size not in self._sizes:
            raise ValueError(f"dataset.size: unknown size '{self.size}' (choose from {', '.join(sorted(self._sizes))})")
        return validate_size(self._sizes[self.size], f"dataset.sizes.{self.size}", list(self.conditions))

    def config_hash(self) -> str:
        """Hash of what determines the bytes: generator version, size definition, each used condition's parameters."""
        size = self.size_definition
        used = {c: asdict(self.conditions[c]) for c in size.conditions}
        return stable_hash({"version": GENERATOR_VERSION, "size": asdict(size), "conditions": used})

    def plan(self) -> list[Job]:
        """The recordings, in a fixed order; recording i gets seed = size seed * 1000 + i."""
        size, jobs = self.size_definition, []
        for subset in size.conditions:
            for _ in range(size.recordings_per_subset):
                seed = size.seed * 1000 + len(jobs)
                jobs.append(Job(recording_name(seed), subset, seed, float(size.seconds)))
        return jobs

    def is_complete(self) -> bool:
        """Whether ``root`` holds this dataset generated with the current config."""
        try:
            entries = read_manifest(self.manifest)
        except ManifestError:
            return False
        planned = {(self.root / j.file).resolve() for j in self.plan()}
        wanted = self.config_hash()
        return {e.file.resolve() for e in entries} == planned and all(
            e.config_hash == wanted and e.file.is_file() for e in entries
        )

    def generate(self, *, force: bool = False, preview: bool = False) -> Path:
        """The manifest's path; (re)generates the dataset unless it is complete with the current config (or
        ``force``). ``preview`` also writes ``<recording>.png`` where missing."""
        jobs = self.plan()
        n_jobs = resolve_n_jobs(self.n_jobs, "dataset.n_jobs")
        if not force and self.is_complete():
            if preview:
                for job in jobs:
                    if not (self.root / job.file).with_suffix(".png").is_file():
                        _make_preview(self.root / job.file)
            return self.manifest
        digest = self.config_hash()
        self.root.mkdir(parents=True, exist_ok=True)
        self.manifest.unlink(missing_ok=True)  # from here on the folder vouches for nothing until the new manifest
        for leftover in leftover_temporaries(self.root):
            leftover.unlink(missing_ok=True)
        planned = {j.file for j in jobs}
        for stale in self.root.glob("rec*.hdf5"):
            if stale.name not in planned:
                stale.unlink()
        work = [(self.root, job, self.conditions[job.subset], 1 + i % n_jobs, preview) for i, job in enumerate(jobs)]
        parallel_map(_make, work, n_jobs, desc=f"{self.name}/{self.size}", unit="rec")
        entries = [ManifestEntry(self.root / j.file, j.subset, j.seed, j.seconds, digest) for j in jobs]
        return write_manifest(self.manifest, entries)

    def manifest_path(self) -> Path:
        """The manifest, after making the dataset if it is missing or was made with another config."""
        return self.generate()


def _make(work: tuple[Path, Job, Condition, int, bool]) -> str:
    """One recording (and its preview), with a progress bar on line ``slot`` below the dataset's on a terminal only:
    in a log file nested bars are cursor-movement codes."""
    root, job, condition, slot, preview = work
    progress = sys.stderr.isatty()
    path = generate_recording(root / job.file, condition, job.seconds, job.seed, progress=progress, position=slot)
    if preview:
        _make_preview(path)
    return job.file


def _make_preview(path: Path) -> None:
    from evsteer.data.synthetic.preview import write_preview  # matplotlib only when asked for

    write_preview(path)
