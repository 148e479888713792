"""Event histograms: window edges, polarity channels, saturation, and equality with tonic's ToFrame."""

from __future__ import annotations

import numpy as np
import pytest

from evsteer.data.ddd17 import EVENT_DTYPE
from evsteer.data.events import binned_event_histograms, event_histograms, scale_counts
from evsteer.data.frames import crop, sum_resize, to_uint16


def bincount_histograms(events: np.ndarray, t_edges, height: int = 260, width: int = 346) -> np.ndarray:
    """The NumPy reference: one np.bincount per window on the intp index (ON plane first), saturated at 65535."""
    bounds = np.searchsorted(events["t"], t_edges)
    out = np.zeros((len(t_edges) - 1, 2 * height * width), np.int64)
    for k in range(len(t_edges) - 1):
        w = events[bounds[k] : bounds[k + 1]]
        index = (1 - w["p"].astype(np.intp)) * height * width + w["y"].astype(np.intp) * width + w["x"]
        out[k] = np.bincount(index, minlength=2 * height * width)
    return np.minimum(out, 65535).astype(np.uint16).reshape(-1, 2, height, width)


def events_of(rows) -> np.ndarray:
    """Structured events from (t, x, y, p) tuples."""
    ev = np.empty(len(rows), EVENT_DTYPE)
    for i, (t, x, y, p) in enumerate(rows):
        ev[i] = (t, x, y, p)
    return ev


def test_shape_dtype_and_polarity_channels():
    ev = events_of([(10, 3, 4, 1), (20, 3, 4, 0), (30, 3, 4, 0)])
    h = event_histograms(ev, [0, 100])
    assert h.shape == (1, 2, 260, 346) and h.dtype == np.uint16
    assert h[0, 0, 4, 3] == 1 and h[0, 1, 4, 3] == 2
    assert h.sum() == 3


def test_event_on_an_edge_belongs_to_the_later_window():
    ev = events_of([(99, 0, 0, 1), (100, 1, 0, 1), (199, 2, 0, 1), (200, 3, 0, 1)])
    h = event_histograms(ev, [0, 100, 200])
    assert h[0, 0, 0, :4].tolist() == [1, 0, 0, 0]
    assert h[1, 0, 0, :4].tolist() == [0, 1, 1, 0]  # t = 200 is the end of the last window: excluded


def test_empty_windows_and_events_outside_the_edges():
    ev = events_of([(5, 0, 0, 1), (250, 1, 1, 0), (900, 2, 2, 1)])
    h = event_histograms(ev, [100, 200, 300, 400])
    assert h[0].sum() == 0 and h[2].sum() == 0
    assert h[1, 1, 1, 1] == 1 and h.sum() == 1


def test_last_partial_window_and_uneven_edges():
    ev = events_of([(t, t % 346, 0, 1) for t in range(0, 130)])
    h = event_histograms(ev, [0, 50, 100, 130])
    assert [int(w.sum()) for w in h] == [50, 50, 30]


def test_no_windows_and_no_events():
    assert event_histograms(np.zeros(0, EVENT_DTYPE), [0, 10, 20]).sum() == 0
    assert event_histograms(events_of([(1, 0, 0, 1)]), [0]).shape == (0, 2, 260, 346)


def test_large_coordinates_do_not_wrap():
    """y * 346 overflows uint16 for y >= 190: the index must be built in intp."""
    ev = events_of([(0, 345, 259, 0), (1, 345, 259, 1), (2, 200, 200, 1)])
    h = event_histograms(ev, [0, 10])
    assert h[0, 1, 259, 345] == 1 and h[0, 0, 259, 345] == 1 and h[0, 0, 200, 200] == 1


def test_counts_saturate_at_uint16_max():
    n = 70_000
    ev = np.zeros(n, EVENT_DTYPE)
    ev["t"] = np.arange(n)
    ev["p"] = 1
    h = event_histograms(ev, [0, n])
    assert h[0, 0, 0, 0] == 65535


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="non-decreasing"):
        event_histograms(events_of([(1, 0, 0, 1)]), [10, 0])
    with pytest.raises(ValueError, match="polarity"):
        event_histograms(events_of([(1, 0, 0, 3)]), [0, 10])


def test_custom_sensor_size():
    ev = events_of([(1, 9, 4, 1), (2, 0, 0, 0)])
    h = event_histograms(ev, [0, 10], height=5, width=10)
    assert h.shape == (1, 2, 5, 10) and h[0, 0, 4, 9] == 1 and h[0, 1, 0, 0] == 1


@pytest.mark.parametrize("window_us", [1_000, 10_000, 33_333])
def test_equals_tonic_to_frame(make_events, window_us):
    """tonic's ToFrame with explicit start and end times is an independent oracle (channel = p, so OFF first), with
    events on the window edges and on the sensor's last row and column."""
    tonic = pytest.importorskip("tonic")
    t0 = 1_000_000
    n_windows = 12
    ev = make_events(50_000, t0 - window_us, (n_windows + 2) * window_us / 1e6, seed=window_us)  # some outside
    t1 = t0 + n_windows * window_us
    ev["t"][: 3 * (n_windows + 1)] = np.repeat(t0 + np.arange(n_windows + 1) * window_us, 3)  # events on the edges
    ev = ev[np.argsort(ev["t"], kind="stable")]
    ev["x"][::101], ev["y"][::103] = 345, 259  # the sensor's last column and row
    to_frame = tonic.transforms.ToFrame(sensor_size=(346, 260, 2), time_window=window_us, start_time=t0, end_time=t1)
    oracle = to_frame(ev.copy())
    ours = event_histograms(ev, t0 + np.arange(n_windows + 1) * window_us)
    assert oracle.shape[0] == n_windows
    np.testing.assert_array_equal(ours, oracle[:, ::-1].astype(np.uint16))
    assert ours.sum() > 0


