"""What a user wants to know about a recording before using it, as one plain dict (evsteer-inspect prints it)."""

from __future__ import annotations

import numpy as np

from evsteer.data.ddd17.clock import ClockFit
from evsteer.data.ddd17.recording import Recording

RATE_BIN_US = 1_000_000


def summarize_recording(rec: Recording) -> dict:
    """Decode the whole recording once (streamed) and summarise events, frames, signals, clock and skipped data."""
    n_events = n_on = 0
    t_first = t_last = None
    rate_bins: dict[int, int] = {}
    frame_times = []
    for t, _x, _y, p, ft in rec.scan():
        frame_times.append(ft)
        if not len(t):
            continue
        n_events += len(t)
        n_on += int(np.count_nonzero(p))
        t_first = int(t[0]) if t_first is None else min(t_first, int(t[0]))
        t_last = int(t[-1]) if t_last is None else max(t_last, int(t[-1]))
        bins, counts = np.unique(t // RATE_BIN_US, return_counts=True)
        for b, c in zip(bins.tolist(), counts.tolist()):
            rate_bins[b] = rate_bins.get(b, 0) + c
    duration_s = (t_last - t_first) / 1e6 if n_events > 1 else 0.0
    ft = np.sort(np.concatenate(frame_times)) if frame_times else np.zeros(0, np.int64)
    signals = {}
    for name in rec.signal_names:
        st, sv = rec.signal(name)
        span = (st[-1] - st[0]) / 1e6 if len(st) > 1 else 0.0
        signals[name] = {
            "samples": len(st),
            "min": float(np.nanmin(sv)) if len(sv) else None,
            "max": float(np.nanmax(sv)) if len(sv) else None,
            "rate_hz": (len(st) - 1) / span if span > 0 else None,
        }
    diag = rec.diagnostics
    packets = diag.as_dict()["packets"]
    return {
        "file": str(rec.path),
        "size_bytes": rec.path.stat().st_size,
        "start_us": t_first,
        "end_us": t_last,
        "duration_s": duration_s,
        "events": {
            "count": n_events,
            "on_fraction": n_on / n_events if n_events else None,
            "mean_rate_ev_s": n_events / duration_s if duration_s > 0 else None,
            "peak_rate_ev_s": max(rate_bins.values()) if duration_s >= 1 else None,
        },
        "frames": {
            "count": len(ft),
            "rate_hz": (len(ft) - 1) / ((ft[-1] - ft[0]) / 1e6) if len(ft) > 1 and ft[-1] > ft[0] else None,
        },
        "signals": signals,
        "steering_deg": _range(signals.get("steering_wheel_angle")),
        "speed_kmh": _range(signals.get("vehicle_speed")),
        "clock": {
            **_clock(rec.clock),
            "segments": [
                {"start_row": s.start_row, "stop_row": s.stop_row, **_clock(s.fit)} for s in rec.clock_segments
            ],
        },
        "clock_wraps": diag.clock_wraps,
        "timestamp_resets": diag.timestamp_resets,
        "packets": packets,
        "skipped": {
            "damaged_packets": diag.damaged_packets,
            "damage_examples": diag.damage_examples,
            "invalid_events": diag.invalid_events,
            "out_of_bounds_events": diag.out_of_bounds_events,
            "imu_packets": packets.get("imu6", 0) + packets.get("imu9", 0),
            "special_events": diag.as_dict()["special_events"],
            "empty_rows": diag.empty_rows,
            "unsorted_packets": diag.unsorted_packets,
        },
        "rows": {"data": diag.rows, "zero_tail": diag.tail_rows},
    }


def _clock(fit: ClockFit) -> dict:
    """The fit's numbers; ``drift_se_ppm`` is None (not infinity, which JSON lacks) where no drift could be fitted."""
    return {
        "offset_us": fit.offset_us,
        "drift_ppm": fit.drift_ppm,
        "drift_fit_ppm": fit.drift_fit_ppm,
        "drift_se_ppm": fit.drift_se_ppm if np.isfinite(fit.drift_se_ppm) else None,
        "drift_resolved": fit.drift_resolved,
        "residual_mad_us": fit.residual_mad_us,
        "residual_max_us": fit.residual_max_us,
        "packets_used": fit.packets_used,
        "packets_rejected": fit.packets_rejected,
    }


def _range(signal_summary: dict | None) -> list[float] | None:
    return None if signal_summary is None else [signal_summary["min"], signal_summary["max"]]
