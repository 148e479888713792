"""The protocol on windows: labels, alternating split, validation, filters, normalisation, percentile clip."""

from __future__ import annotations

import numpy as np
import pytest

from evsteer.data.labels import interpolate_signal, window_labels
from evsteer.data.representations.event_counts import HIST_BINS, percentile_from_hist, value_histograms
from evsteer.data.split import LabelNormalizer, SampleFilter, alternating_sequences, choose_validation, near_boundary


def test_steering_label_is_interpolated_one_third_second_ahead():
    t = np.array([0, 100_000, 200_000, 1_000_000])
    angle = np.array([0.0, 10.0, -10.0, -10.0])
    speed = (np.array([0, 2_000_000]), np.array([0.0, 100.0]))
    ends = np.array([0, 16_667, 50_000, 666_667, 700_000])
    deg, kmh, valid = window_labels(ends, (t, angle), speed, 333_333)
    # 333333 -> -10; 350000 -> -10; 383333 -> -10; 1000000 -> -10 (last sample, inside); 1033333 outside
    np.testing.assert_allclose(deg[:4], [-10.0, -10.0, -10.0, -10.0])
    assert valid.tolist() == [True, True, True, True, False] and np.isnan(deg[4])
    deg, _, _ = window_labels(np.array([0, 50_000]), (t, angle), speed, 100_000)
    np.testing.assert_allclose(deg, [10.0, 0.0])  # 100 ms -> 10; 150 ms -> halfway between 10 and -10
    np.testing.assert_allclose(kmh[:3], [0.0, 16_667 / 20_000, 2.5])


def test_interpolation_does_not_extrapolate():
    v, inside = interpolate_signal(np.array([10, 20]), np.array([1.0, 2.0]), np.array([5, 10, 15, 20, 25]))
    assert inside.tolist() == [False, True, True, True, False]
    np.testing.assert_allclose(v[1:4], [1.0, 1.5, 2.0])


def test_alternating_sequences_40_20():
    s = 1_000_000
    starts = np.array([0, 39 * s, 40 * s, 59 * s, 60 * s, 100 * s, 121 * s]) + 5
    seq, train = alternating_sequences(starts, 5, 40 * s, 20 * s)
    assert train.tolist() == [True, True, False, False, True, False, True]
    assert seq.tolist() == [0, 0, 1, 1, 2, 3, 4]


def test_guard_marks_windows_near_a_sequence_boundary():
    s, ms = 1_000_000, 1000
    starts = np.arange(0, 120 * s, 50 * ms) + 7  # 50 ms windows of a 120 s recording cut at 40, 60 and 100 s
    near = near_boundary(starts, starts + 50 * ms, 7, 40 * s, 20 * s, 400 * ms)
    expected = set()
    for cut in (40 * s, 60 * s, 100 * s):  # 8 windows on each side of each cut are within 400 ms of it
        expected |= {cut + k * 50 * ms + 7 for k in range(-8, 8)}
    assert set(starts[near].tolist()) == expected
    assert not near_boundary(starts, starts + 50 * ms, 7, 40 * s, 20 * s, 0).any()
    with pytest.raises(ValueError, match="guard"):
        near_boundary(starts, starts + 50 * ms, 7, 40 * s, 20 * s, -1)


def test_validation_takes_whole_training_sequences_seeded():
    seqs = np.arange(0, 40, 2)
    val = choose_validation(seqs, 0.1, np.random.default_rng(3))
    assert len(val) == 2 and set(val) <= set(seqs)
    assert np.array_equal(val, choose_validation(seqs, 0.1, np.random.default_rng(3)))
    assert len(choose_validation(np.array([0, 2]), 0.1, np.random.default_rng(0))) == 1  # at least one
    assert len(choose_validation(np.array([0]), 0.1, np.random.default_rng(0))) == 0  # training keeps one
    with pytest.raises(ValueError, match="fraction"):
        choose_validation(seqs, 1.0, np.random.default_rng(0))


def test_speed_filter():
    f = SampleFilter(min_speed_kmh=20)
    keep = f.keep(np.array([10.0, 10.0, 10.0]), np.array([19.9, 20.0, 80.0]), np.random.default_rng(0))
    assert keep.tolist() == [False, True, True]


def test_small_angle_filter_keeps_a_seeded_share():
    rng = np.random.default_rng(0)
    angle = rng.uniform(-20, 20, 20_000)
    f = SampleFilter(small_angle_deg=5, small_angle_keep=0.3)
    keep = f.keep(angle, np.full(len(angle), 50.0), np.random.default_rng(1))
    small = np.abs(angle) < 5
    assert keep[~small].all()
    assert abs(keep[small].mean() - 0.3) < 0.02
    assert np.array_equal(keep, f.keep(angle, np.full(len(angle), 50.0), np.random.default_rng(1)))
    assert SampleFilter().keep(angle, np.zeros(len(angle)), rng).all()  # test/eval: everything


def test_label_normalisation_round_trip():
    rng = np.random.default_rng(0)
    train = rng.normal(5.0, 20.0, 5000)
    norm = LabelNormalizer.fit(train, 3.0)
    assert norm.mean_deg == pytest.approx(train.mean()) and norm.std_deg == pytest.approx(train.std())
    inside = np.array([norm.mean_deg - 59.0, 0.0, 30.0, norm.mean_deg + 59.0])
    n = norm.normalize(inside)
    assert n.dtype == np.float32 and np.all(np.abs(n) <= 1)
    np.testing.assert_allclose(norm.denormalize(n), inside, atol=1e-3)
    assert norm.normalize(np.array([1e4, -1e4])).tolist() == [1.0, -1.0]  # trimmed at mean +- 3 sigma
    np.testing.assert_allclose(norm.denormalize(np.array([1.0])), [norm.as_dict()["high_deg"]], rtol=1e-6)


@pytest.mark.parametrize("scale", [3, 400])
def test_percentile_from_value_histogram(scale):
    rng = np.random.default_rng(scale)
    values = rng.poisson(scale, 100_000)
    hist = np.bincount(np.minimum(values, HIST_BINS - 1), minlength=HIST_BINS)
    overflow = values[values >= HIST_BINS - 1]
    for q in (50.0, 99.0, 99.98):
        expected = np.percentile(values[values > 0], q)
        assert percentile_from_hist(hist, q, lambda: overflow) == pytest.approx(expected)


def test_value_histograms_equal_bincount():
    counts = np.random.default_rng(0).poisson(0.8, (5, 2, 13, 7)).astype(np.uint16)
    counts[1, 0, :2] = [[255, 256, 300, 65535, 0, 1, 254]] * 2
    expected = [[np.bincount(np.minimum(c.ravel(), HIST_BINS - 1), minlength=HIST_BINS) for c in w] for w in counts]
    hist = value_histograms(counts)
    assert hist.dtype == np.uint32
    np.testing.assert_array_equal(hist, expected)