@pytest.mark.parametrize(
    "n_events, seconds, window_us", [(200_000, 1.0, 1_000_000), (300_000, 1.0, 50_000), (5_000, 0.0005, 7)]
)
def test_equals_the_numpy_bincount_reference(make_events, n_events, seconds, window_us):
    """Random events, windows with edges on event times, at the sensor's last row and column, and empty ones."""
    ev = make_events(n_events, 1_000_000, seconds, seed=n_events)
    ev["x"][::97], ev["y"][::89] = 345, 259
    regular = np.arange(ev["t"][10], ev["t"][-1] + window_us, window_us)
    edges = np.concatenate([[ev["t"][0] - 5, ev["t"][10]], regular])
    ours = event_histograms(ev, edges)
    np.testing.assert_array_equal(ours, bincount_histograms(ev, edges))
    assert ours[0].sum() == np.searchsorted(ev["t"], ev["t"][10]) and ours[1].sum() == 0
    assert ours.sum() == np.count_nonzero(ev["t"] < edges[-1])


@pytest.mark.parametrize("field, value", [("x", 400), ("y", 300), ("p", 2)])
def test_events_off_the_sensor_raise_instead_of_landing_elsewhere(field, value):
    ev = np.zeros(3, EVENT_DTYPE)
    ev["t"] = [0, 1, 2]
    ev[field][1] = value
    with pytest.raises(ValueError, match=rf"outside the 346 x 260 sensor .*\(event 1: .*{field}={value}"):
        event_histograms(ev, np.array([0, 10]))


def test_other_field_orders_and_signed_coordinates():
    """tonic's own layout (x, y, t, p with signed coordinates) counts the same, and a negative x raises."""
    tonic_dtype = np.dtype([("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "<i1")])
    ev = events_of([(1, 9, 4, 1), (2, 345, 259, 0), (3, 345, 259, 0)])
    signed = np.empty(len(ev), tonic_dtype)
    for field in "txyp":
        signed[field] = ev[field]
    np.testing.assert_array_equal(event_histograms(signed, [0, 10]), event_histograms(ev, [0, 10]))
    signed["x"][2] = -1
    with pytest.raises(ValueError, match=r"\(event 2: x=-1, y=259, p=0\)"):
        event_histograms(signed, [0, 10])


@pytest.mark.parametrize(
    "box, size",
    [(None, (130, 173)), (None, (260, 346)), ((0, 73, 200, 200), (200, 200)), ((10, 6, 240, 340), (60, 85))],
)
def test_binned_histograms_equal_crop_then_sum(make_events, box, size):
    """Counting straight into the output cells equals the full histograms cropped and block-summed, for 2 x 2, 1 x 1
    and 4 x 4 blocks, with and without a crop, and a dense pixel among them."""
    ev = make_events(100_000, 1_000_000, 0.2, seed=3)
    ev["x"][::50], ev["y"][::50], ev["p"][::50] = 100, 120, 1  # 2,000 events on one pixel
    edges = np.array([ev["t"][0], ev["t"][40_000], ev["t"][-1] + 1])
    full = event_histograms(ev, edges)
    ours = binned_event_histograms(ev, edges, box, size)
    np.testing.assert_array_equal(ours, to_uint16(sum_resize(crop(full, box), size)))
    assert ours.dtype == np.uint16 and ours.shape == (2, 2, *size)


def test_binned_histograms_saturate_per_cell():
    ev = events_of([(t, t % 2, 0, 1) for t in range(70_000)])  # 35,000 events on each of two pixels of one cell
    assert binned_event_histograms(ev, [0, 70_000], None, (130, 173))[0, 0, 0, 0] == 65535


@pytest.mark.parametrize(
    "box, size, message",
    [(None, (100, 173), "100 x 173 does not divide the 260 x 346 crop"), ((0, 300, 10, 100), (10, 10), "not fit")],
)
def test_binned_histograms_reject_what_they_cannot_bin(box, size, message):
    with pytest.raises(ValueError, match=message):
        binned_event_histograms(events_of([(0, 1, 1, 1)]), [0, 10], box, size)


def test_scale_counts_linear_and_log():
    counts = np.array([0, 1, 9, 20, 500], np.uint16).reshape(1, 1, 1, 5).repeat(2, axis=1)
    clip = np.array([9.0, 20.0])
    linear = scale_counts(counts, clip)
    np.testing.assert_allclose(linear[0, 0, 0], [0, 1 / 9, 1, 1, 1])
    np.testing.assert_allclose(linear[0, 1, 0], [0, 1 / 20, 9 / 20, 1, 1])
    logged = scale_counts(counts, clip, "log")
    np.testing.assert_allclose(logged[0, 0, 0], np.log1p([0, 1, 9, 9, 9]) / np.log1p(9), rtol=1e-6)
    assert logged.dtype == np.float32 and np.all(logged >= linear)  # log lifts the weak counts
    with pytest.raises(ValueError, match="event scaling must be one of linear, log"):
        scale_counts(counts, clip, "sqrt")
