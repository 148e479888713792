"""evsteer-calibrate [FILE.aedat4]: our DAVIS346 emulator measured beside a real DAVIS346 on the same scene.

The same measurements run on the real recording and on our APS and DVS models driven by the real recording's
frames (v2e-style), so each number of ours sits beside the sensor's, and the day condition's parameters can be
set from the ratio. Methods (and their limits) are written into the report; in short:

- static pixels: the APS says the scene there does not change (no frame deviates from the pixel's temporal
  median by more than ``MOVING_SIGMAS`` temporal-noise sigmas), grown by ``MOVING_MARGIN`` pixels around anything
  that moves, never clipped at 0 or 255. They are chosen from the frames alone, so the event noise measured on them
  is not biased by selecting quiet pixels.
- APS temporal noise: frame-to-frame differences of static pixels (var = mean d^2 / 2, free of fixed pattern);
  read noise = the noise of the darkest static pixels, less the 1/12 DN^2 of quantisation.
- APS fixed pattern: the time-averaged frame minus its 5 x 5 box mean (ours looks at the real mean irradiance
  smoothed twice over 31 x 31, so that only its own pattern is left); column offsets are the per-column median
  of that residual over static pixels, pixel FPN its spread on the flattest static pixels after the column offsets.
  Scene texture left in the residual makes the pixel FPN an upper bound.
- DVS: the real frames, as linear irradiance, are interpolated in log intensity between frame times and fed to
  ``DvsSensor`` in ``step_us`` steps; static pixels are held at their temporal mean (the scene there is static: the
  APS noise is not the DVS's); the emulated sensor starts in the steady state of its leak. Events of both are
  compared over the frames' interval. The net events (ON - OFF) of a moving pixel over ``NET_FRAMES`` frames
  against the log change between the two end frames (regression through 0; both ends at least ``BRIGHT_DN``, as
  the log of dark levels is dominated by noise and black offset) estimate 1/threshold without depending on the
  path the intensity took between frames, which 25 Hz frames do not show; the gross events per unit |dlog I| do
  depend on it (so does the total count: fast edges between frames are missed by the interpolation).
- Recommended values scale each parameter by the real / ours ratio of the quantity it sets: threshold by the net
  events per log unit, leak by the static ON - OFF rate (leak events are ON), shot noise by the static OFF rate
  (half of shot noise is OFF; with no OFF event, by its 95% Poisson bound), read noise from the dark static pixels
  (what ours shows there beyond its read noise taken off in quadrature; dynamic range = 20 log10(255 / read)),
  gain FPN by the flat-pixel FPN fraction (an upper bound).
"""

from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from evsteer.data.aedat4 import Aedat4Error, Aedat4Recording, read_aedat4
from evsteer.data.synthetic.aps import ApsSensor
from evsteer.data.synthetic.config import Condition, load_condition
from evsteer.data.synthetic.dvs import DvsSensor, log_response
from evsteer.paths import CHECKOUT, RESULTS_DIR

RECORDING = Path("tests") / "data" / "davis346-street" / "davis346-street.aedat4"  # in a source checkout only
DEFAULT_FILE = CHECKOUT / RECORDING if CHECKOUT else None
POISSON_95_OF_ZERO = 3.0  # 95% upper bound of a Poisson mean when no event was seen
FULL_SCALE = 255.0  # DV's frames are uint8
MOVING_SIGMAS = 8.0
MOVING_MARGIN = 3  # pixels
DARK_DN = 20.0  # static pixels below this mean level give the read-noise floor
FLAT_FRACTION = 0.1  # the flattest static pixels (local spread of the smoothed mean frame) used for pixel FPN
NET_FRAMES = 5  # frames per interval of the net-events regression (200 ms at 25 Hz)
BRIGHT_DN = 30  # both ends of such an interval at least this bright: dark levels give no reliable log intensity
BLOCK = 4  # pixels per side of the blocks of the coarse per-pixel correlation


