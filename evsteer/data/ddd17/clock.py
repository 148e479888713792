"""The two mappings between the device clock and the host clock: the recorder's (``ClockModel``) and its fit.

``ClockModel`` says how a recorder's host clock saw the device clock, so that the writer can reproduce arrival
times; ``ClockFit`` is what the reader recovers from those arrivals, to put device timestamps on the host timeline,
one per ``ClockSegment`` of rows between device-clock resets (``find_resets``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

MIN_SLOPE_SPAN_US = 1_000_000  # a slope is fitted only over packets spanning more than this ...
RESOLVED_SE = 3.0  # ... and kept only where it exceeds this many standard errors
RESET_JUMP_US = 50_000  # the device clock falling back by more than this between two packets is a reset
GAP_DRIFT = 1e-3  # host and device may advance apart by this share of a gap (plus RESET_JUMP_US) without a reset
DENSE_ROWS = 256  # a suspect gap of at most this many rows is read whole, a longer one probed in its middle ...
PROBE_ROWS = 16  # ... by reading this many rows
ARRIVAL_DELAY_MAX_US = 2_000_000  # a packet's events lie at most this long before it arrived (span, queue stalls) ...
ARRIVAL_EARLY_US = 50_000  # ... and at most this long after it, beyond three times the fit's largest residual
NEIGHBOURS = 2  # a clock sample at odds with this many samples before it and as many after it is damage

# (start, stop) -> rows, last device µs and host arrival µs of the packets sampled there, rows of TIMESTAMP_RESET events
SampleReader = Callable[[int, int], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class ClockModel:
    """How the host clock sees the device clock: host = offset + device * (1 + drift), plus arrival latency.

    ``latency_us`` is the mean delay from a packet's last timestamp to its arrival on the host and
    ``jitter_us`` the spread of that delay (uniform), as USB transfers give.
    """

    offset_us: int = 1_500_000_000_000_000
    drift_ppm: float = 0.0
    latency_us: int = 1_000
    jitter_us: int = 800

    def to_host(self, device_us: np.ndarray | int) -> np.ndarray:
        """Host µs at which the device times occurred, before any arrival latency."""
        device = np.asarray(device_us, np.int64)
        return self.offset_us + device + np.rint(device * (self.drift_ppm * 1e-6)).astype(np.int64)


@dataclass(frozen=True)
class ClockFit:
    """host µs = device µs + offset_us + slope * (device µs - device_ref_us), fitted over sampled packets.

    Arrival jitter makes the fitted drift an estimate: ``drift_fit_ppm`` with standard error ``drift_se_ppm``
    (infinite where the packets span too little time to fit one). ``slope`` applies it only if ``drift_resolved``
    (beyond RESOLVED_SE standard errors); otherwise the fit is offset-only and ``slope`` is 0.
    """

    offset_us: float
    slope: float
    device_ref_us: int
    packets_used: int
    packets_rejected: int
    residual_mad_us: float
    residual_max_us: float
    drift_fit_ppm: float = 0.0
    drift_se_ppm: float = float("inf")
    drift_resolved: bool = False

    def to_host(self, device_us: np.ndarray) -> np.ndarray:
        """Host µs of device µs; the shift is computed in place in one float64 array, as this runs on every event."""
        d = np.asarray(device_us, np.int64)
        shift = d.astype(np.float64)
        shift -= self.device_ref_us
        shift *= self.slope
        shift += self.offset_us
        np.rint(shift, out=shift)
        return d + shift.astype(np.int64)

    def to_device(self, host_us: np.ndarray) -> np.ndarray:
        """Device µs (float64) that ``to_host`` maps onto host µs, the inverse of the fit."""
        host = np.asarray(host_us, np.float64)
        return (host - self.offset_us + self.slope * self.device_ref_us) / (1.0 + self.slope)

    def expected_device(self, arrival_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) int64 device µs that the events of packets arriving at host ``arrival_us`` can have.

        Events happen before their packet arrives: at most ARRIVAL_DELAY_MAX_US before (the packet's own span, the
        transfer, a stalled queue) and, as the fit sees it, at most ARRIVAL_EARLY_US plus three times its largest
        residual after. Damage to a timestamp's high bits moves it minutes to hours away, far outside.
        """
        slack = ARRIVAL_EARLY_US + 3 * self.residual_max_us
        arrival = np.asarray(arrival_us, np.float64)
        lo = np.floor(self.to_device(arrival - ARRIVAL_DELAY_MAX_US - slack)).astype(np.int64)
        hi = np.ceil(self.to_device(arrival + slack)).astype(np.int64)
        return lo, hi

    @property
    def drift_ppm(self) -> float:
        """The applied slope in parts per million, the unit clock drift is quoted in."""
        return self.slope * 1e6


