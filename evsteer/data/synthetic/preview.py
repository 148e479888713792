"""A PNG strip per recording (APS frame | event histogram | steering trace), read back through ``Recording``."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from evsteer.common import atomic_path  # noqa: E402
from evsteer.data.ddd17 import Recording  # noqa: E402
from evsteer.data.synthetic.render import HEIGHT, WIDTH  # noqa: E402

HISTOGRAM_US = 50_000  # event integration time of the histogram panel
MOVING_KMH = 20.0  # the preview prefers a moment when the car moves (the paper's speed filter)


def write_preview(recording: str | os.PathLike, png: str | os.PathLike | None = None, at: float = 0.5) -> Path:
    """Write the strip for the moving moment nearest to fraction ``at`` of the recording (default ``<rec>.png``)."""
    recording = Path(recording)
    png = recording.with_suffix(".png") if png is None else Path(png)
    with Recording(recording) as rec:
        frame_t, frames = rec.frames()
        if len(frame_t) == 0:
            raise ValueError(f"{recording}: no APS frames to preview")
        steer_t, steer = rec.signal("steering_wheel_angle")
        speed_t, speed = rec.signal("vehicle_speed")
        wanted = np.abs(np.arange(len(frame_t)) - at * (len(frame_t) - 1))
        moving = np.interp(frame_t, speed_t, speed) > MOVING_KMH
        chosen = int(np.argmin(np.where(moving, wanted, wanted + len(frame_t))))
        t, image = int(frame_t[chosen]), frames[chosen : chosen + 1]
        events = rec.events(t - HISTOGRAM_US, t)
    histogram = np.zeros((HEIGHT, WIDTH))
    np.add.at(histogram, (events["y"], events["x"]), np.where(events["p"] > 0, 1.0, -1.0))
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.6), gridspec_kw={"width_ratios": [1, 1, 1.4]})
    axes[0].imshow(image[0] // 256, cmap="gray", vmin=0, vmax=255)
    axes[0].set_title(f"APS frame (t = {(t - steer_t[0]) / 1e6:.1f} s)")
    limit = max(1.0, np.percentile(np.abs(histogram), 99))
    axes[1].imshow(histogram, cmap="seismic_r", vmin=-limit, vmax=limit)
    axes[1].set_title(f"events, {HISTOGRAM_US // 1000} ms: {len(events)} (ON - OFF)")
    for ax in axes[:2]:
        ax.set_xticks([])
        ax.set_yticks([])
    t0 = steer_t[0]
    axes[2].plot((steer_t - t0) / 1e6, steer, label="steering wheel angle (deg)")
    axes[2].plot((speed_t - t0) / 1e6, speed, label="vehicle speed (km/h)")
    axes[2].axvline((t - t0) / 1e6, color="k", lw=0.8)
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="upper right", fontsize=8)
    fig.suptitle(recording.name)
    fig.tight_layout()
    try:
        with atomic_path(png) as tmp:  # keeps the suffix, by which savefig picks the format
            fig.savefig(tmp, dpi=80)
    finally:
        plt.close(fig)
    return png