@dataclass
class Row:
    """One compared quantity of the report."""

    key: str
    unit: str
    real: float
    ours: float
    note: str


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    padded = np.pad(mask, radius)
    return sliding_window_view(padded, (2 * radius + 1, 2 * radius + 1)).any(axis=(-1, -2))


def _box(image: np.ndarray, size: int) -> np.ndarray:
    padded = np.pad(image, size // 2, mode="reflect")
    return sliding_window_view(padded, (size, size)).mean(axis=(-1, -2))


def temporal_sigma(frames: np.ndarray) -> float:
    """Robust frame-to-frame noise sigma (DN) over all pixels: the MAD of differences, which moving cars barely move."""
    d = np.diff(frames.astype(np.float32), axis=0)
    return float(1.4826 * np.median(np.abs(d)) / np.sqrt(2))


def static_mask(frames: np.ndarray) -> np.ndarray:
    """Pixels where the APS sees no change of the scene (see the module docstring), never clipped."""
    f = frames.astype(np.float32)
    deviation = np.abs(f - np.median(f, axis=0)).max(axis=0)
    moving = _dilate(deviation > MOVING_SIGMAS * temporal_sigma(frames), MOVING_MARGIN)
    clipped = (frames == 0).any(axis=0) | (frames == 255).any(axis=0)
    return ~moving & ~clipped


def aps_noise(frames: np.ndarray, static: np.ndarray) -> dict[str, float]:
    """Temporal noise, read-noise floor, column and pixel fixed pattern of the static pixels, in DN of 255."""
    f = frames.astype(np.float64)
    mean = f.mean(axis=0)
    var = (np.diff(f, axis=0) ** 2).mean(axis=0) / 2
    dark = static & (mean < DARK_DN)
    residual = mean - _box(mean, 5)
    columns = np.array(
        [np.median(residual[static[:, j], j]) if static[:, j].any() else 0.0 for j in range(len(mean.T))]
    )
    residual -= columns[None, :]
    smooth = _box(mean, 3)
    spread = sliding_window_view(np.pad(smooth, 4, mode="reflect"), (9, 9)).std(axis=(-1, -2))
    lit = static & (mean > DARK_DN)
    flat = lit & (spread <= np.quantile(spread[lit], FLAT_FRACTION))
    pixel = 1.4826 * np.median(np.abs(residual[flat] - np.median(residual[flat])))
    pixel = np.sqrt(max(pixel**2 - var[flat].mean() / len(f), 0.0))  # less the temporal noise left in the mean
    return {
        "temporal_dn": float(np.sqrt(var[static].mean())),
        "read_dn": float(np.sqrt(max(var[dark].mean() - 1 / 12, 0.0))),
        "column_fpn_dn": float(columns.std() / np.sqrt(0.8)),  # a 5-wide box leaves sqrt(0.8) of iid offsets
        "pixel_fpn_dn": float(pixel),
        "pixel_fpn_frac": float(pixel / mean[flat].mean()),
    }


def irradiance(frames: np.ndarray, exposure_us: np.ndarray, cond: Condition) -> np.ndarray:
    """Linear irradiance in our units (1 = daylight on white) from uint8 frames, through our APS's electron scale."""
    aps = cond.aps
    electrons = np.maximum(frames.astype(np.float32), 0.5) / FULL_SCALE * aps.full_well
    return electrons / (aps.sensitivity * exposure_us[:, None, None].astype(np.float32) * 1e-6)


def emulate_aps(mean_irradiance: np.ndarray, exposure_us: float, n: int, cond: Condition, seed: int) -> np.ndarray:
    """``n`` uint8 frames of our APS looking at a still ``mean_irradiance`` with the real exposure."""
    sensor = ApsSensor(cond.aps, np.random.default_rng(seed))
    frames = []
    for _ in range(n):
        sensor.exposure_us = exposure_us
        frames.append((sensor.read(mean_irradiance) >> 8).astype(np.uint8))
    return np.stack(frames)


def emulate_dvs(log_frames: np.ndarray, frame_t: np.ndarray, cond: Condition, step_us: float, seed: int) -> np.ndarray:
    """Our DVS driven by log intensity interpolated linearly between the frame times (events, time-sorted)."""
    knee = cond.dvs.knee
    rng = np.random.default_rng(seed)
    sensor = DvsSensor(cond.dvs, rng, np.exp(log_frames[0]).ravel(), float(frame_t[0]))  # in the steady state of leak
    events = []
    for i in range(len(frame_t) - 1):
        t0, t1 = float(frame_t[i]), float(frame_t[i + 1])
        steps = max(1, int(np.ceil((t1 - t0) / step_us)))
        for k in range(1, steps + 1):
            a = k / steps
            level = (1 - a) * log_frames[i] + a * log_frames[i + 1]
            events.append(sensor.step(np.maximum(np.exp(level), knee).ravel(), t0 + a * (t1 - t0)))
    ev = np.concatenate(events)
    return ev[np.argsort(ev["t"], kind="stable")]


def event_stats(
    events: np.ndarray, log_frames: np.ndarray, frames: np.ndarray, frame_t: np.ndarray, static: np.ndarray
):
    """Counts, ON share, static-pixel noise rates and events per unit log change over the frames' interval."""
    h, w = static.shape
    ev = events[(events["t"] >= frame_t[0]) & (events["t"] < frame_t[-1])]
    seconds = (frame_t[-1] - frame_t[0]) / 1e6
    pix = ev["y"].astype(np.int64) * w + ev["x"]
    on = ev["p"] > 0
    flat_static = static.ravel()
    at_static = flat_static[pix]
    log_flat = log_frames.reshape(len(log_frames), -1)
    change = np.abs(np.diff(log_flat, axis=0)[:, ~flat_static]).sum()
    ends = np.arange(0, len(frame_t), NET_FRAMES)
    interval = np.searchsorted(frame_t[ends], ev["t"], side="right") - 1
    keep = interval < len(ends) - 1
    cells = (len(ends) - 1) * h * w
    net = np.bincount(interval[keep] * h * w + pix[keep], np.where(on, 1.0, -1.0)[keep], minlength=cells)
    net = net.reshape(len(ends) - 1, h * w)
    d = np.diff(log_flat[ends], axis=0)
    bright = frames[ends].reshape(len(ends), -1) >= BRIGHT_DN
    valid = bright[:-1] & bright[1:] & ~flat_static
    n_static = int(flat_static.sum())
    return {
        "count": len(ev),
        "on_fraction": float(on.mean()) if len(ev) else float("nan"),
        "static_rate_hz": float(at_static.sum() / n_static / seconds),
        "static_on_rate_hz": float((at_static & on).sum() / n_static / seconds),
        "static_off_rate_hz": float((at_static & ~on).sum() / n_static / seconds),
        "static_pixel_s": n_static * seconds,
        "moving_count": int((~at_static).sum()),
        "events_per_abs_dlog": float((~at_static).sum() / change),
        "net_per_dlog": float((net[valid] * d[valid]).sum() / (d[valid] ** 2).sum()),
        "counts": np.bincount(pix, minlength=h * w).reshape(h, w),
    }


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel().astype(np.float64), b.ravel().astype(np.float64))[0, 1])


