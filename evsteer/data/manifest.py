"""Dataset manifests: which raw recordings a dataset holds and the lighting subset of each.

A manifest is a CSV file (``manifest.csv``) with columns ``file, subset, seed, duration_s, config_hash`` and an
optional ``rotate180`` (0/1/true/false, empty = the dataset's ``rotate180``: recordings made with the camera upside
down, as many summer-2017 DDD20 ones were) and optional ``cut_start_s, cut_end_s`` (seconds of the recording left
out at its start and at its end, empty = none: the frame cuts of Hu et al. 2020); ``file`` is relative to the
manifest's folder (or absolute). Synthetic datasets write one; for real DDD17 data the user writes it (seed and
config_hash left empty), since no public per-recording subset list exists. ``conf/dataset/ddd20.csv`` lists the 30
DDD20 recordings of Hu et al., found in the folder ``dataset.root`` names (``dataset=ddd20``).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from importlib.resources import files
from pathlib import Path
from typing import ClassVar

from evsteer.common import atomic_path
from evsteer.errors import UserError

SUBSETS = ("day", "day_sun", "evening", "night")
ALL = "all"
COLUMNS = ("file", "subset", "seed", "duration_s", "config_hash")
CUT_COLUMNS = ("cut_start_s", "cut_end_s")
PACKAGE_SCHEME = "pkg://"  # a manifest shipped in a package: pkg://evsteer.conf/dataset/ddd20.csv
FLAGS = {"0": False, "1": True, "false": False, "true": True}


class ManifestError(UserError, ValueError):
    """A manifest that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class ManifestEntry:
    file: Path
    subset: str
    seed: int | None = None
    duration_s: float | None = None
    config_hash: str | None = None
    rotate180: bool | None = None  # None: as the dataset says
    cut_start_s: float | None = None  # seconds left out at the start (None: none)
    cut_end_s: float | None = None  # seconds left out at the end (None: none)

    @property
    def cuts_s(self) -> tuple[float, float]:
        """(seconds at the start, seconds at the end) left out of the recording."""
        return (self.cut_start_s or 0.0, self.cut_end_s or 0.0)


def _flag(value: str | None, what: str, where: str) -> bool | None:
    text = (value or "").strip()
    if not text:
        return None
    if text.lower() not in FLAGS:
        raise ManifestError(f"{where}: {what} '{text}' is not one of {', '.join(FLAGS)}")
    return FLAGS[text.lower()]


def _rows(path: Path) -> Iterator[tuple[int, dict[str, str]]]:
    """(line number, row) of a manifest, values stripped; a UTF-8 BOM, CRLF line ends and spaces after the commas
    (as spreadsheets write them) are read as the same manifest."""
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.DictReader(f, skipinitialspace=True)
        reader.fieldnames = [name.strip() for name in reader.fieldnames or ()]
        missing = {"file", "subset"} - set(reader.fieldnames)
        if missing:
            raise ManifestError(f"{path}: missing column(s) {sorted(missing)} (expected {', '.join(COLUMNS)})")
        for row in reader:
            yield reader.line_num, {k: (v or "").strip() for k, v in row.items() if k is not None}


def _cut(value: str | None, what: str, where: str) -> float | None:
    text = (value or "").strip()
    if not text:
        return None
    try:
        seconds = float(text)
    except ValueError:
        seconds = -1.0
    if not 0.0 <= seconds < float("inf"):
        raise ManifestError(f"{where}: {what} '{text}' is not a number of seconds >= 0")
    return seconds


