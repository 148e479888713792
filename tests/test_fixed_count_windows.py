"""Windows of N events (``modality.window_events``): the grid, the cached counts and labels, the protocol on
irregular windows, the unchanged keys of T-ms caches, the refusals, and a smoke run."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf
from prepare_helpers import compose_cfg, prepare_config, steering_at, write_dataset

from evsteer.data.cache import WindowGrid, every_nth, prepare_recording, window_grid
from evsteer.data.ddd17 import Recording, RecordingError
from evsteer.data.representations import EventCounts
from evsteer.data.representations.cells import window_bounds
from evsteer.data.settings import PreparationError, RecordingSpec, recording_spec
from evsteer.errors import one_line
from evsteer.schema import RangeError, check_ranges
from evsteer.tables.spec import compose_job as compose_train
from evsteer.training.train import train

N = 250  # 50 ms on average at the 5 kHz of the drives below
SIZE = [65, 173]  # divides the sensor: the counts are summed into cells, none lost
FIXED = ("modality=events_fixed_count", f"modality.window_events={N}", f"preparation.output_size={SIZE}")
DATASETS = ("counts", "count_hist", "t_start_us", "t_end_us", "steering_deg", "speed_kmh", "label_valid")


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """Two 7 s drives of 5000 random events/s prepared into N-event windows, with a 0.5 s guard."""
    root = tmp_path_factory.mktemp("fixed")
    manifest = write_dataset(root / "drives", n=2, seconds=7.0, rate_hz=5_000)
    cfg = compose_cfg(manifest, root / "cache", *FIXED, "preparation.split.guard_s=0.5")
    return cfg, prepare_config(cfg)


@dataclasses.dataclass(frozen=True)
class First:
    """The first recording of ``prepared``: its events in its host span, its cache file, spec and representation."""

    events: np.ndarray
    cache: Path
    spec: RecordingSpec
    representation: EventCounts

    @property
    def recording(self) -> str:
        with h5py.File(self.cache, "r") as f:
            return str(f.attrs["recording"])


@pytest.fixture(scope="module")
def first(prepared) -> First:
    cfg, data = prepared
    with Recording(data.info["recordings"][0]) as rec:
        events = rec.events(*rec.host_span_us)
    representation = instantiate(cfg.modality)
    spec = recording_spec(OmegaConf.to_container(cfg.preparation, resolve=True), representation)
    return First(events, Path(data.info["cache_files"][0]), spec, representation)


def read_cache(path: Path) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        return {name: f[name][()] for name in DATASETS}


def reference_edges(stamps: np.ndarray, n: int) -> list[int]:
    """The stamps of events 0, n, 2n, ..., one event at a time."""
    edges = []
    for i, t in enumerate(stamps.tolist()):
        if i % n == 0:
            edges.append(t)
    return edges


@pytest.mark.parametrize("n", [1, 3, 7, 100])
def test_every_nth_of_a_stream_read_in_any_pieces_is_that_of_the_whole(n):
    rng = np.random.default_rng(n)
    stamps = np.sort(rng.integers(0, 10**6, 997))
    cuts = np.sort(rng.integers(0, len(stamps), 12))  # some pieces empty
    picked, total = every_nth(np.split(stamps, cuts), n)
    assert picked.tolist() == reference_edges(stamps, n) and total == len(stamps) and picked.dtype == np.int64


def test_the_grid_of_one_window_length_is_as_before():
    grid = WindowGrid.regular(1_000, 50, 4)
    assert grid.n == 4 and grid.edge(2) == 1_100 and grid.edge(np.array([0, 4])).tolist() == [1_000, 1_200]
    assert grid.t_start.tolist() == [1_000, 1_050, 1_100, 1_150] and grid.t_end.tolist() == [1_050, 1_100, 1_150, 1_200]


def test_windows_follow_the_activity():
    slow, fast = np.arange(0, 10**6, 100), np.arange(10**6, 2 * 10**6, 25)  # 10 k then 40 k events/s
    grid = WindowGrid(every_nth([slow, fast], 500)[0])
    lengths = np.diff(grid.edges)
    assert set(lengths[grid.t_end <= 10**6].tolist()) == {50_000}
    assert set(lengths[grid.t_start >= 10**6].tolist()) == {12_500}


def test_each_window_holds_n_polarity_events_and_ends_at_the_stamp_of_event_kn(first):
    stamps = first.events["t"]
    edges = reference_edges(stamps, N)
    c = read_cache(first.cache)
    assert c["t_start_us"].tolist() == edges[:-1] and c["t_end_us"].tolist() == edges[1:]
    held = c["counts"].sum(axis=(1, 2, 3), dtype=np.int64)
    assert held.tolist() == np.diff(np.searchsorted(stamps, edges)).tolist()  # the events in [t_start, t_end)
    # exactly N, but beside an edge whose stamp events share (they fall in the later window)
    tied = stamps[N * np.arange(1, len(edges)) - 1] == stamps[N * np.arange(1, len(edges))]
    clean = ~tied & ~np.r_[False, tied[:-1]]
    assert clean.mean() > 0.9 and (held[clean] == N).all()
    on = np.diff(np.r_[0, np.cumsum(first.events["p"] == 1)][N * np.arange(len(edges))])
    assert (c["counts"][:, 0].sum(axis=(1, 2), dtype=np.int64)[clean] == on[clean]).all()  # channel 0: ON events


def test_labels_are_the_steering_offset_after_each_window_end(first):
    c = read_cache(first.cache)
    with h5py.File(first.recording, "r") as raw:
        steer, speed = raw["steering_wheel_angle/data"][()], raw["vehicle_speed/data"][()]
    steer, speed = steer[steer[:, 0] > 0], speed[speed[:, 0] > 0]
    ok = c["label_valid"]
    assert ok.all() and first.spec.label_offset_us == 333_333
    t_label = c["t_end_us"] + first.spec.label_offset_us
    np.testing.assert_allclose(c["steering_deg"], np.interp(t_label, steer[:, 0], steer[:, 1]), atol=1e-4)
    np.testing.assert_allclose(c["steering_deg"], steering_at(t_label), atol=1e-4)  # the drive's own steering
    np.testing.assert_allclose(c["speed_kmh"], np.interp(c["t_end_us"], speed[:, 0], speed[:, 1]))


def test_cached_and_served_inputs_have_their_shape_and_dtype(prepared, first):
    _, data = prepared
    c = read_cache(first.cache)
    n = len(c["t_end_us"])
    assert c["counts"].shape == (n, 2, *SIZE) and c["counts"].dtype == np.uint16
    assert c["count_hist"].shape == (n, 2, 256) and c["count_hist"].dtype == np.uint32
    assert c["t_start_us"].dtype == c["t_end_us"].dtype == np.int64
    assert c["steering_deg"].dtype == c["speed_kmh"].dtype == np.float32 and c["label_valid"].dtype == bool
    assert data.input_shape == (2, *SIZE)
    x = data.split("train").inputs(np.arange(4))
    assert x.shape == (4, 2, *SIZE) and x.dtype == np.float32 and 0 <= x.min() and x.max() <= 1 and x.max() > 0
    assert data.info["spec"]["window_events"] == data.info["window_events"] == N and data.info["window_us"] == 0


def test_any_representation_takes_the_same_n_event_windows(first, tmp_path):
    """Grayscale on N-event windows: the grid of the event counts, each window's latest frame at its end."""
    cfg = compose_train(["modality=grayscale", f"modality.window_events={N}", f"preparation.output_size={SIZE}"])
    representation = instantiate(cfg.modality)
    spec = recording_spec(OmegaConf.to_container(cfg.preparation, resolve=True), representation)
    prepare_recording(first.recording, spec, representation, tmp_path / "frames.h5")
    with h5py.File(tmp_path / "frames.h5", "r") as f:
        t_end, frame_t, latest = f["t_end_us"][()], f["frame_t_us"][()], f["frame_index"][:, 0]
    assert t_end.tolist() == read_cache(first.cache)["t_end_us"].tolist()
    have = latest >= 0
    assert have.mean() > 0.9 and (frame_t[latest[have]] <= t_end[have]).all()
    assert (np.r_[frame_t, np.inf][latest[have] + 1] > t_end[have]).all()  # the latest one