def _blocks(counts: np.ndarray) -> np.ndarray:
    h, w = (s // BLOCK * BLOCK for s in counts.shape)
    return counts[:h, :w].reshape(h // BLOCK, BLOCK, w // BLOCK, BLOCK).sum(axis=(1, 3))


def calibrate(rec: Aedat4Recording, condition: str = "day", step_us: float = 1000.0, seed: int = 0) -> list[Row]:
    """Every compared quantity of a real recording and of our emulator driven by its frames."""
    cond = load_condition(condition)
    frames, exposure = rec.frames, (rec.exposure_end_us - rec.exposure_begin_us).astype(np.float64)
    static = static_mask(frames)
    real_aps = aps_noise(frames, static)
    e = irradiance(frames, exposure, cond)
    held = np.where(static, e.mean(axis=0), e)  # static pixels: the scene, without the APS's noise
    ours_frames = emulate_aps(_box(_box(e.mean(axis=0), 31), 31), float(np.median(exposure)), len(frames), cond, seed)
    ours_aps = aps_noise(ours_frames, static)
    log_frames = log_response(held, cond.dvs.knee)
    real = event_stats(rec.events, log_frames, frames, rec.frame_t, static)
    ours_events = emulate_dvs(log_frames, rec.frame_t, cond, step_us, seed)
    ours = event_stats(ours_events, log_frames, frames, rec.frame_t, static)
    pixel_r = _correlation(real["counts"], ours["counts"])
    block_r = _correlation(_blocks(real["counts"]), _blocks(ours["counts"]))
    rows = [
        Row("static_pixels", "fraction", float(static.mean()), float(static.mean()), "same mask (from the real APS)"),
        Row("dvs_noise_rate", "Hz/pixel", real["static_rate_hz"], ours["static_rate_hz"], "events on static pixels"),
        Row("dvs_noise_on_rate", "Hz/pixel", real["static_on_rate_hz"], ours["static_on_rate_hz"], ""),
        Row("dvs_noise_off_rate", "Hz/pixel", real["static_off_rate_hz"], ours["static_off_rate_hz"], ""),
        Row("dvs_noise_exposure", "pixel-seconds", real["static_pixel_s"], ours["static_pixel_s"], "static pixels"),
        Row("aps_temporal_noise", "DN", real_aps["temporal_dn"], ours_aps["temporal_dn"], "static pixels, all levels"),
        Row("aps_read_noise", "DN", real_aps["read_dn"], ours_aps["read_dn"], f"static pixels below {DARK_DN:.0f} DN"),
        Row(
            "aps_read_noise_frac",
            "of full scale",
            real_aps["read_dn"] / FULL_SCALE,
            ours_aps["read_dn"] / FULL_SCALE,
            "",
        ),
        Row("aps_column_fpn", "DN", real_aps["column_fpn_dn"], ours_aps["column_fpn_dn"], "std of column offsets"),
        Row(
            "aps_pixel_fpn", "DN", real_aps["pixel_fpn_dn"], ours_aps["pixel_fpn_dn"], "flat static pixels; upper bound"
        ),
        Row("aps_pixel_fpn_frac", "of level", real_aps["pixel_fpn_frac"], ours_aps["pixel_fpn_frac"], "upper bound"),
        Row("events", "count", real["count"], ours["count"], "frames' interval"),
        Row("events_on", "fraction", real["on_fraction"], ours["on_fraction"], ""),
        Row("events_moving", "count", real["moving_count"], ours["moving_count"], "non-static pixels"),
        Row(
            "events_per_abs_dlog",
            "1/log unit",
            real["events_per_abs_dlog"],
            ours["events_per_abs_dlog"],
            "moving pixels; per summed abs(dlog I) between frames",
        ),
        Row("net_events_per_dlog", "1/log unit", real["net_per_dlog"], ours["net_per_dlog"], "~ 1 / threshold"),
        Row("pixel_count_correlation", "Pearson r", pixel_r, float("nan"), "real vs ours, per pixel"),
        Row("block_count_correlation", "Pearson r", block_r, float("nan"), f"real vs ours, {BLOCK} x {BLOCK} blocks"),
    ]
    return rows


def recommend(rows: list[Row], condition: str = "day") -> dict[str, float]:
    """Day-condition values that would bring our numbers to the real ones (each scaled by its measured ratio)."""
    cond = load_condition(condition)
    r = {row.key: row for row in rows}
    leak_real = r["dvs_noise_on_rate"].real - r["dvs_noise_off_rate"].real  # leak: ON only; shot: half ON
    leak_ours = r["dvs_noise_on_rate"].ours - r["dvs_noise_off_rate"].ours
    off = r["dvs_noise_off_rate"]
    off_real = max(off.real, POISSON_95_OF_ZERO / r["dvs_noise_exposure"].real)  # no OFF event: its 95% bound
    model_read = FULL_SCALE * 10 ** (-cond.aps.dynamic_range_db / 20)  # our read noise in DN of 255
    other = max(r["aps_read_noise"].ours ** 2 - model_read**2, 0.0)  # what else our dark pixels show (shot, ADC)
    read = np.sqrt(max(r["aps_read_noise"].real ** 2 - other, 0.0))
    fpn_ratio = r["aps_pixel_fpn_frac"].real / max(r["aps_pixel_fpn_frac"].ours, 1e-9)
    return {
        "dvs.threshold": cond.dvs.threshold * r["net_events_per_dlog"].ours / r["net_events_per_dlog"].real,
        "dvs.leak_hz": cond.dvs.leak_hz * max(leak_real, 0.0) / leak_ours if leak_ours > 0 else cond.dvs.leak_hz,
        "dvs.shot_noise_hz": cond.dvs.shot_noise_hz * off_real / off.ours if off.ours > 0 else cond.dvs.shot_noise_hz,
        "aps.dynamic_range_db": 20 * np.log10(FULL_SCALE / read) if read > 0 else cond.aps.dynamic_range_db,
        "aps.gain_fpn": cond.aps.gain_fpn * fpn_ratio,
    }


def _cell(value: float) -> str:
    return "-" if np.isnan(value) else f"{value:.4g}"


def write_report(rows: list[Row], recommended: dict[str, float], source: Path, out_dir: Path, condition: str) -> list:
    """results/calibration.md (table, recommendations, methods) and calibration.csv (the table)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cond = load_condition(condition)
    with open(out_dir / "calibration.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["quantity", "unit", "real", "ours", "note"])
        writer.writerows([row.key, row.unit, f"{row.real:.6g}", f"{row.ours:.6g}", row.note] for row in rows)
    current = {"dvs": cond.dvs, "aps": cond.aps}
    lines = [
        f"# Emulator calibration against a real DAVIS346 ({source.name})",
        "",
        f"Written by `evsteer-calibrate`: ours = the `{condition}` condition (conf/synth/condition/{condition}.yaml)",
        "driven by the real recording's frames. Rates are per pixel, levels in DN of the uint8 frames (255 = full",
        "scale).",
        "",
        "| quantity | unit | real DAVIS346 | ours | note |",
        "|---|---|---|---|---|",
        *(f"| {row.key} | {row.unit} | {row.real:.4g} | {_cell(row.ours)} | {row.note} |" for row in rows),
        "",
        "## Parameters that would match",
        "",
        "| parameter | now | to match |",
        "|---|---|---|",
        *(
            f"| {key} | {getattr(current[key.split('.')[0]], key.split('.')[1]):.4g} | {value:.4g} |"
            for key, value in recommended.items()
        ),
        "",
        "## Method",
        "",
        *(
            line.strip()
            for line in __doc__.split("Methods (and their limits) are written into the report; in short:")[1]
            .strip()
            .splitlines()
        ),
        "",
    ]
    (out_dir / "calibration.md").write_text("\n".join(lines))
    return [out_dir / "calibration.md", out_dir / "calibration.csv"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="evsteer-calibrate", description=__doc__.splitlines()[0])
    parser.add_argument(
        "file",
        nargs="?",
        default=DEFAULT_FILE,
        help=f"real DAVIS346 recording (.aedat4); default: the checkout's {RECORDING}",
    )
    parser.add_argument("--out", default=str(RESULTS_DIR), help="folder for calibration.md and calibration.csv")
    parser.add_argument("--condition", default="day", help="the synthetic condition compared (conf/synth/condition)")
    parser.add_argument("--step-us", type=float, default=1000.0, help="DVS emulation step between frames")
    args = parser.parse_args(argv)
    if args.file is None:
        parser.error(f"give the DAVIS346 recording to compare with: the default, {RECORDING}, is in a checkout only")
    try:
        rec = read_aedat4(args.file)
    except Aedat4Error as exc:
        print(f"evsteer-calibrate: {exc}", file=sys.stderr)
        return 2
    rows = calibrate(rec, args.condition, args.step_us)
    recommended = recommend(rows, args.condition)
    for path in write_report(rows, recommended, rec.path, Path(args.out), args.condition):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
