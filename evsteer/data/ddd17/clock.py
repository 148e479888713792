"""The two mappings between the device clock and the host clock: the recorder's (``ClockModel``) and its fit.

``ClockModel`` says how a recorder's host clock saw the device clock, so that the writer can reproduce arrival
times; ``ClockFit`` is what the reader recovers from those arrivals, to put device timestamps on the host timeline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    """host µs = device µs + offset_us + slope * (device µs - device_ref_us), fitted over sampled packets."""

    offset_us: float
    slope: float
    device_ref_us: int
    packets_used: int
    packets_rejected: int
    residual_mad_us: float
    residual_max_us: float

    def to_host(self, device_us: np.ndarray) -> np.ndarray:
        """Host µs of device µs; the shift is computed in place in one float64 array, as this runs on every event."""
        d = np.asarray(device_us, np.int64)
        shift = d.astype(np.float64)
        shift -= self.device_ref_us
        shift *= self.slope
        shift += self.offset_us
        np.rint(shift, out=shift)
        return d + shift.astype(np.int64)

    @property
    def drift_ppm(self) -> float:
        """The slope in parts per million, the unit clock drift is quoted in."""
        return self.slope * 1e6


def robust_clock_fit(device_us: np.ndarray, host_us: np.ndarray, iterations: int = 4) -> ClockFit:
    """Fit host - device = offset + slope * device, rejecting outliers beyond 5 robust sigmas (min 1 ms)."""
    device_us = np.asarray(device_us, np.int64)
    delta = (np.asarray(host_us, np.int64) - device_us).astype(np.float64)
    ref = int(device_us[0])
    x = (device_us - ref).astype(np.float64)
    keep = np.ones(len(x), bool)
    slope, offset = 0.0, float(np.median(delta))
    for _ in range(iterations):
        if np.ptp(x[keep]) > 1e6 and keep.sum() >= 3:
            slope, offset = np.polyfit(x[keep], delta[keep], 1)
        else:
            slope, offset = 0.0, float(np.median(delta[keep]))
        residual = delta - (offset + slope * x)
        offset += float(np.median(residual[keep]))
        residual = delta - (offset + slope * x)
        mad = float(np.median(np.abs(residual[keep]))) * 1.4826
        keep = np.abs(residual) <= max(5 * mad, 1_000.0)
    residual = delta - (offset + slope * x)
    return ClockFit(
        offset_us=float(offset),
        slope=float(slope),
        device_ref_us=ref,
        packets_used=int(keep.sum()),
        packets_rejected=int((~keep).sum()),
        residual_mad_us=float(np.median(np.abs(residual[keep])) * 1.4826),
        residual_max_us=float(np.abs(residual[keep]).max()),
    )
