"""evsteer-inspect FILE [--json]: what is in a raw DDD17/DDD20 recording or a DV .aedat4 file, before using it."""

from __future__ import annotations

import argparse
import json
import sys

from evsteer.data.aedat4 import Aedat4Error, read_aedat4, summarize_aedat4
from evsteer.data.ddd17 import Recording, RecordingError
from evsteer.data.ddd17.example import write_example_recording
from evsteer.data.ddd17.summary import summarize_recording


def format_drift(clock: dict) -> str:
    """The applied drift with its standard error, or the unresolved estimate that was dropped for it."""
    se = "n/a" if clock["drift_se_ppm"] is None else f"{clock['drift_se_ppm']:.2f}"
    if clock["drift_resolved"]:
        return f"drift {clock['drift_ppm']:+.2f} +- {se} ppm"
    return f"drift 0 (offset only: fitted {clock['drift_fit_ppm']:+.2f} +- {se} ppm is not beyond 3 SE)"


def format_summary(s: dict) -> str:
    """Human-readable lines of a recording summary."""
    ev, fr, clk, sk = s["events"], s["frames"], s["clock"], s["skipped"]

    def num(v, fmt="{:,.0f}"):
        return "n/a" if v is None else fmt.format(v)

    lines = [
        f"file        {s['file']} ({s['size_bytes'] / 1e6:,.1f} MB)",
        f"duration    {s['duration_s']:.3f} s",
        f"events      {ev['count']:,}  mean {num(ev['mean_rate_ev_s'])} ev/s  peak {num(ev['peak_rate_ev_s'])} ev/s"
        f" (1 s bins)  ON {num(ev['on_fraction'], '{:.1%}')}",
        f"frames      {fr['count']:,}  {num(fr['rate_hz'], '{:.2f}')} Hz",
        f"steering    {num(s['steering_deg'] and s['steering_deg'][0], '{:.1f}')} .. "
        f"{num(s['steering_deg'] and s['steering_deg'][1], '{:.1f}')} deg",
        f"speed       {num(s['speed_kmh'] and s['speed_kmh'][0], '{:.1f}')} .. "
        f"{num(s['speed_kmh'] and s['speed_kmh'][1], '{:.1f}')} km/h",
        f"clock       host = device + {clk['offset_us']:,.0f} us, {format_drift(clk)}, "
        f"residual MAD {clk['residual_mad_us']:.0f} us, max {clk['residual_max_us']:.0f} us "
        f"({clk['packets_used']} packets, {clk['packets_rejected']} rejected)",
    ]
    if len(clk["segments"]) > 1:
        lines += [
            f"  segment {i}   rows {seg['start_row']:,}..{seg['stop_row']:,}: host = device + "
            f"{seg['offset_us']:,.0f} us, {format_drift(seg)}, residual max {seg['residual_max_us']:.0f} us "
            f"({seg['packets_used']} packets)"
            for i, seg in enumerate(clk["segments"])
        ]
    lines += [
        f"wraps       {s['clock_wraps']} clock wrap(s), {s['timestamp_resets']} reset(s), "
        f"{len(clk['segments'])} clock segment(s)",
        f"packets     {', '.join(f'{k} {v:,}' for k, v in s['packets'].items())}",
        f"skipped     {sk['damaged_packets']} damaged packet(s), {sk['invalid_events']:,} invalid event(s), "
        f"{sk['out_of_bounds_events']:,} out-of-sensor event(s), {sk['imu_packets']:,} IMU packet(s), "
        f"{sk['empty_rows']} empty row(s), special events {sk['special_events'] or 'none'}",
        f"rows        {s['rows']['data']:,} data rows, {s['rows']['zero_tail']:,} zero-tail rows",
        "signals",
    ]
    empty = [name for name, sig in s["signals"].items() if sig["samples"] == 0]
    for name, sig in s["signals"].items():
        if sig["samples"]:
            lines.append(
                f"  {name:<32} {sig['samples']:>7,} samples  {num(sig['min'], '{:.3f}')} .. "
                f"{num(sig['max'], '{:.3f}')}  {num(sig['rate_hz'], '{:.1f}')} Hz"
            )
    if empty:  # the recorder creates every signal group, also those the car never sent
        lines.append(f"  {len(empty)} empty signal group(s): {', '.join(empty)}")
    lines += [f"  damage: {d}" for d in sk["damage_examples"]]
    return "\n".join(lines)


def format_aedat4_summary(s: dict) -> str:
    """Human-readable lines of an AEDAT4 summary: the DDD17 summary's event and frame lines, plus exposure."""
    ev, fr = s["events"], s["frames"]

    def num(v, fmt="{:,.0f}"):
        return "n/a" if v is None else fmt.format(v)

    exposure = fr["exposure_ms"]
    return "\n".join(
        [
            f"file        {s['file']} ({s['size_bytes'] / 1e6:,.1f} MB, AEDAT4, sensor {s['sensor'][0]} x "
            f"{s['sensor'][1]})",
            f"duration    {s['duration_s']:.3f} s",
            f"events      {ev['count']:,}  mean {num(ev['mean_rate_ev_s'])} ev/s  peak {num(ev['peak_rate_ev_s'])} "
            f"ev/s (1 s bins)  ON {num(ev['on_fraction'], '{:.1%}')}",
            f"frames      {fr['count']:,}  {num(fr['rate_hz'], '{:.2f}')} Hz  mean level "
            f"{num(fr['mean_level'], '{:.1f}')} / 255",
            "exposure    " + ("n/a" if exposure is None else f"{exposure[0]:.3f} .. {exposure[1]:.3f} ms"),
            f"packets     {', '.join(f'{k} {v:,}' for k, v in s['packets'].items())}",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="evsteer-inspect", description=__doc__)
    parser.add_argument("file", help="raw recording (rec*.hdf5) or DV recording (*.aedat4)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument(
        "--write-example", action="store_true", help="first write a small example recording to FILE, then inspect it"
    )
    args = parser.parse_args(argv)
    try:
        if args.write_example:
            write_example_recording(args.file)
        if args.file.lower().endswith(".aedat4"):
            summary = summarize_aedat4(read_aedat4(args.file))
            text = format_aedat4_summary
        else:
            with Recording(args.file) as rec:
                summary = summarize_recording(rec)
            text = format_summary
    except (RecordingError, Aedat4Error, OSError) as exc:
        print(f"evsteer-inspect: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary) if args.json else text(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