def _fit(x: np.ndarray, delta: np.ndarray, with_slope: bool, iterations: int) -> tuple[float, float, np.ndarray]:
    """(slope, offset, inliers) of delta = offset + slope * x, rejecting outliers beyond 5 robust sigmas (min 1 ms)."""
    keep = np.ones(len(x), bool)
    for _ in range(iterations):
        if with_slope and np.ptp(x[keep]) > MIN_SLOPE_SPAN_US and keep.sum() >= 3:
            slope, offset = np.polyfit(x[keep], delta[keep], 1)
        else:
            slope, offset = 0.0, float(np.median(delta[keep]))
        residual = delta - (offset + slope * x)
        offset += float(np.median(residual[keep]))
        residual = delta - (offset + slope * x)
        mad = float(np.median(np.abs(residual[keep]))) * 1.4826
        keep = np.abs(residual) <= max(5 * mad, 1_000.0)
    return float(slope), float(offset), keep


def _slope_se(x: np.ndarray, residual: np.ndarray, groups: np.ndarray | None) -> float:
    """Standard error of a least-squares slope: the larger of the i.i.d. one and the one robust to correlation
    within ``groups`` (consecutive packets share queueing delays), so that neither understates it."""
    n = len(x)
    if n < 3 or np.ptp(x) <= MIN_SLOPE_SPAN_US:
        return float("inf")
    xc = x - x.mean()
    sxx = float(xc @ xc)
    se = np.sqrt(float(residual @ residual) / (n - 2) / sxx)
    if groups is not None:
        ids, index = np.unique(groups, return_inverse=True)
        if len(ids) > 1:
            score = np.bincount(index, weights=xc * residual, minlength=len(ids))
            se = max(se, np.sqrt(float(score @ score) * len(ids) / (len(ids) - 1)) / sxx)
    return float(se)


def robust_clock_fit(
    device_us: np.ndarray, host_us: np.ndarray, groups: np.ndarray | None = None, iterations: int = 4
) -> ClockFit:
    """Fit host - device = offset + slope * device robustly, keeping the slope only where it is resolved.

    ``groups`` labels samples whose arrival delays may be correlated (runs of consecutive rows), for the slope's
    standard error.
    """
    device_us = np.asarray(device_us, np.int64)
    delta = (np.asarray(host_us, np.int64) - device_us).astype(np.float64)
    ref = int(device_us[0])
    x = (device_us - ref).astype(np.float64)
    slope, offset, keep = _fit(x, delta, True, iterations)
    residual = delta - (offset + slope * x)
    se = _slope_se(x[keep], residual[keep], None if groups is None else np.asarray(groups)[keep])
    resolved = abs(slope) > RESOLVED_SE * se
    fitted_ppm = slope * 1e6
    if not resolved:
        slope, offset, keep = _fit(x, delta, False, iterations)
        residual = delta - offset
    return ClockFit(
        offset_us=offset,
        slope=slope,
        device_ref_us=ref,
        packets_used=int(keep.sum()),
        packets_rejected=int((~keep).sum()),
        residual_mad_us=float(np.median(np.abs(residual[keep])) * 1.4826),
        residual_max_us=float(np.abs(residual[keep]).max()),
        drift_fit_ppm=fitted_ppm,
        drift_se_ppm=se * 1e6,
        drift_resolved=bool(resolved),
    )


@dataclass(frozen=True)
class ClockSegment:
    """Rows [start_row, stop_row) of ``dvs/data`` between device-clock resets, and the clock fit of their packets."""

    start_row: int
    stop_row: int
    fit: ClockFit


