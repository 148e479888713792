"""Pictures of a replayed run: the video frames (the APS frame, the model's input, steering wheels at the true and
the predicted angle, the trace scrolling beneath) drawn with Pillow straight into arrays, hundreds of frames a
second, and the summary figure (matplotlib, Agg).

Angles are the steering wheel's, + = left, so a positive angle turns the drawn wheel counter-clockwise.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image, ImageDraw, ImageFont  # noqa: E402

from evsteer.common import SENSOR_HEIGHT, SENSOR_WIDTH  # noqa: E402
from evsteer.metrics import steering_metrics  # noqa: E402

FRAME_SIZE = (960, 480)  # width, height: multiples of 16, the H.264 macroblock
WHEEL_PANEL = FRAME_SIZE[0] - 2 * SENSOR_WIDTH
TRACE_PAST_S, TRACE_AHEAD_S = 8.0, 2.0  # the trace shows this much before and after the current window
TRUE_COLOUR, PREDICTED_COLOUR = (80, 220, 120), (255, 150, 40)
BACKGROUND, GRID, TEXT = (20, 20, 24), (70, 70, 80), (235, 235, 235)
ON_COLOUR, OFF_COLOUR = np.array([255, 60, 60]), np.array([60, 200, 255])


def stretched(image: np.ndarray) -> np.ndarray:
    """uint8 of ``image`` mapped from its 1st to its 99th percentile onto 0..255 (an APS frame's exposure varies)."""
    low, high = np.percentile(image[::4, ::4], (1, 99))  # on a sixteenth of the pixels: 16x faster, as good
    return (np.clip((image - low) / max(float(high - low), 1e-9), 0, 1) * 255).astype(np.uint8)


def input_rgb(x: np.ndarray) -> np.ndarray:
    """uint8 (H, W, 3) of a model input (C, H, W) on [0, 1]: one channel grey, two (ON, OFF counts) red and blue
    added on black, more the mean of the channels in grey."""
    if x.shape[0] == 2:
        rgb = x[0, ..., None] * ON_COLOUR + x[1, ..., None] * OFF_COLOUR
        return np.clip(rgb, 0, 255).astype(np.uint8)
    grey = (np.clip(x.mean(axis=0), 0, 1) * 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def wheel(draw: ImageDraw.ImageDraw, centre: tuple[float, float], radius: float, angle_deg: float, colour) -> None:
    """A steering wheel (rim, hub, three spokes) turned by ``angle_deg``, + counter-clockwise."""
    cx, cy = centre
    width = max(2, int(radius / 8))
    draw.ellipse((cx - radius, cy - radius, cx + radius, cy + radius), outline=colour, width=width)

    def rim(direction_deg: float) -> tuple[float, float]:  # on the rim, counter-clockwise from 3 o'clock (y down)
        a = math.radians(direction_deg + angle_deg)
        return cx + radius * math.cos(a), cy - radius * math.sin(a)

    for spoke in (0.0, 180.0, -90.0):
        draw.line((cx, cy, *rim(spoke)), fill=colour, width=width)
    mx, my = rim(90.0)  # a mark at the top of the rim shows the turn at a glance
    draw.ellipse((mx - width, my - width, mx + width, my + width), fill=(255, 255, 255))
    draw.ellipse((cx - radius / 5, cy - radius / 5, cx + radius / 5, cy + radius / 5), fill=colour)


class FrameRenderer:
    """Draws frame i of a replay: the APS frame and the model's input side by side, the wheels at the true and the
    predicted angle beside them, and the two traces from ``TRACE_PAST_S`` before the window to ``TRACE_AHEAD_S``
    after it beneath. What does not change (grid, legend, labels) is drawn once, into a template."""

    def __init__(self, time_s: np.ndarray, truth_deg: np.ndarray, prediction_deg: np.ndarray, input_name: str) -> None:
        self.time_s, self.truth, self.prediction = time_s, truth_deg, prediction_deg
        both = np.concatenate([truth_deg, prediction_deg]) if len(truth_deg) else np.zeros(1)
        self.limit = max(5.0, float(np.abs(both).max()) * 1.1)  # the trace's degrees, the same in every frame
        self.font = ImageFont.load_default(13)
        width, height = FRAME_SIZE
        self.top, self.bottom, self.left, self.right = SENSOR_HEIGHT + 24, height - 18, 40, width - 10
        self.labels = {
            "aps": self._label("APS frame"),
            "no_aps": self._label("no APS frame"),
            "input": self._label(f"model input: {input_name}"),
        }
        self.template = self._template()

    def _label(self, text: str, colour: tuple[int, int, int] = TEXT) -> Image.Image:
        """A text on the background, to paste over the pictures."""
        box = self.font.getbbox(text)
        label = Image.new("RGB", (box[2] + 6, box[3] + 4), BACKGROUND)
        ImageDraw.Draw(label).text((3, 1), text, fill=colour, font=self.font)
        return label

    def _y(self, deg: np.ndarray | float) -> np.ndarray | float:
        return (self.top + self.bottom) / 2 - np.asarray(deg) / self.limit * (self.bottom - self.top) / 2

    def _x(self, seconds_from_now: np.ndarray | float) -> np.ndarray | float:
        span = TRACE_PAST_S + TRACE_AHEAD_S
        return self.left + (np.asarray(seconds_from_now) + TRACE_PAST_S) / span * (self.right - self.left)

    def _template(self) -> Image.Image:
        canvas = Image.new("RGB", FRAME_SIZE, BACKGROUND)
        draw = ImageDraw.Draw(canvas)
        for deg in (-self.limit / 2, 0.0, self.limit / 2):
            y = float(self._y(deg))
            draw.line((self.left, y, self.right, y), fill=GRID, width=1)
            draw.text((4, y - 7), f"{deg:+.0f}", fill=GRID, font=self.font)
        x_now = float(self._x(0.0))
        draw.line((x_now, self.top, x_now, self.bottom), fill=TEXT, width=1)
        for seconds in (-TRACE_PAST_S, 0.0, TRACE_AHEAD_S):
            text = "now" if seconds == 0 else f"{seconds:+g} s"
            x = min(float(self._x(seconds)) - 12, self.right - 24)
            draw.text((x, self.bottom + 2), text, fill=GRID, font=self.font)
        draw.text((self.right - 330, SENSOR_HEIGHT + 6), "steering angle (deg):", fill=TEXT, font=self.font)
        draw.text((self.right - 180, SENSOR_HEIGHT + 6), "true", fill=TRUE_COLOUR, font=self.font)
        draw.text((self.right - 130, SENSOR_HEIGHT + 6), "predicted", fill=PREDICTED_COLOUR, font=self.font)
        return canvas

    def frame(self, i: int, aps: np.ndarray | None, x: np.ndarray, speed_kmh: float) -> np.ndarray:
        """uint8 (height, width, 3) of window i; ``aps`` is its latest APS frame (None: the recording has none
        yet), ``x`` its model input (C, H, W)."""
        canvas = self.template.copy()
        if aps is not None:
            canvas.paste(Image.fromarray(stretched(aps)).convert("RGB"), (0, 0))
        model_input = Image.fromarray(input_rgb(x)).resize((SENSOR_WIDTH, SENSOR_HEIGHT), Image.Resampling.NEAREST)
        canvas.paste(model_input, (SENSOR_WIDTH, 0))
        canvas.paste(self.labels["aps" if aps is not None else "no_aps"], (0, 0))
        canvas.paste(self.labels["input"], (SENSOR_WIDTH, 0))
        draw = ImageDraw.Draw(canvas)
        radius, cx = SENSOR_HEIGHT * 0.18, 2 * SENSOR_WIDTH + WHEEL_PANEL / 2
        for row, (label, deg, colour) in enumerate(
            (("true", self.truth[i], TRUE_COLOUR), ("predicted", self.prediction[i], PREDICTED_COLOUR))
        ):
            top = SENSOR_HEIGHT / 2 * row
            draw.text((2 * SENSOR_WIDTH + 8, top + 4), f"{label} {deg:+.1f} deg", fill=colour, font=self.font)
            wheel(draw, (cx, top + 22 + radius + 6), radius, float(deg), colour)
        error = self.prediction[i] - self.truth[i]
        status = f"t = {self.time_s[i]:.2f} s    speed {speed_kmh:.0f} km/h    error {error:+.1f} deg"
        draw.text((6, SENSOR_HEIGHT + 6), status, fill=TEXT, font=self.font)
        now = self.time_s[i]
        lo, hi = np.searchsorted(self.time_s, [now - TRACE_PAST_S, now + TRACE_AHEAD_S])
        x_trace = self._x(self.time_s[lo:hi] - now).tolist()
        for values, colour in ((self.truth, TRUE_COLOUR), (self.prediction, PREDICTED_COLOUR)):
            if hi - lo > 1:
                draw.line(list(zip(x_trace, self._y(values[lo:hi]).tolist())), fill=colour, width=2)
        return np.asarray(canvas)


def summary_figure(
    time_s: np.ndarray, truth_deg: np.ndarray, prediction_deg: np.ndarray, split: np.ndarray, title: str, path: Path
) -> Path:
    """The whole trace, true against predicted (test windows shaded), the error histogram and truth against
    prediction, with the RMSE and EVA of all windows and of the test windows in the title."""
    metrics = steering_metrics(truth_deg, prediction_deg)
    lines = [f"{title}", f"all {len(truth_deg)} windows: RMSE {metrics['rmse_deg']:.2f} deg, EVA {metrics['eva']:.3f}"]
    test = split == "test"
    if test.any() and not test.all():
        m = steering_metrics(truth_deg[test], prediction_deg[test])
        lines[1] += f"; test {int(test.sum())}: RMSE {m['rmse_deg']:.2f} deg, EVA {m['eva']:.3f}"
    fig = plt.figure(figsize=(12, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=(1.2, 1))
    trace = fig.add_subplot(grid[0, :])
    trace.fill_between(time_s, 0, 1, where=test, transform=trace.get_xaxis_transform(), color="0.9", label="test")
    trace.plot(time_s, truth_deg, color="tab:green", lw=1, label="true")
    trace.plot(time_s, prediction_deg, color="tab:orange", lw=1, label="predicted")
    trace.set(xlabel="time (s)", ylabel="steering angle (deg)")
    trace.legend(loc="upper right")
    error = prediction_deg - truth_deg
    histogram = fig.add_subplot(grid[1, 0])
    histogram.hist(error, bins=40, color="tab:orange")
    histogram.set(xlabel="prediction - truth (deg)", ylabel="windows")
    scatter = fig.add_subplot(grid[1, 1])
    scatter.scatter(truth_deg, prediction_deg, s=3, alpha=0.5)
    low, high = float(min(truth_deg.min(), prediction_deg.min())), float(max(truth_deg.max(), prediction_deg.max()))
    scatter.plot([low, high], [low, high], color="0.5", lw=1)
    scatter.set(xlabel="true (deg)", ylabel="predicted (deg)")
    fig.suptitle("\n".join(lines))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