def _entry(path: Path, line: int, row: dict[str, str], folder: Path) -> ManifestEntry:
    where = f"{path}:{line}"
    if not row["file"]:
        raise ManifestError(f"{where}: the file column is empty; name the recording, or delete the row")
    if row["subset"] not in SUBSETS:
        raise ManifestError(f"{where}: subset '{row['subset']}' is not one of {', '.join(SUBSETS)}")
    try:
        seed = int(row["seed"]) if row.get("seed") else None
        duration = float(row["duration_s"]) if row.get("duration_s") else None
    except ValueError as exc:
        raise ManifestError(f"{where}: {exc}") from None
    rotate = _flag(row.get("rotate180"), "rotate180", where)
    cuts = [_cut(row.get(column), column, where) for column in CUT_COLUMNS]
    return ManifestEntry(
        folder / row["file"], row["subset"], seed, duration, row.get("config_hash") or None, rotate, *cuts
    )


def _refuse_duplicates(path: Path, entries: Sequence[tuple[int, ManifestEntry]]) -> None:
    lines: dict[Path, list[int]] = {}
    for line, entry in entries:
        lines.setdefault(entry.file.resolve(), []).append(line)
    for file, at in lines.items():
        if len(at) > 1:
            raise ManifestError(
                f"{path}: {file.name} is listed {len(at)} times (lines {', '.join(map(str, at))}); keep one row"
            )


def read_manifest(path: str | os.PathLike, folder: str | os.PathLike | None = None) -> list[ManifestEntry]:
    """Entries of a manifest, with ``file`` resolved against ``folder`` (default: the manifest's folder); a file
    listed twice is refused."""
    path = Path(path)
    if not path.is_file():
        absent = "" if path.parent.is_dir() else f" (no folder {path.parent})"
        raise ManifestError(
            f"{path}: no manifest file{absent}; point dataset.root (or dataset.manifest) at the recordings' folder, "
            "and write manifest.csv there (columns: file, subset; see README)"
        )
    base = path.parent if folder is None else Path(folder)
    entries = [(line, _entry(path, line, row, base)) for line, row in _rows(path)]
    if not entries:
        raise ManifestError(f"{path}: the manifest lists no recordings")
    _refuse_duplicates(path, entries)
    return [entry for _, entry in entries]


def write_manifest(path: str | os.PathLike, entries: Iterable[ManifestEntry]) -> Path:
    """Write a manifest atomically (temporary name, then rename); files are stored relative to its folder.

    The ``rotate180`` and cut columns are written only when some entry sets them."""
    path = Path(path)
    entries = list(entries)
    rotation = any(e.rotate180 is not None for e in entries)
    cutting = any(e.cut_start_s is not None or e.cut_end_s is not None for e in entries)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS + ("rotate180",) * rotation + CUT_COLUMNS * cutting)
        for e in entries:
            file = Path(e.file)
            rel = os.path.relpath(file, path.parent) if file.is_absolute() else str(file)
            writer.writerow(
                [
                    rel,
                    e.subset,
                    "" if e.seed is None else e.seed,
                    "" if e.duration_s is None else f"{e.duration_s:g}",
                    e.config_hash or "",
                ]
                + ([] if not rotation else ["" if e.rotate180 is None else int(e.rotate180)])
                + ([] if not cutting else ["" if v is None else repr(float(v)) for v in (e.cut_start_s, e.cut_end_s)])
            )
    return path


def select_subset(
    entries: Sequence[ManifestEntry], subset: str, source: str | os.PathLike = "manifest"
) -> list[ManifestEntry]:
    """Entries of one lighting subset, or all of them for ``"all"``."""
    if subset != ALL and subset not in SUBSETS:
        raise ManifestError(f"{source}: unknown subset '{subset}' (choose from {', '.join(SUBSETS + (ALL,))})")
    chosen = [e for e in entries if subset == ALL or e.subset == subset]
    if not chosen:
        present = sorted({e.subset for e in entries})
        raise ManifestError(f"{source}: no recordings of subset '{subset}' (subsets present: {', '.join(present)})")
    return chosen


def manifest_location(location: str | os.PathLike) -> Path:
    """The manifest file at ``location``: ``pkg://<package>/<path>`` is a file shipped inside an installed package
    (the DDD20 template), anything else a path."""
    text = str(location)
    if not text.startswith(PACKAGE_SCHEME):
        return Path(location)
    package, _, inner = text[len(PACKAGE_SCHEME) :].partition("/")
    try:
        return Path(str(files(package))) / inner
    except ModuleNotFoundError:
        raise ManifestError(f"{text}: no package '{package}' to read the manifest from") from None