@dataclass(frozen=True)
class ClockSamples:
    """Packets sampled for the clock fit: row, last device µs, host arrival µs, and the run of rows read with it."""

    row: np.ndarray
    device: np.ndarray
    host: np.ndarray
    run: np.ndarray


def _believable(device: np.ndarray, host: np.ndarray) -> np.ndarray:
    """Which clock samples (in row order) agree, host minus device within RESET_JUMP_US plus GAP_DRIFT of their
    distance, with at least one of the NEIGHBOURS samples before them or one of those after them.

    A reset moves every later sample; a damaged timestamp (or a lone late packet) moves one: it disagrees with its
    neighbours on both sides (the first and last samples: on their one side) and is dropped, where it would
    otherwise look like a reset to the next packet. With NEIGHBOURS samples or fewer, nothing can be told apart.
    """
    delta = host - device
    n = len(delta)
    if n <= NEIGHBOURS:
        return np.ones(n, bool)
    believed = np.zeros(n, bool)
    for k in range(1, NEIGHBOURS + 1):
        gap = np.abs(host[k:] - host[:-k]).astype(np.float64)
        agree = np.abs(delta[k:] - delta[:-k]) <= RESET_JUMP_US + GAP_DRIFT * gap
        believed[k:] |= agree
        believed[:-k] |= agree
    return believed


def find_resets(read: SampleReader, windows: Sequence[tuple[int, int]]) -> tuple[list[int], ClockSamples]:
    """The first row of every segment after a device-clock reset, and the packets read to find them.

    ``windows`` are sorted, disjoint row ranges to sample. Within rows read contiguously, the device clock falling
    back by more than RESET_JUMP_US is a reset. Across rows not read between two samples, host and device time
    advancing apart by more than RESET_JUMP_US (plus GAP_DRIFT of the gap) means a reset may lie there: the gap is
    probed in its middle until it is read whole or looks clean. A reset starts on the row after its TIMESTAMP_RESET
    special event where one lies between the packets on both sides, else on the first packet of the new clock.
    Samples at odds with their neighbours on both sides (``_believable``) take no part. Single-clock recordings
    (most) cost no reads beyond ``windows``.
    """
    reads = {a: (b, *read(a, b)) for a, b in windows}
    while True:
        starts = sorted(reads)
        rows, device, host = (np.concatenate([reads[a][k] for a in starts]) for k in (1, 2, 3))
        believed = _believable(device, host)
        rows, device, host = rows[believed], device[believed], host[believed]
        gaps = [(reads[a][0], b) for a, b in zip(starts, starts[1:]) if reads[a][0] < b]
        suspects = []
        for g0, g1 in gaps:
            left, right = np.searchsorted(rows, g0) - 1, np.searchsorted(rows, g1)
            if left < 0 or right >= len(rows):
                continue
            host_gap = float(host[right] - host[left])
            if host_gap - (device[right] - device[left]) > RESET_JUMP_US + GAP_DRIFT * abs(host_gap):
                suspects.append((g0, g1))
        if not suspects:
            break
        for g0, g1 in suspects:
            a, b = (g0, g1) if g1 - g0 <= DENSE_ROWS else ((g0 + g1) // 2, (g0 + g1) // 2 + PROBE_ROWS)
            reads[a] = (b, *read(a, b))
    run = np.repeat(np.arange(len(starts)), [len(reads[a][1]) for a in starts])[believed]
    contiguous = [i > 0 and reads[starts[i - 1]][0] == a for i, a in enumerate(starts)]
    stretch = np.cumsum(np.logical_not(contiguous))[run]
    resets = np.concatenate([reads[a][4] for a in starts])
    boundaries = []
    for i in np.flatnonzero((device[1:] < device[:-1] - RESET_JUMP_US) & (stretch[1:] == stretch[:-1])):
        special = resets[(resets > rows[i]) & (resets < rows[i + 1])]
        boundaries.append(int(special.max()) + 1 if len(special) else int(rows[i + 1]))
    return boundaries, ClockSamples(rows, device, host, run)
