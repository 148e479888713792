"""End-to-end preparation on small recordings: samples, labels, split, inputs, context and the Hydra config."""

from __future__ import annotations

import pickle

import h5py
import numpy as np
import pytest
from prepare_helpers import FRAME_PERIOD_US, HOST_ZERO, compose_cfg, prepare_config, steering_at, write_dataset

from evsteer.data.representations import EventCounts, Grayscale, GrayscaleDiff
from evsteer.errors import UserError


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("drives")
    return write_dataset(root, n=2, slow_from_s=4.5), root / "cache"


@pytest.fixture(scope="module")
def events_data(dataset):
    manifest, cache = dataset
    return prepare_config(compose_cfg(manifest, cache))


def test_splits_shapes_and_labels(events_data):
    data = events_data
    assert data.input_shape == (2, 130, 173)
    for name in ("train", "val", "test"):
        s = data.split(name)
        assert len(s) > 0
        for a in (s.labels_deg, s.labels_norm, s.speed_kmh, s.t_us, s.recording, s.sequence, s.window):
            assert a.shape == (len(s),)
        assert s.labels_deg.dtype == np.float32 and s.labels_norm.dtype == np.float32 and s.t_us.dtype == np.int64
        np.testing.assert_allclose(s.labels_deg, steering_at(s.t_us + 333_333), atol=1e-3)  # 1/3 s ahead
        assert np.all(np.abs(s.labels_norm) <= 1)
    assert np.all(np.diff(data.split("test").t_us[data.split("test").recording == 0]) > 0)