@pytest.mark.parametrize("read_span_s, reads", [(0.05, range(100, 10**4)), (100.0, range(2, 3))])
def test_the_read_span_does_not_change_the_cache(first, tmp_path, monkeypatch, read_span_s, reads):
    calls = []
    events = Recording.events
    monkeypatch.setattr(Recording, "events", lambda self, *a: calls.append(a) or events(self, *a))
    spec = dataclasses.replace(first.spec, read_span_us=int(read_span_s * 1e6))
    prepare_recording(first.recording, spec, first.representation, tmp_path / "other.h5")
    assert len(calls) in reads  # the edges' pass and the counts' pass, in many spans or in one each
    other, cached = read_cache(tmp_path / "other.h5"), read_cache(first.cache)
    for name in DATASETS:
        np.testing.assert_array_equal(other[name], cached[name], err_msg=name)


def test_sequences_guards_and_context_work_on_irregular_windows(prepared):
    _, data = prepared
    guard, cycle, train = 500_000, 6_000_000, 4_000_000  # compose_cfg: 4 s train / 2 s test sequences
    caches = [read_cache(Path(p)) for p in data.info["cache_files"]]
    origins = []
    for p in data.info["cache_files"]:
        with h5py.File(p, "r") as f:
            origins.append(int(f.attrs["t_origin_us"]))
    removed = 0
    for name in ("train", "val", "test"):
        samples = data.split(name)
        for r, c in enumerate(caches):
            w = samples.window[samples.recording == r]
            t_start, t_end = c["t_start_us"][w], c["t_end_us"][w]
            assert ((((t_start - origins[r]) % cycle) < train) == (name != "test")).all()
            boundaries = origins[r] + np.sort(np.r_[np.arange(1, 3) * cycle, np.arange(0, 2) * cycle + train])
            inner = boundaries[(boundaries > c["t_start_us"][0]) & (boundaries < c["t_end_us"][-1])]
            reach = (inner[None] > t_start[:, None] - guard) & (inner[None] <= t_end[:, None] - 1 + guard)
            assert not reach.any(), name
    for r, c in enumerate(caches):
        assert (c["t_end_us"][:-1] == c["t_start_us"][1:]).all()  # consecutive: a context is the windows before
        kept = np.concatenate([data.split(s).window[data.split(s).recording == r] for s in ("train", "val", "test")])
        removed += len(c["t_end_us"]) - len(kept)
    assert removed > 0
    samples = data.split("test")
    idx = np.arange(0, len(samples), 7)
    context = samples.context(idx, 3)
    for back in range(3):
        windows = np.maximum(samples.window[idx] - back, samples.store.first_window[samples.recording[idx]])
        np.testing.assert_array_equal(context[:, 2 - back], samples.store.inputs(samples.recording[idx], windows))


