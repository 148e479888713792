"""Frame selection (latest, latest distinct pair) and the crop/resize of counts and frames."""

from __future__ import annotations

import numpy as np
import pytest

from evsteer.data.frames import (
    area_resize,
    crop,
    difference_image,
    latest_distinct_pairs,
    latest_frames,
    overlap_weights,
    sum_resize,
    to_uint16,
)


def test_latest_frame_is_strictly_before_the_window_end():
    frame_t = np.array([100, 200, 300])
    assert latest_frames(frame_t, [50, 100, 101, 300, 301, 1000]).tolist() == [-1, -1, 0, 1, 2, 2]


def test_difference_pair_uses_two_distinct_frames_even_for_short_windows():
    frame_t = np.array([100, 150, 150, 200])  # a repeated timestamp must not pair a frame with its twin
    pairs = latest_distinct_pairs(frame_t, [120, 160, 170, 210, 90])
    assert pairs.tolist() == [[0, -1], [2, 0], [2, 0], [3, 2], [-1, -1]]
    ends = np.arange(101, 200, 10)  # windows of 10 µs, frames 50 µs apart: the pair changes only with a new frame
    assert all(a != b for a, b in latest_distinct_pairs(np.array([0, 50, 100, 150]), ends))


def test_crop_box_and_errors():
    img = np.arange(260 * 346).reshape(260, 346)
    assert crop(img, None) is img
    c = crop(img, (0, 73, 200, 200))
    assert c.shape == (200, 200) and c[0, 0] == 73 and c[-1, -1] == 199 * 346 + 272
    with pytest.raises(ValueError, match="does not fit"):
        crop(img, (100, 0, 200, 10))


def test_sum_resize_integer_factor_is_exact_block_sum():
    rng = np.random.default_rng(0)
    counts = rng.integers(0, 50, (3, 2, 260, 346)).astype(np.uint16)
    out = sum_resize(counts, (130, 173))
    expected = counts.reshape(3, 2, 130, 2, 173, 2).sum(axis=(3, 5))
    np.testing.assert_array_equal(out, expected)
    assert out.dtype == np.uint32


def test_sum_resize_non_integer_factor_conserves_counts():
    rng = np.random.default_rng(1)
    counts = rng.integers(0, 20, (2, 200, 200)).astype(np.uint16)
    out = sum_resize(counts, (64, 48))
    assert out.shape == (2, 64, 48)
    np.testing.assert_allclose(out.sum(axis=(1, 2)), counts.sum(axis=(1, 2)), rtol=1e-5)


def test_overlap_weights_rows_sum_to_the_factor():
    w = overlap_weights(7, 3)
    np.testing.assert_allclose(w.sum(axis=1), 7 / 3)
    np.testing.assert_allclose(w.sum(axis=0), 1.0)


def test_area_resize_averages():
    img = np.arange(16, dtype=np.uint16).reshape(4, 4)
    np.testing.assert_allclose(area_resize(img, (2, 2)), [[2.5, 4.5], [10.5, 12.5]])
    const = np.full((260, 346), 1000, np.uint16)
    np.testing.assert_allclose(area_resize(const, (100, 150)), 1000, rtol=1e-5)
    np.testing.assert_allclose(area_resize(const, (260, 346)), 1000)


def test_resize_rejects_upsampling():
    with pytest.raises(ValueError, match="no larger"):
        area_resize(np.zeros((10, 10)), (20, 5))


def test_to_uint16_rounds_and_saturates():
    assert to_uint16(np.array([0.4, 0.6, 70000.0])).tolist() == [0, 1, 65535]
    assert to_uint16(np.array([3, 70000], np.uint32)).tolist() == [3, 65535]


def test_non_integer_resize_equals_the_overlap_matrices():
    rng = np.random.default_rng(2)
    images = rng.integers(0, 1000, (2, 260, 346)).astype(np.uint16)
    rows, cols = overlap_weights(260, 64), overlap_weights(346, 86)
    expected = rows @ images.astype(np.float64) @ cols.T
    np.testing.assert_allclose(sum_resize(images, (64, 86)), expected, rtol=1e-5)
    np.testing.assert_allclose(area_resize(images, (64, 86)), expected * (64 * 86) / (260 * 346), rtol=1e-5)


def test_difference_image_linear_log_and_clipping():
    latest = np.array([[0.5, 1.0, 0.0]], np.float32)
    previous = np.array([[0.5, 0.0, 1.0]], np.float32)
    np.testing.assert_allclose(difference_image(latest, previous), [[0.5, 1.0, 0.0]])
    log = difference_image(np.float32([[0.2]]), np.float32([[0.1]]), "log")
    expected = 0.5 + 0.5 * (np.log(0.2 * 255 + 1e-3) - np.log(0.1 * 255 + 1e-3)) / (np.log(255) - np.log(1e-3))
    np.testing.assert_allclose(log, [[expected]], rtol=1e-6)
    assert log.dtype == np.float32
    with pytest.raises(ValueError, match="one of linear, log"):
        difference_image(latest, previous, "sqrt")
