"""The voxel grid and the time surface: against tonic and slow reference loops, their caches, scaling and errors."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import tonic
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from prepare_helpers import compose_cfg, prepare_config, write_dataset

from evsteer.common import SENSOR_HEIGHT as H
from evsteer.common import SENSOR_WIDTH as W
from evsteer.common import stable_hash
from evsteer.data.cache import prepare_recording
from evsteer.data.events import binned_event_histograms, event_histograms
from evsteer.data.representations import TimeSurface, VoxelGrid
from evsteer.data.representations.time_surface import FULL_SCALE, no_events, time_surfaces
from evsteer.data.representations.voxel_grid import as_float16, fit_sample, voxel_grids
from evsteer.data.settings import PreparationError, recording_spec
from evsteer.models.pilotnet import PilotNet
from evsteer.tables.spec import compose_job
from evsteer.training.train import train

SENSOR = (W, H, 2)  # tonic's sensor_size: x, y, polarity
TONIC_DTYPE = np.dtype([("t", np.int64), ("x", np.int64), ("y", np.int64), ("p", np.int64)])


def as_tonic(events: np.ndarray) -> np.ndarray:
    """The events with signed integer fields: tonic's voxel grid sets OFF polarities to -1 in place."""
    out = np.empty(len(events), TONIC_DTYPE)
    for name in TONIC_DTYPE.names:
        out[name] = events[name]
    return out


def tonic_voxels_of_window(events: np.ndarray, t0: int, window_us: int, bins: int) -> np.ndarray:
    """tonic's voxel grid of the events of [t0, t0 + window_us), transformed onto our definition.

    tonic normalises t to [0, B] between the first and the last event it is given (and drops weight that falls
    on bin B); ours normalises t to [0, B - 1] over the window. Both agree when tonic's first event is at t0 and its
    last at t0 + window_us * B / (B - 1): two sentinel pairs there (ON and OFF at one pixel, which cancel in a
    signed grid; the last pair lands on bin B, which tonic drops) fix its normalisation without adding weight."""
    end = t0 + window_us * bins // (bins - 1)
    sentinels = np.array([(t0, 0, 0, 0), (t0, 0, 0, 1)], TONIC_DTYPE)
    closing = np.array([(end, 0, 0, 0), (end, 0, 0, 1)], TONIC_DTYPE)
    given = np.concatenate([sentinels, as_tonic(events), closing])
    return tonic.functional.to_voxel_grid_numpy(given, SENSOR, bins)[:, 0]


@pytest.mark.parametrize("bins", [2, 5])
def test_signed_voxel_grid_equals_tonic_after_its_time_normalisation(make_events, bins):
    """Full sensor, no crop: ours equals tonic's (a float64 sum in the same order) to the last bits of rounding,
    window by window, once tonic's time normalisation is made ours (``tonic_voxels_of_window``)."""
    window = 40_000  # divisible by B - 1, so that the sentinel time is a whole microsecond
    events = make_events(6000, 0, 0.16, seed=bins)
    edges = np.arange(0, 160_001, window)
    ours = voxel_grids(events, edges, bins, "signed", None, (H, W), np.float64)
    assert ours.shape == (4, bins, H, W)
    for k in range(len(edges) - 1):
        inside = events[(events["t"] >= edges[k]) & (events["t"] < edges[k + 1])]
        np.testing.assert_allclose(ours[k], tonic_voxels_of_window(inside, edges[k], window, bins), atol=1e-12)


def test_split_voxel_grid_is_tonic_per_polarity(make_events):
    """``split``: the ON bins are tonic's grid of the ON events, the OFF bins minus tonic's grid of the OFF ones."""
    events = make_events(4000, 0, 0.05, seed=3)
    ours = voxel_grids(events, np.array([0, 50_000]), 3, "split", None, (H, W), np.float64)[0]
    on, off = (tonic_voxels_of_window(events[events["p"] == p], 0, 50_000, 3) for p in (1, 0))
    np.testing.assert_allclose(ours[:3], on, atol=1e-12)
    np.testing.assert_allclose(ours[3:], -off, atol=1e-12)


