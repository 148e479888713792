"""Apply the protocol to prepared recordings: sequences, validation, filters, label normalisation, input scaling."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np

from evsteer.data.representations import Representation
from evsteer.data.representations.base import representation_node
from evsteer.data.samples import InputStore, PreparedData, SampleSet
from evsteer.data.settings import CACHE_VERSION, PreparationError, Protocol, RecordingSpec
from evsteer.data.split import (
    VAL_PART,
    LabelNormalizer,
    alternating_sequences,
    choose_validation,
    fraction_parts,
    near_boundary,
    near_other_sequence,
)

SPLITS = ("train", "val", "test")


def usable_span(t_start: np.ndarray, t_end: np.ndarray, cut_s: tuple[float, float], recording: str) -> tuple[int, int]:
    """The time span [first, stop) µs of one recording's windows left by cutting ``cut_s`` = (seconds at the start,
    seconds at the end) off it (a manifest's ``cut_start_s`` and ``cut_end_s``)."""
    first = int(t_start[0]) + int(round(cut_s[0] * 1e6))
    stop = int(t_end[-1]) - int(round(cut_s[1] * 1e6))
    if not ((t_start >= first) & (t_end <= stop)).any():
        raise PreparationError(
            f"{recording}: cutting {cut_s[0]:g} s at the start and {cut_s[1]:g} s at the end leaves no "
            f"whole window of its {(t_end[-1] - t_start[0]) / 1e6:.1f} s; "
            "check cut_start_s and cut_end_s in the manifest"
        )
    return first, stop


def sequences(
    t_start: np.ndarray, t_end: np.ndarray, t_origin: int, span: tuple[int, int], protocol: Protocol
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """By the protocol's split mode, the sequence id of each window of one recording (even: the training portion),
    whether it lies within the guard of another sequence, and whether it is held out for validation by time (the
    fraction split; the alternating one chooses whole sequences later, across recordings)."""
    if protocol.split_mode == "fraction":

        def part(t: np.ndarray) -> np.ndarray:
            return fraction_parts(t, *span, protocol.train_fraction, protocol.val_fraction)

        local_seq = part(t_start)
        return local_seq, near_other_sequence(t_start, t_end, part, protocol.guard_us), local_seq == VAL_PART
    local_seq, _ = alternating_sequences(t_start, t_origin, protocol.train_us, protocol.test_us)
    near = near_boundary(t_start, t_end, t_origin, protocol.train_us, protocol.test_us, protocol.guard_us)
    return local_seq, near, np.zeros(len(t_start), bool)


def input_rows(f: h5py.File, representation: Representation) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """The cached rows each window of the open cache ``f`` reads, one array per part of ``representation``, and
    whether the window has every part's input: what ``InputStore`` serves from (``assemble``, ``evsteer-predict``)."""
    rows = tuple(part.input_rows(f) for part in representation.parts())
    return rows, np.logical_and.reduce([(part_rows >= 0).all(axis=1) for part_rows in rows])


def assemble(
    caches: list[Path],
    spec: RecordingSpec,
    representation: Representation,
    protocol: Protocol,
    cuts_s: Sequence[tuple[float, float]] | None = None,
) -> PreparedData:
    """The train/val/test samples of the cached recordings under ``protocol``, inputs scaled as fitted on the
    training windows; ``cuts_s[i]`` = (seconds, seconds) cut off the start and the end of recording i (none by
    default): its windows there are left out, and a fraction split divides what is left."""
    cuts_s = [(0.0, 0.0)] * len(caches) if cuts_s is None else list(cuts_s)
    columns = defaultdict(list)
    rows_per_recording, first_window = [], []
    sequence_base, sequence_bases = 0, []
    for r, path in enumerate(caches):
        with h5py.File(path, "r") as f:
            t_start, t_end = f["t_start_us"][:], f["t_end_us"][:]
            rows, has_input = input_rows(f, representation)
            if not has_input.any():
                raise PreparationError(f"{f.attrs['recording']}: no window has the {representation.name} input")
            rows_per_recording.append(rows)
            first_window.append(int(np.argmax(has_input)))
            usable = f["label_valid"][:] & has_input
            span = usable_span(t_start, t_end, cuts_s[r], str(f.attrs["recording"]))
            local_seq, near, val_part = sequences(t_start, t_end, int(f.attrs["t_origin_us"]), span, protocol)
            usable &= (t_start >= span[0]) & (t_end <= span[1]) & ~near
            columns["labels_deg"].append(f["steering_deg"][:])
            columns["speed_kmh"].append(f["speed_kmh"][:])
        columns["t_us"].append(t_end)
        columns["recording"].append(np.full(len(t_end), r, np.int32))
        columns["sequence"].append(local_seq + sequence_base)
        columns["window"].append(np.arange(len(t_end), dtype=np.int64))
        columns["is_train"].append(local_seq % 2 == 0)
        columns["val_part"].append(val_part)
        columns["usable"].append(usable)
        sequence_bases.append(sequence_base)
        sequence_base += 2 * (int(local_seq.max()) // 2 + 1)  # ids stay unique across recordings, even = train
    c = {k: np.concatenate(v) for k, v in columns.items()}
    rng = np.random.default_rng(protocol.seed)
    if protocol.split_mode == "fraction":
        val_sequences = np.unique(c["sequence"][c["val_part"] & c["usable"]])
    else:
        train_sequences = np.unique(c["sequence"][c["is_train"] & c["usable"]])
        val_sequences = choose_validation(train_sequences, protocol.val_fraction, rng)
    in_val = np.isin(c["sequence"], val_sequences)
    masks = {
        "train": c["is_train"] & ~in_val & c["usable"],
        "val": in_val & c["usable"],
        "test": ~c["is_train"] & c["usable"],
    }
    selected = {}
    for name in SPLITS:
        idx = np.flatnonzero(masks[name])
        rule = protocol.train_filter if name == "train" else protocol.eval_filter
        selected[name] = idx[rule.keep(c["labels_deg"][idx], c["speed_kmh"][idx], rng)]
    if len(selected["train"]) == 0:
        raise PreparationError(f"no training samples left after the split and filters ({len(caches)} recording(s))")
    train_deg = c["labels_deg"][selected["train"]].astype(np.float64)
    if protocol.mirror > 0:  # mirrored samples carry the negated angles: fit on the distribution actually served
        train_deg = np.concatenate([train_deg, -train_deg])
    normalizer = LabelNormalizer.fit(train_deg, protocol.trim_sigma)

    train = selected["train"]
    train_windows = [c["window"][train[c["recording"][train] == r]] for r in range(len(caches))]
    fitted = representation.fitted(caches, train_windows)
    store = InputStore(caches, fitted, rows_per_recording, np.array(first_window, np.intp))
    splits = {}
    for name, idx in selected.items():
        labels = c["labels_deg"][idx].astype(np.float32)
        splits[name] = SampleSet(
            name=name,
            labels_deg=labels,
            labels_norm=normalizer.normalize(labels),
            speed_kmh=c["speed_kmh"][idx].astype(np.float32),
            t_us=c["t_us"][idx].astype(np.int64),
            recording=c["recording"][idx],
            sequence=c["sequence"][idx],
            window=c["window"][idx],
            store=store,
            mirror=protocol.mirror if name == "train" else 0.0,
        )
    info = {
        "modality": representation.name,
        "window_us": spec.window_us,
        "window_events": spec.window_events,
        "representation": {"class": type(representation).__name__, **asdict(representation)},
        "spec": asdict(spec),
        "protocol": asdict(protocol),
        "cache_files": [str(p) for p in caches],
        "cache_keys": [p.stem.rsplit("-", 1)[-1] for p in caches],
        "cache_version": CACHE_VERSION,
        "label_stats": normalizer.as_dict(),
        **fitted.fit_record(),
        "fitted_representation": representation_node(fitted),
        "n_samples": {k: int(len(v)) for k, v in selected.items()},
        "n_sequences": {k: int(len(np.unique(c["sequence"][v]))) for k, v in selected.items()},
        "val_sequences": val_sequences.tolist(),
        "sequence_base": sequence_bases,  # recording r's sequence ids are its own plus sequence_base[r]
    }
    return PreparedData(splits, normalizer, (representation.channels, *spec.output_size), info)