KEYS_BEFORE = {  # (key, key read rotated) of the file of ``key_material``, computed at 99566b0, before window_events
    (): ("4e4a09fb98e5945b", "3dff91268c997524"),
    ("preset=smoke",): ("f621f7b93ff19d71", "2c251b05f138b34a"),
    ("preset=smoke", "modality=grayscale"): ("1804e5de08a2abc5", "a75a349c0496a170"),
    ("preparation=released", "modality=diff"): ("adc354da15b57fc5", "2fe06eb587788adc"),
}


def spec_of(overrides: list[str]) -> RecordingSpec:
    cfg = compose_train(overrides)
    return recording_spec(OmegaConf.to_container(cfg.preparation, resolve=True), instantiate(cfg.modality))


@pytest.fixture
def key_material(tmp_path) -> Path:
    """A file of fixed name, size and mtime: all that a cache key reads of a recording."""
    rec = tmp_path / "win_rec.bin"
    rec.write_bytes(b"evsteer" * 100)
    os.utime(rec, ns=(1_700_000_000_000_000_000,) * 2)
    return rec


@pytest.mark.parametrize("overrides", list(KEYS_BEFORE), ids=lambda o: " ".join(o) or "default")
def test_keys_of_t_ms_caches_are_those_of_the_code_before_n_event_windows(key_material, overrides):
    spec = spec_of(list(overrides))
    assert (spec.key(key_material), spec.key(key_material, rotate180=True)) == KEYS_BEFORE[overrides]


def test_n_event_windows_have_keys_of_their_own(key_material):
    keys = {
        spec_of(["modality=events_fixed_count", f"modality.window_events={n}"]).key(key_material) for n in (N, 2 * N)
    }
    assert len(keys | {spec_of([]).key(key_material)}) == 3


@pytest.mark.parametrize("bad", [0, -3, 2.5, "many", True])
def test_a_bad_event_count_is_refused_in_one_line(bad):
    with pytest.raises(PreparationError) as err:
        EventCounts(name="events_fixed_count", window_ms=50, window_events=bad)
    assert one_line(err.value) == f"modality.window_events must be a whole number of events >= 1, got {bad!r}"