def slow_voxels(events, edges, bins, polarity, box, size) -> np.ndarray:
    """The definition, one event at a time: the cell holding the pixel's centre, the two nearest bin centres."""
    top, left, crop_h, crop_w = box
    out = np.zeros((len(edges) - 1, bins * (2 if polarity == "split" else 1), *size))
    for k in range(len(edges) - 1):
        for t, x, y, p in zip(*(events[f].tolist() for f in "txyp")):
            if not (edges[k] <= t < edges[k + 1] and top <= y < top + crop_h and left <= x < left + crop_w):
                continue
            row, col = int((y - top + 0.5) / (crop_h / size[0])), int((x - left + 0.5) / (crop_w / size[1]))
            tn = (bins - 1) * (t - edges[k]) / (edges[k + 1] - edges[k])
            low = int(tn)
            base, weight = ((1 - p) * bins, 1.0) if polarity == "split" else (0, 1.0 if p else -1.0)
            out[k, base + low, row, col] += weight * (1 - (tn - low))
            if tn > low:
                out[k, base + low + 1, row, col] += weight * (tn - low)
    return out


@pytest.mark.parametrize("polarity", ["signed", "split"])
def test_cropped_voxel_grid_equals_a_slow_loop(make_events, polarity):
    """With a crop, an output size that does not divide it and windows of different lengths (tonic has no crop)."""
    events = make_events(1500, 1000, 0.1, seed=7)
    edges = np.array([1000, 21_000, 61_000, 101_000])
    box, size = (10, 20, 200, 300), (64, 86)
    ours = voxel_grids(events, edges, 4, polarity, box, size, np.float64)
    np.testing.assert_allclose(ours, slow_voxels(events, edges, 4, polarity, box, size), atol=1e-12)


def test_one_bin_is_the_event_counts(make_events):
    """B = 1: ``split`` is the ON / OFF count histogram, binned as event counts bin; the bins of a signed grid of
    any B add up to ON minus OFF counts (each event's weights sum to 1)."""
    events = make_events(20_000, 0, 0.1)
    edges = np.array([0, 50_000, 100_000])
    box, size = (2, 1, 256, 344), (64, 86)
    counts = binned_event_histograms(events, edges, box, size)
    np.testing.assert_array_equal(voxel_grids(events, edges, 1, "split", box, size), counts)
    full = event_histograms(events, edges).astype(np.float64)
    summed = voxel_grids(events, edges, 5, "signed", None, (H, W), np.float64).sum(axis=1)
    np.testing.assert_allclose(summed, full[:, 0] - full[:, 1], atol=1e-9)


def test_time_surface_equals_tonic(make_events):
    """tonic's time surface at dt = the window and tau is ours exactly where its slices are our windows: they start
    at the first event, it keeps OFF first (p = 0 is plane 0) and, as ours, the events strictly before each end."""
    events = make_events(8000, 5000, 0.3, seed=2)
    t0, window, tau = int(events["t"][0]), 50_000, 20_000.0
    expected = tonic.functional.to_timesurface_numpy(as_tonic(events), SENSOR, window, tau)
    edges = t0 + window * np.arange(len(expected) + 1)
    ours = time_surfaces(events, edges, tau, None, (H, W), dtype=np.float64)
    np.testing.assert_allclose(ours, expected[:, ::-1], rtol=1e-12, atol=0)