def found_by_name(entries: Sequence[ManifestEntry], folder: Path) -> list[ManifestEntry]:
    """The entries, each one whose file is not where the manifest says taken from the one file of its name in the
    subfolders of ``folder`` (a recordings folder kept in folders of its own, such as one per day of driving);
    left as they are where no file has the name, so that the missing files are reported together."""
    if all(e.file.exists() for e in entries) or not folder.is_dir():
        return list(entries)
    by_name: dict[str, list[Path]] = {}
    for path in sorted(folder.rglob("*.hdf5")):
        by_name.setdefault(path.name, []).append(path)
    chosen = []
    for e in entries:
        candidates = [] if e.file.exists() else by_name.get(e.file.name, [])
        if len(candidates) > 1:
            raise ManifestError(
                f"{folder}: {e.file.name} is there {len(candidates)} times ({', '.join(map(str, candidates))}); "
                "keep one, or list it by its path"
            )
        chosen.append(replace(e, file=candidates[0]) if candidates else e)
    return chosen


class ManifestDataset:
    """A dataset of raw recordings listed in a manifest (``dataset=ddd17``, ``dataset=ddd20`` or
    ``dataset=manifest``); the config node ``dataset`` instantiates it (or a subclass, such as the synthetic
    dataset) by ``_target_``."""

    kind: ClassVar[str] = "manifest"

    def __init__(
        self,
        name: str,
        manifest: str | os.PathLike,
        root: str | os.PathLike | None = None,
        size: str | None = None,
        rotate180: bool = False,
        recordings: str | os.PathLike | None = None,
    ) -> None:
        """``size`` is the synthetic dataset's size that a training preset may set (``preset=smoke``); recordings
        listed in a manifest are as long as they are, so it is accepted and unused here. ``rotate180`` is read for
        the entries whose ``rotate180`` column is empty or absent. ``recordings`` is the folder the manifest's
        relative file names are found in (default: the manifest's own folder; a file not there is looked for by
        its name in its subfolders), for a manifest kept apart from the data, as ``conf/dataset/ddd20.csv``."""
        if not isinstance(rotate180, bool):
            raise ManifestError(f"dataset.rotate180 must be true or false, got {rotate180!r}")
        self.name, self.manifest = name, manifest_location(manifest)
        self.root = None if root is None else Path(root)
        self.rotate180 = rotate180
        self.recordings = None if recordings is None else Path(recordings)

    def manifest_path(self, subsets: Sequence[str] | None = None) -> Path:
        """The manifest file (a subclass may first make the recordings of ``subsets``, default all)."""
        return self.manifest

    def entries(self, subsets: Sequence[str] | None = None) -> list[ManifestEntry]:
        """The manifest's entries, each with its rotation decided (the dataset's where the manifest leaves it)."""
        entries = read_manifest(self.manifest_path(subsets), self.recordings)
        if self.recordings is not None:
            entries = found_by_name(entries, self.recordings)
        return [e if e.rotate180 is not None else replace(e, rotate180=self.rotate180) for e in entries]

    def require_files(self, entries: Sequence[ManifestEntry]) -> None:
        """Refuse (``ManifestError``) entries whose recordings are missing, naming the folder they were looked for
        in and the key that moves it (for a manifest kept apart from its recordings, such as DDD20's)."""
        missing = [e.file for e in entries if not e.file.is_file()]
        if not missing or self.recordings is None:
            return
        where = "" if self.recordings.is_dir() else ", a folder that does not exist"
        raise ManifestError(
            f"{self.manifest}: {len(missing)} of the {len(entries)} recordings chosen are not in {self.recordings}"
            f"{where} or its subfolders (first: {missing[0].name}): point dataset.root at the folder that holds them"
        )
