"""Real DAVIS recordings saved by iniVation's DV (AEDAT4), read through the maintained ``aedat`` decoder.

The decoder is an optional extra (``pip install "evsteer[davis]"``): only this module needs it, and only when an
.aedat4 file is opened. Events come back as the project's ``EVENT_DTYPE`` (t in device µs, p = 1 for ON) so the
event code that works on DDD17 works on them; frames stay the camera's uint8 with their exposure window.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from evsteer.data.ddd17 import EVENT_DTYPE
from evsteer.errors import UserError

INSTALL_HINT = 'pip install "evsteer[davis]"'
RATE_BIN_US = 1_000_000


class Aedat4Error(UserError, ValueError):
    """An .aedat4 file that cannot be read (missing, damaged, or the decoder not installed); names the file."""


@dataclass
class Aedat4Recording:
    """Everything of one AEDAT4 file that the project uses, decoded into arrays."""

    path: Path
    width: int
    height: int
    events: np.ndarray  # EVENT_DTYPE, time-sorted
    frame_t: np.ndarray  # int64 µs, the frame's time stamp as DV writes it
    exposure_begin_us: np.ndarray  # int64 µs
    exposure_end_us: np.ndarray  # int64 µs
    frames: np.ndarray  # uint8 (N, height, width)
    packets: dict[str, int] = field(default_factory=dict)  # packets per stream type, IMU and triggers included


def _decoder(path: Path):
    try:
        import aedat
    except ImportError:
        raise Aedat4Error(f"{path}: reading AEDAT4 needs the aedat decoder: {INSTALL_HINT}") from None
    return aedat.Decoder(str(path))


def read_aedat4(path: str | Path) -> Aedat4Recording:
    """Decode the whole file (events, APS frames, packet counts); any failure is an ``Aedat4Error`` naming it."""
    path = Path(path)
    if not path.is_file():
        raise Aedat4Error(f"{path}: no such file")
    events, frames, packets = [], [], {}
    try:
        decoder = _decoder(path)
        streams = decoder.id_to_stream()
        for packet in decoder:
            kind = streams[packet["stream_id"]]["type"]
            packets[kind] = packets.get(kind, 0) + 1
            if "events" in packet:
                events.append(packet["events"])
            elif "frame" in packet:
                frames.append(packet["frame"])
    except RuntimeError as exc:  # the decoder's only error type: bad header, truncated packet, unreadable file
        raise Aedat4Error(f"{path}: not a readable AEDAT4 file ({exc})") from None
    sizes = [s for s in streams.values() if s["type"] in ("events", "frame")]
    if not sizes:
        raise Aedat4Error(f"{path}: no event or frame stream in this AEDAT4 file")
    width, height = sizes[0]["width"], sizes[0]["height"]
    raw = np.concatenate(events) if events else np.zeros(0, [("t", "<u8"), ("x", "<u2"), ("y", "<u2"), ("on", "?")])
    ev = np.empty(len(raw), EVENT_DTYPE)
    ev["t"], ev["x"], ev["y"], ev["p"] = raw["t"], raw["x"], raw["y"], raw["on"]
    ev = ev[np.argsort(ev["t"], kind="stable")]

    def times(key: str) -> np.ndarray:
        return np.array([f[key] for f in frames], np.int64)

    pixels = [f["pixels"] for f in frames]
    if any(p.dtype != np.uint8 or p.shape != (height, width) for p in pixels):
        raise Aedat4Error(f"{path}: frames other than {height} x {width} grayscale uint8 are not supported")
    return Aedat4Recording(
        path=path,
        width=width,
        height=height,
        events=ev,
        frame_t=times("t"),
        exposure_begin_us=times("exposure_begin_t"),
        exposure_end_us=times("exposure_end_t"),
        frames=np.stack(pixels) if pixels else np.zeros((0, height, width), np.uint8),
        packets=packets,
    )


def summarize_aedat4(rec: Aedat4Recording) -> dict:
    """The evsteer-inspect summary of an AEDAT4 recording, with the same event and frame keys as a DDD17 one."""
    ev, ft = rec.events, rec.frame_t
    n = len(ev)
    duration_s = (int(ev["t"][-1]) - int(ev["t"][0])) / 1e6 if n > 1 else 0.0
    exposure = (rec.exposure_end_us - rec.exposure_begin_us) / 1e3
    full_bins = int(duration_s * 1e6 // RATE_BIN_US)  # whole seconds from the first event: no partial bin
    per_bin = np.bincount((ev["t"] - ev["t"][0]) // RATE_BIN_US, minlength=full_bins)[:full_bins] if n else []
    return {
        "file": str(rec.path),
        "format": "aedat4",
        "size_bytes": rec.path.stat().st_size,
        "sensor": [rec.width, rec.height],
        "start_us": int(ev["t"][0]) if n else None,
        "end_us": int(ev["t"][-1]) if n else None,
        "duration_s": duration_s,
        "events": {
            "count": n,
            "on_fraction": float(ev["p"].mean()) if n else None,
            "mean_rate_ev_s": n / duration_s if duration_s > 0 else None,
            "peak_rate_ev_s": int(max(per_bin)) if full_bins else None,
        },
        "frames": {
            "count": len(ft),
            "rate_hz": (len(ft) - 1) / ((ft[-1] - ft[0]) / 1e6) if len(ft) > 1 and ft[-1] > ft[0] else None,
            "exposure_ms": [float(exposure.min()), float(exposure.max())] if len(ft) else None,
            "mean_level": float(rec.frames.mean()) if len(ft) else None,
        },
        "packets": dict(sorted(rec.packets.items())),
    }