def slow_surfaces(events, edges, tau, box, size) -> np.ndarray:
    """The definition per window end: the latest event before it among the pixels of each cell and polarity."""
    top, left, crop_h, crop_w = box
    rows = ((np.arange(crop_h) + 0.5) * size[0] // crop_h).astype(int)
    cols = ((np.arange(crop_w) + 0.5) * size[1] // crop_w).astype(int)
    out = np.zeros((len(edges) - 1, 2, *size))
    for k, t_end in enumerate(edges[1:]):
        latest = np.full((2, *size), -np.inf)
        for t, x, y, p in zip(*(events[f].tolist() for f in "txyp")):
            if t < t_end and top <= y < top + crop_h and left <= x < left + crop_w:
                cell = (1 - p, rows[y - top], cols[x - left])
                latest[cell] = max(latest[cell], t)
        out[k] = np.exp((latest - t_end) / tau)
    return out


def test_cropped_time_surface_equals_a_slow_loop_and_carries_its_state(make_events):
    """With a crop and an output size that does not divide it, and windows without events (tonic has no crop). The
    state passed from one call to the next gives the same surfaces as one call over all windows."""
    events = make_events(800, 0, 0.1, seed=5)
    events = events[(events["t"] < 30_000) | (events["t"] >= 70_000)]  # windows 3 to 6 see no new event
    edges = np.arange(0, 120_001, 10_000)
    box, size, tau = (30, 40, 190, 250), (20, 33), 25_000.0
    whole = time_surfaces(events, edges, tau, box, size, dtype=np.float64)
    np.testing.assert_allclose(whole, slow_surfaces(events, edges, tau, box, size), rtol=1e-12)
    latest = no_events(size)
    pieces = [
        time_surfaces(events[(events["t"] >= lo) & (events["t"] < hi)], edges[a : b + 1], tau, box, size, latest)
        for a, b, lo, hi in ((0, 5, 0, 50_000), (5, 12, 50_000, 120_000))
    ]
    np.testing.assert_allclose(np.concatenate(pieces), whole, rtol=1e-6)
    np.testing.assert_allclose(whole[4:7], whole[3:6] * np.exp(-10_000 / tau), rtol=1e-12)  # decaying, no events


def test_float16_conversion_is_numpys_saturated():
    """The cache's float16 conversion rounds as NumPy's does, subnormals and ties included, but saturates."""
    rng = np.random.default_rng(0)
    edge_cases = [65504, 65519.99, 65520, 1e6, 2**-24, 2**-25, 1.0001 * 2**-25, 3 * 2**-25, 0, 2**-14, 1 + 2**-11]
    values = np.concatenate([rng.normal(size=4000) * scale for scale in (1e-7, 1e-5, 1, 30, 3e4)] + [edge_cases])
    values = np.concatenate([values, -values]).astype(np.float32)
    expected = np.clip(values, -65504, 65504).astype(np.float16)
    np.testing.assert_array_equal(as_float16(values).view(np.uint16), expected.view(np.uint16))


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    root = tmp_path_factory.mktemp("drives")
    return write_dataset(root, n=2), root


def cache_of(manifest, root, modality: str, *overrides: str) -> Path:
    """The cache file of the first recording, prepared by ``prepare_recording`` under the given overrides."""
    cfg = compose_cfg(manifest, root / "cache", f"modality={modality}", *overrides)
    representation = instantiate(cfg.modality)
    prep = OmegaConf.to_container(cfg.preparation, resolve=True)
    spec = recording_spec(prep, representation)
    out = root / f"{modality}-{stable_hash(list(overrides))}.h5"
    prepare_recording(root / "rec0.hdf5", spec, representation, out)
    return out


@pytest.mark.parametrize(
    ("modality", "extra", "dataset", "dtype", "channels"),
    [
        ("voxel", (), "voxels", np.float16, 5),
        ("voxel", ("modality.polarity=split", "modality.bins=3"), "voxels", np.float16, 6),
        ("time_surface", (), "surfaces", np.uint8, 2),
    ],
)
def test_cached_inputs_and_read_spans(drives, modality, extra, dataset, dtype, channels):
    """The cache's dataset, shape and dtype; the same content read 8 windows per span (the time surface's state
    crosses 22 span boundaries) as read 5 s at a time."""
    manifest, root = drives
    with h5py.File(cache_of(manifest, root, modality, *extra)) as f:
        stored = f[dataset][:]
        assert stored.dtype == dtype and stored.shape == (len(f["t_end_us"]), channels, 130, 173)
    tiny = ("preparation.read_span_s=0.4", "preparation.chunk_windows=1")
    with h5py.File(cache_of(manifest, root, modality, *extra, *tiny)) as f:
        np.testing.assert_array_equal(f[dataset][:], stored)
    assert np.any(stored)


@pytest.mark.parametrize(
    ("overrides", "shape", "cls"),
    [
        (("modality=voxel",), (5, 130, 173), VoxelGrid),
        (("modality=voxel", "modality.polarity=split"), (10, 130, 173), VoxelGrid),
        (("modality=time_surface", "modality.tau_ms=20"), (2, 130, 173), TimeSurface),
    ],
)
def test_prepared_inputs_lie_in_0_1(drives, overrides, shape, cls):
    manifest, root = drives
    data = prepare_config(compose_cfg(manifest, root / "cache", *overrides))
    assert data.input_shape == shape
    for name in ("train", "test"):
        inputs = data.split(name).inputs(np.arange(16))
        assert inputs.dtype == np.float32 and inputs.shape == (16, *shape)
        assert inputs.min() >= 0 and inputs.max() <= 1 and inputs.max() > inputs.min()
    representation = data.split("train").store.representation
    assert isinstance(representation, cls)
    if cls is VoxelGrid:
        assert len(representation.clip) == (2 if "split" in overrides[-1] else 1)
        assert len(set(data.info["cache_files"])) == 2


def test_voxel_clip_is_the_percentile_of_an_even_sample(drives):
    """The clip: ``np.percentile`` of the non-zero |values| of the training windows ``fit_sample`` picks, which are
    all of them up to its limit and evenly spaced beyond it."""
    windows = [np.arange(10), np.arange(3, 50, 2)]
    assert [list(w) for w in fit_sample(windows, 100)] == [list(w) for w in windows]
    picked = fit_sample(windows, 5)
    assert sum(map(len, picked)) == 5 and picked[0][0] == 0 and picked[1][-1] == 49
    manifest, root = drives
    cache = cache_of(manifest, root, "voxel")
    with h5py.File(cache) as f:
        values = np.abs(f["voxels"][:10].astype(np.float64))
    fitted = VoxelGrid(name="voxel", window_ms=50, percentile=90).fitted([cache], [np.arange(10)])
    assert fitted.clip == (pytest.approx(np.percentile(values[values > 0], 90)),)


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (("modality=voxel", "modality.bins=0"), "modality.bins"),
        (("modality=voxel", "modality.polarity=both"), "modality.polarity"),
        (("modality=voxel", "modality.percentile=0"), "modality.percentile"),
        (("modality=time_surface", "modality.tau_ms=-5"), "modality.tau_ms"),
    ],
)
def test_bad_setting_is_one_line_naming_its_key(drives, overrides, key):
    manifest, root = drives
    with pytest.raises(PreparationError, match=key) as caught:
        prepare_config(compose_cfg(manifest, root / "refused", *overrides))
    assert "\n" not in str(caught.value) and not (root / "refused").exists()


