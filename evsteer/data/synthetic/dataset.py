"""The synthetic dataset component: a size's recordings under the configured conditions plus the manifest, made once.

``conf/dataset/synthetic.yaml`` instantiates ``SyntheticDataset``; ``manifest_path(subsets)`` makes the recordings of
the subsets asked for on first use (a table of day_sun waits for day_sun only). Each manifest entry carries the hash of
everything that determines its bytes (generator version, size definition, its subset's condition); a recording is
valid where the manifest lists it with the current hash. Recordings are written under temporary names and renamed,
and a recording about to be made again leaves the manifest first, so a killed run leaves at most temporary files
(removed by the next run) and no manifest entry that could vouch for them. Parallel jobs on one ``root`` make each
recording once: a lock per recording (``<root>/.locks/``), and the manifest merged under its own lock.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import ClassVar

from omegaconf import DictConfig, OmegaConf

from evsteer.common import (
    check_free_space,
    locked,
    make_once,
    parallel_map,
    remove_stale_temporaries,
    resolve_n_jobs,
    stable_hash,
)
from evsteer.data.manifest import (
    SUBSETS,
    ManifestDataset,
    ManifestEntry,
    ManifestError,
    read_manifest,
    write_manifest,
)
from evsteer.data.synthetic.config import GENERATOR_VERSION, Condition, Size, validate_condition, validate_size
from evsteer.data.synthetic.recording import generate_recording, recording_name

# Bytes a recording takes per second of driving, per subset: the largest rate among the default size's seven 120-s
# recordings and the smoke size's 6-s one of each subset at generator version 4 (the night's events and lamps make
# the most). A subset of another name is taken at the largest. The disk check before generation uses them.
RECORDING_BYTES_PER_S = {"day": 8.7e6, "day_sun": 8.6e6, "evening": 7.8e6, "night": 12.9e6}

log = logging.getLogger(__name__)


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

    def subset_hash(self, subset: str) -> str:
        """Hash of what determines the bytes of one subset's recordings: generator version, the size's seed and
        recording length, and that subset's condition. Changing one condition leaves the other subsets' recordings
        valid, and more recordings per subset leave the first ones valid."""
        size = self.size_definition
        what = {"version": GENERATOR_VERSION, "seed": size.seed, "seconds": size.seconds}
        return stable_hash({**what, "condition": asdict(self.conditions[subset])})

    def _subsets(self, subsets: Sequence[str] | None) -> list[str]:
        made = list(self.size_definition.conditions)
        if subsets is None:
            return made
        for subset in subsets:
            if subset not in made:
                raise ValueError(f"dataset.sizes.{self.size}: no subset '{subset}' (it makes {', '.join(made)})")
        return [c for c in made if c in subsets]

    def plan(self, subsets: Sequence[str] | None = None) -> list[Job]:
        """The recordings of ``subsets`` (default: all the size makes), in a fixed order; recording i of a subset gets
        seed = size seed * 1000 + 100 * (the subset's index in SUBSETS) + i, so a larger size of a subset holds the
        recordings of a smaller one and every subset is made on its own."""
        size, jobs = self.size_definition, []
        for subset in self._subsets(subsets):
            for i in range(size.recordings_per_subset):
                seed = size.seed * 1000 + 100 * SUBSETS.index(subset) + i
                jobs.append(Job(recording_name(seed), subset, seed, float(size.seconds)))
        return jobs

    def _valid_entries(self) -> list[ManifestEntry]:
        """The manifest's entries that are on disk and were made with the current config of their subset (a larger
        size's extra recordings among them: a smaller size of the same seed leaves them be)."""
        try:
            entries = read_manifest(self.manifest)
        except ManifestError:
            return []
        made = set(self.size_definition.conditions)
        return [
            e for e in entries if e.subset in made and e.file.is_file() and e.config_hash == self.subset_hash(e.subset)
        ]

    def entries(self, subsets: Sequence[str] | None = None) -> list[ManifestEntry]:
        """The planned recordings of ``subsets`` (default: all), made first where missing or stale."""
        planned = {j.file for j in self.plan(subsets)}
        return [e for e in super().entries(subsets) if e.file.name in planned]

    def is_complete(self, subsets: Sequence[str] | None = None) -> bool:
        """Whether ``root`` holds the recordings of ``subsets`` (default: all) made with the current config."""
        valid = {e.file.resolve() for e in self._valid_entries()}
        return all((self.root / j.file).resolve() in valid for j in self.plan(subsets))

    def estimated_bytes(self, jobs: Sequence[Job]) -> int:
        """About how many bytes the recordings of ``jobs`` take (``RECORDING_BYTES_PER_S``)."""
        largest = max(RECORDING_BYTES_PER_S.values())
        return int(sum(j.seconds * RECORDING_BYTES_PER_S.get(j.subset, largest) for j in jobs))

    def missing(self, subsets: Sequence[str] | None = None, force: bool = False) -> list[Job]:
        """The planned recordings of ``subsets`` (default: all) that are to be made: missing or made with another
        config (``force``: all)."""
        return _to_make(self.plan(subsets), [] if force else self._valid_entries())

    def check_space(self, todo: Sequence[Job]) -> None:
        """Refuse to make ``todo`` where ``root``'s disk lacks their estimated bytes (those they replace count as
        free)."""
        replaced = sum((self.root / j.file).stat().st_size for j in todo if (self.root / j.file).is_file())
        what = f"generating {len(todo)} recording(s) of {self.name}/{self.size}"
        check_free_space({self.root: self.estimated_bytes(todo) - replaced}, what)

    def generate(self, subsets: Sequence[str] | None = None, *, force: bool = False, preview: bool = False) -> Path:
        """The manifest's path, after making the recordings of ``subsets`` (default: all) that are missing or were
        made with another config (``force``: all of them again). The manifest lists only valid recordings at any
        time, the others' too. ``preview`` also writes ``<recording>.png`` where missing. Nothing starts where the
        disk lacks the space the recordings need (``DiskSpaceError``).

        Jobs that share ``root`` make each recording once (``common.make_once``: a lock per recording): a job that
        needs a recording another job is making waits for it and uses it, and jobs that need different subsets
        make theirs at the same time, each merging its entries into the manifest under the manifest's lock."""
        jobs = self.plan(subsets)
        n_jobs = resolve_n_jobs(self.n_jobs, "dataset.n_jobs")
        valid = self._valid_entries()
        todo = _to_make(jobs, [] if force else valid)
        done = {j.file for j in jobs} - {j.file for j in todo}
        if preview:
            for job in jobs:
                if job.file in done and not (self.root / job.file).with_suffix(".png").is_file():
                    _make_preview(self.root / job.file)
        if not todo:
            return self.manifest
        self.check_space(todo)
        self.root.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(self.root)
        self._remove_strays(valid)
        if force:  # from here on the manifest vouches only for the recordings that stay, or that another job remade
            self._update_manifest(drop={j.file for j in todo})
        make_once(
            todo, lambda job: self.root / job.file, self._unmade, lambda mine: self._make_all(mine, n_jobs, preview)
        )
        return self.manifest

    def _remove_strays(self, valid: Sequence[ManifestEntry]) -> None:
        """Remove the recordings in ``root`` that are neither valid nor planned: made with another config."""
        listed = {e.file.name for e in valid} | {j.file for j in self.plan()}
        for stray in self.root.glob("rec*.hdf5"):
            if stray.name not in listed:
                stray.unlink(missing_ok=True)

    def _unmade(self, jobs: Sequence[Job]) -> list[Job]:
        """The ``jobs`` whose recording the manifest does not list as valid now (asked again under their locks)."""
        return _to_make(jobs, self._valid_entries())

    def _make_all(self, jobs: list[Job], n_jobs: int, preview: bool) -> None:
        """Make the recordings of ``jobs`` in ``n_jobs`` processes (their locks held): out of the manifest first, so
        that a killed run leaves no entry that vouches for a half-made recording, and into it when made."""
        self._update_manifest(drop={j.file for j in jobs})
        for job in jobs:
            log.info("generating %s", self.root / job.file)
        work = [(self.root, job, self.conditions[job.subset], 1 + i % n_jobs, preview) for i, job in enumerate(jobs)]
        parallel_map(_make, work, n_jobs, desc=f"{self.name}/{self.size}", unit="rec")
        self._update_manifest(
            add=[
                ManifestEntry(self.root / j.file, j.subset, j.seed, j.seconds, self.subset_hash(j.subset)) for j in jobs
            ]
        )

    def _update_manifest(self, drop: set[str] = frozenset(), add: Sequence[ManifestEntry] = ()) -> None:
        """Rewrite the manifest (atomically, under its lock) from what it lists as valid now, less the recordings
        named in ``drop`` and those of ``add``, plus ``add``: read again under the lock, so that the entries that
        jobs making other recordings wrote meanwhile stay."""
        replaced = set(drop) | {e.file.name for e in add}
        with locked(self.manifest):
            entries = [e for e in self._valid_entries() if e.file.name not in replaced] + list(add)
            if entries:
                write_manifest(self.manifest, sorted(entries, key=lambda e: e.seed))
            else:
                self.manifest.unlink(missing_ok=True)

    def manifest_path(self, subsets: Sequence[str] | None = None) -> Path:
        """The manifest, after making the recordings of ``subsets`` (default: all) that are missing or stale."""
        return self.generate(subsets)


def _to_make(jobs: Sequence[Job], valid: Sequence[ManifestEntry]) -> list[Job]:
    """The ``jobs`` whose recording is not among the ``valid`` manifest entries."""
    done = {e.file.name for e in valid}
    return [j for j in jobs if j.file not in done]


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