def test_the_config_checks_the_event_count():
    check_ranges(compose_train(["modality=events_fixed_count"]))
    with pytest.raises(RangeError) as err:
        check_ranges(compose_train(["modality=events_fixed_count", "modality.window_events=0"]))
    assert one_line(err.value).startswith("modality.window_events=0 is invalid: it must be >= 1")
    with pytest.raises(ConfigCompositionException):
        compose_train(["modality=events_fixed_count", "modality.window_events=2.5"])


def test_an_offset_in_windows_is_refused_for_n_event_windows():
    cfg = compose_train(["modality=events_fixed_count", "preparation=released"])
    with pytest.raises(PreparationError) as err:
        recording_spec(OmegaConf.to_container(cfg.preparation, resolve=True), instantiate(cfg.modality))
    assert "preparation.label_offset_windows has no fixed length in windows of" in one_line(err.value)
    assert "\n" not in one_line(err.value)


def test_more_events_per_window_than_the_recording_holds_is_named(first, tmp_path):
    spec = dataclasses.replace(first.spec, window_events=10**9)
    with pytest.raises(RecordingError, match=r"polarity events in the recording, too few for one window of 1000000000"):
        prepare_recording(first.recording, spec, first.representation, tmp_path / "none.h5")
    assert not (tmp_path / "none.h5").exists()


@pytest.mark.slow  # 30 s of training; CI prepares and serves N-event windows above, and trains other modalities
def test_a_smoke_run_on_n_event_windows_finishes(tmp_path):
    """``evsteer-train preset=smoke modality=events_fixed_count``, in this process (the CLI's own path is tested in
    test_train_pipeline.py), with the fastest model."""
    metrics = train(
        compose_train(
            [
                "preset=smoke",
                "modality=events_fixed_count",
                "model=pilotnet",
                f"paths.root_dir={tmp_path}",
                f"paths.output_dir={tmp_path}/run",
            ]
        )
    )
    assert np.isfinite(metrics["test/rmse_deg"]) and metrics["test/rmse_deg"] > 0
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("synthetic").experiment_id])
    assert run.info.status == "FINISHED" and run.data.tags["modality"] == "events_fixed_count"
    assert run.data.tags["window_events"] == "23000"
    assert run.info.run_name == "pilotnet-random-events_fixed_count23000ev-day_sun-smoke-seed0"
    assert int(run.data.params["prepared.n_test"]) > 0


class TiedStamps:
    """A recording stand-in whose events come ten to a stamp, as in a DAVIS readout burst."""

    path = "tied.hdf5"
    host_span_us = (0, 100)

    def events(self, t0: int, t1: int) -> np.ndarray:
        t = np.repeat(np.arange(0, 100, 10, dtype=np.int64), 10)
        return np.rec.fromarrays([t[(t >= t0) & (t < t1)]], names="t")


def test_more_than_n_events_on_one_stamp_make_no_empty_window(first):
    """Edges at events 0, 4, 8, ... of 10 events per stamp would repeat stamps: the empty windows are left out, so
    every window holds events and the voxel grid and time surface can bound them."""
    spec = dataclasses.replace(first.spec, window_events=4, read_span_us=30)
    grid = window_grid(TiedStamps(), spec, {"window_edges": 0.0})
    assert grid.edges.tolist() == list(range(0, 100, 10))
    stamps = TiedStamps().events(0, 100).t
    assert (np.diff(window_bounds(np.rec.fromarrays([stamps], names="t"), grid.edges)) >= 4).all()


@pytest.mark.parametrize("modality", ["voxel", "time_surface"])
def test_the_ddd20_split_on_n_event_windows_of_the_new_representations(prepared, tmp_path, modality):
    """The fraction split of ``preparation=ddd20`` over N-event windows of a voxel grid or a time surface: every
    split has samples, and within each recording training comes first, then validation, then test."""
    cfg, _ = prepared
    over = [f"modality={modality}", f"modality.window_events={N}", f"preparation.output_size={SIZE}"]
    data = prepare_config(compose_cfg(Path(cfg.dataset.manifest), tmp_path, "preparation=ddd20", *over))
    parts = [data.split(name) for name in ("train", "val", "test")]
    assert min(len(p) for p in parts) > 5
    for r in range(2):
        times = [p.t_us[p.recording == r] for p in parts]
        assert times[0].max() < times[1].min() and times[1].max() < times[2].min()
    x = data.split("test").inputs(np.arange(3))
    assert x.shape == (3, *data.input_shape) and x.shape[2:] == tuple(SIZE) and 0 <= x.min() and x.max() <= 1