def test_cache_keys_follow_the_settings_that_decide_them():
    voxel = VoxelGrid(name="voxel", window_ms=50)
    assert voxel.cache_kind != VoxelGrid(name="voxel", window_ms=50, bins=3).cache_kind
    assert voxel.cache_kind != VoxelGrid(name="voxel", window_ms=50, polarity="split").cache_kind
    assert TimeSurface(name="ts", window_ms=50).cache_kind != TimeSurface(name="ts", window_ms=50, tau_ms=10).cache_kind
    assert TimeSurface(name="ts", window_ms=50).scale(np.full((1, 1, 2, 1, 1), 255, np.uint8)).max() == 1.0
    assert FULL_SCALE == 255.0


@pytest.mark.parametrize("modality", ["voxel", "time_surface"])
def test_a_network_takes_the_prepared_inputs(drives, modality):
    """The fast twin of the training smoke test: the input shape the preparation reports builds a network that
    takes its inputs."""
    manifest, root = drives
    data = prepare_config(compose_cfg(manifest, root / "cache", f"modality={modality}"))
    net = PilotNet(data.input_shape).eval()
    with torch.no_grad():
        angles = net(torch.from_numpy(data.split("train").inputs(np.arange(4))))
    assert angles.shape == (4,) and torch.isfinite(angles).all()


@pytest.mark.slow
def test_smoke_training_runs_on_the_new_representations(tmp_path):
    """``evsteer-train preset=smoke modality=voxel`` (and ``time_surface``) finishes with test metrics (several
    minutes on a loaded 2-core machine: the synthetic smoke dataset is generated first)."""
    for modality in ("voxel", "time_surface"):
        cfg = compose_job(
            [
                "preset=smoke",
                f"modality={modality}",
                "model=pilotnet",
                f"paths.root_dir={tmp_path}",
                f"paths.data_dir={tmp_path}/data",
                f"paths.output_dir={tmp_path}/{modality}",
            ]
        )
        metrics = train(cfg)
        assert np.isfinite(metrics["test/rmse_deg"]) and metrics["test/rmse_deg"] > 0