def test_alternating_split_validation_and_filters(events_data):
    data = events_data
    train, val, test = (data.split(n) for n in ("train", "val", "test"))

    def phase(s):  # ms into each 6 s cycle (about)
        return ((s.t_us - 50_000 - HOST_ZERO) // 1000) % 6000

    assert np.all(phase(train) < 4100) and np.all(phase(test) >= 3900)
    assert np.all(train.sequence % 2 == 0) and np.all(val.sequence % 2 == 0) and np.all(test.sequence % 2 == 1)
    assert not set(val.sequence) & set(train.sequence)  # validation = whole training sequences
    assert np.all(train.speed_kmh >= 20)
    assert np.any(test.speed_kmh < 20)  # test keeps the slow part
    info = data.info
    assert info["protocol"]["train_filter"]["min_speed_kmh"] == 20 and info["spec"]["window_us"] == 50_000


def test_normalisation_round_trip(events_data):
    data = events_data
    s = data.split("test")
    stats = data.label_stats
    inside = (s.labels_deg > stats["low_deg"]) & (s.labels_deg < stats["high_deg"])
    np.testing.assert_allclose(data.denormalize(s.labels_norm[inside]), s.labels_deg[inside], atol=1e-3)
    train = data.split("train").labels_deg
    assert stats["mean_deg"] == pytest.approx(train.mean(), abs=1e-3)


def test_event_inputs_are_clipped_counts(events_data, dataset):
    data = events_data
    train = data.split("train")
    x = train.inputs(np.arange(5))
    assert x.shape == (5, 2, 130, 173) and x.dtype == np.float32 and 0 <= x.min() and x.max() <= 1
    with h5py.File(data.info["cache_files"][0], "r") as f:
        counts = f["counts"][:]
    mine = train.recording == 0
    raw = counts[train.window[mine]].astype(np.float64)
    clip = np.array(data.info["event_clip"])
    np.testing.assert_allclose(
        train.inputs(np.flatnonzero(mine)[:3]),
        np.minimum(raw[:3], clip[None, :, None, None]) / clip[None, :, None, None],
    )
    all_train = np.concatenate(
        [counts[train.window[mine]]]
        + [
            h5py.File(p, "r")["counts"][:][train.window[train.recording == r]]
            for r, p in enumerate(data.info["cache_files"])
            if r > 0
        ]
    )
    for p in range(2):
        values = all_train[:, p][all_train[:, p] > 0]
        assert clip[p] == pytest.approx(max(1.0, np.percentile(values, 99.98)))
    assert raw.sum() > 0


def test_context_windows(events_data):
    s = events_data.split("test")
    ctx = s.context([0, 3], 4)
    assert ctx.shape == (2, 4, 2, 130, 173)
    np.testing.assert_array_equal(ctx[:, -1], s.inputs([0, 3]))
    train = events_data.split("train")
    first = int(np.argmin(train.window))
    assert train.window[first] < 3  # training starts at the recording start: earlier windows are repeated
    ctx = train.context([first], 5)
    np.testing.assert_array_equal(ctx[0, 0], ctx[0, 4 - train.window[first]])


def test_sample_set_pickles_for_worker_processes(events_data):
    s = events_data.split("val")
    expected = s.inputs(np.arange(3))
    clone = pickle.loads(pickle.dumps(s))
    np.testing.assert_array_equal(clone.inputs(np.arange(3)), expected)


def test_grayscale_and_diff(dataset):
    manifest, cache = dataset
    gray = prepare_config(compose_cfg(manifest, cache, "modality=grayscale"))
    s = gray.split("test")
    x = s.inputs(np.arange(len(s)))
    assert gray.input_shape == (1, 130, 173) and x.shape == (len(s), 1, 130, 173)
    # frame k (value 300 (k + 1)) ends at device 1 s + (k + 1) 50 ms; host time is that plus about 1 ms latency
    latest = (s.t_us - HOST_ZERO - 2_000) // FRAME_PERIOD_US
    np.testing.assert_allclose(x[:, 0, 0, 0], 300 * latest / 65535, atol=1e-6)
    assert np.all(x.std(axis=(1, 2, 3)) < 1e-6)
    diff = prepare_config(compose_cfg(manifest, cache, "modality=diff"))
    d = diff.split("test").inputs(np.arange(4))
    np.testing.assert_allclose(d, 0.5 + 0.5 * 300 / 65535, atol=1e-6)  # two distinct frames 300 apart
    assert len(set(gray.info["cache_files"])) == 2 and gray.info["cache_files"] == diff.info["cache_files"]
    log = prepare_config(compose_cfg(manifest, cache, "modality=diff", "preparation.diff_scaling=log"))
    assert log.split("test").inputs([0]).max() > 0.5


def test_modality_configs_choose_their_representation_by_target(dataset):
    manifest, cache = dataset
    for modality, cls in (("events", EventCounts), ("grayscale", Grayscale), ("diff", GrayscaleDiff)):
        cfg = compose_cfg(manifest, cache, f"modality={modality}")
        assert cfg.modality._target_ == f"{cls.__module__.rsplit('.', 1)[0]}.{cls.__name__}"
        assert "channels" not in cfg.modality  # the component owns its channel count


def test_a_new_representation_is_one_class_and_one_target(dataset, events_data):
    """Preparation has no modality branch: a class defined in the tests, named by ``_target_``, is enough."""
    manifest, cache = dataset
    signed = prepare_config(compose_cfg(manifest, cache, "modality._target_=prepare_helpers.SignedCounts"))
    assert signed.input_shape == (1, 130, 173)
    assert signed.info["cache_files"] == events_data.info["cache_files"]  # it reads the event-count cache
    on_off = events_data.split("test").inputs(np.arange(5))
    np.testing.assert_allclose(
        signed.split("test").inputs(np.arange(5))[:, 0], 0.5 + 0.5 * (on_off[:, 0] - on_off[:, 1]), atol=1e-6
    )


def test_released_variant_composes_and_prepares(dataset):
    manifest, cache = dataset
    data = prepare_config(
        compose_cfg(
            manifest, cache, "preparation=released", "preparation.split.train_s=4", "preparation.split.test_s=2"
        )
    )
    assert data.input_shape == (2, 200, 200)
    s = data.split("test")
    assert np.all(s.speed_kmh >= 15) and np.all(data.split("train").speed_kmh >= 23)
    np.testing.assert_allclose(s.labels_deg, steering_at(s.t_us + 6 * 50_000), atol=1e-3)


def test_subset_selects_recordings(dataset):
    manifest, cache = dataset
    data = prepare_config(compose_cfg(manifest, cache, "subset=night"))
    assert data.info["subsets"] == ["night"] and len(data.info["cache_files"]) == 1
    assert set(data.split("train").recording) == {0}


def test_log_event_scaling_and_mirror_fit_symmetric_labels(dataset, events_data):
    manifest, cache = dataset
    data = prepare_config(
        compose_cfg(manifest, cache, "preparation.event_scaling=log", "preparation.augment.mirror=0.5")
    )
    train = data.split("train")
    assert train.mirror == 0.5 and data.split("val").mirror == 0.0 and data.split("test").mirror == 0.0
    assert data.label_stats["mean_deg"] == pytest.approx(0.0, abs=1e-9)  # fitted on the angles and their negation
    assert data.label_stats["std_deg"] == pytest.approx(
        np.sqrt(np.mean(train.labels_deg.astype(np.float64) ** 2)), rel=1e-5
    )
    clip = np.array(data.info["event_clip"])
    assert data.info["event_clip"] == events_data.info["event_clip"]
    linear = events_data.split("train").inputs(np.arange(4))
    logged = train.inputs(np.arange(4))
    np.testing.assert_allclose(
        logged, np.log1p(linear * clip[None, :, None, None]) / np.log1p(clip)[None, :, None, None], rtol=1e-5, atol=1e-6
    )


@pytest.mark.parametrize(
    "override, message",
    [
        ("preparation.event_scaling=sqrt", "event_scaling must be one of linear, log"),
        ("preparation.augment.mirror=1.5", r"preparation.augment.mirror=1.5 is invalid: it must be <= 1"),
    ],
)
def test_bad_scaling_or_mirror_is_named(dataset, override, message):
    manifest, cache = dataset
    with pytest.raises(UserError, match=message):
        prepare_config(compose_cfg(manifest, cache, override))


def test_guard_band_keeps_labels_inside_their_own_sequence(dataset, events_data):
    manifest, cache = dataset
    data = prepare_config(compose_cfg(manifest, cache, "preparation.split.guard_s=0.5"))
    cycle_ms = 6000  # the helpers' 4 s train / 2 s test
    for name in ("train", "val", "test"):
        guarded, plain = data.split(name), events_data.split(name)
        assert 0 < len(guarded) < len(plain)
        label_phase = ((guarded.t_us + 333_333 - HOST_ZERO) // 1000) % cycle_ms  # where each label is taken
        if name == "test":
            assert np.all(label_phase >= 4000)
        else:
            assert np.all(label_phase < 4000)
    with pytest.raises(UserError, match="preparation.split.guard_s=-1 is invalid: it must be >= 0"):
        prepare_config(compose_cfg(manifest, cache, "preparation.split.guard_s=-1"))
