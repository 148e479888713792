"""A synthetic dataset: the preset's recordings (one raw file each) plus ``manifest.csv``, made once and reused.

The manifest is written last and carries the hash of everything that determines the bytes (generator version,
preset, condition parameters); a dataset whose manifest lists the planned files with the current hash is
complete. Recordings are written under temporary names and renamed, so a killed run leaves at most temporary
files (removed by the next run) and no manifest that could vouch for them.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

from tqdm import tqdm

from evsteer.data.manifest import SUBSETS, ManifestEntry, ManifestError, read_manifest, write_manifest
from evsteer.data.synthetic.config import config_hash, dataset_config, load_preset
from evsteer.data.synthetic.recording import generate_recording, recording_name

MANIFEST = "manifest.csv"


@dataclass(frozen=True)
class Job:
    file: str
    subset: str
    seed: int
    seconds: float


def plan(preset: str) -> list[Job]:
    """The recordings of a preset, in a fixed order; recording i gets seed = preset seed * 1000 + i."""
    p = load_preset(preset)
    for c in p.conditions:
        if c not in SUBSETS:
            raise ValueError(f"preset '{preset}': condition '{c}' is not a lighting subset ({', '.join(SUBSETS)})")
    jobs = []
    for subset in p.conditions:
        for _ in range(p.recordings_per_subset):
            seed = p.seed * 1000 + len(jobs)
            jobs.append(Job(recording_name(seed), subset, seed, float(p.seconds)))
    return jobs


def is_complete(root: str | os.PathLike, preset: str) -> bool:
    """Whether ``root`` holds the preset's dataset generated with the current config."""
    root = Path(root)
    wanted = config_hash(dataset_config(preset))
    try:
        entries = read_manifest(root / MANIFEST)
    except ManifestError:
        return False
    planned = {j.file for j in plan(preset)}
    return (
        {e.file.name for e in entries} == planned
        and all(e.config_hash == wanted and e.file.is_file() for e in entries)
    )


def _make(root: str, job: Job, slot: int, preview: bool) -> str:
    path = generate_recording(Path(root) / job.file, job.subset, job.seconds, job.seed, progress=True, position=slot)
    if preview:
        _make_preview(path)
    return job.file


def ensure_dataset(root: str | os.PathLike, preset: str = "default", n_jobs: int = 1, *, force: bool = False,
                   preview: bool = False) -> Path:
    """Path of ``<root>/manifest.csv``; (re)generates the dataset unless it is complete with the current config."""
    root = Path(root)
    if n_jobs < 1:
        raise ValueError(f"n_jobs must be >= 1, got {n_jobs}")
    jobs = plan(preset)
    manifest = root / MANIFEST
    if not force and is_complete(root, preset):
        if preview:
            for job in jobs:
                if not (root / job.file).with_suffix(".png").is_file():
                    _make_preview(root / job.file)
        return manifest
    digest = config_hash(dataset_config(preset))
    root.mkdir(parents=True, exist_ok=True)
    manifest.unlink(missing_ok=True)  # from here on the folder vouches for nothing until the new manifest is in
    for leftover in root.glob(".*.tmp*"):
        leftover.unlink()
    planned = {j.file for j in jobs}
    for stale in root.glob("rec*.hdf5"):
        if stale.name not in planned:
            stale.unlink()
    bar = tqdm(total=len(jobs), unit="rec", desc=f"synthetic/{preset}", position=0)
    with bar:
        if n_jobs == 1:
            for job in jobs:
                _make(str(root), job, 1, preview)
                bar.update()
        else:
            with ProcessPoolExecutor(n_jobs, mp_context=get_context("spawn")) as pool:
                futures = [pool.submit(_make, str(root), job, 1 + i % n_jobs, preview) for i, job in enumerate(jobs)]
                for future in as_completed(futures):
                    future.result()
                    bar.update()
    entries = [ManifestEntry(root / j.file, j.subset, j.seed, j.seconds, digest) for j in jobs]
    return write_manifest(manifest, entries)


def _make_preview(path: Path) -> None:
    from evsteer.data.synthetic.preview import write_preview  # matplotlib only when asked for


    write_preview(path)
