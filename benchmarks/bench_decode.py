"""Decode speed of raw recordings: Recording.events() vs a per-packet decoder, measured in one run.

    python benchmarks/bench_decode.py [--seconds 60] [--rate 1e6] [--json FILE]

Writes a recording (default 60 s at ~1 M events/s) to a temporary folder, then prints events per second of
``Recording.events()`` (HDF5 reading included) next to a straightforward per-packet decoder (one h5py read and one
NumPy decode per row), their ratio, the time to read only the rows, and the peak memory of iterating the recording
in one-second windows against reading it whole (peak resident set of a fresh process).
``events()`` is timed twice: its first call in the process also pays numba's one-time start (loading the compiled
kernels from numba's cache, ~0.3 s; compiling them, ~3 s, when there is no cache yet), the second is the steady rate.
Targets: >= 50 M events/s on one core, >= 4x the per-packet decoder.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
from report import Figures, json_argument, print_machine

from evsteer.common import SENSOR_HEIGHT, SENSOR_WIDTH
from evsteer.data.ddd17 import EVENT_DTYPE, Recording, caer, write_recording
from evsteer.data.ddd17.recording import _fresh_events


def synthetic_events(seconds: float, rate: float, seed: int = 0) -> list[np.ndarray]:
    """Random events in one-second chunks (bounded memory while writing)."""
    rng = np.random.default_rng(seed)
    chunks = []
    t0 = (1 << 31) - int(seconds * 5e5)  # a wrap in the middle
    for s in range(int(seconds)):
        n = int(rate)
        ev = np.empty(n, EVENT_DTYPE)
        ev["t"] = np.sort(rng.integers(t0 + s * 1_000_000, t0 + (s + 1) * 1_000_000, n))
        ev["x"] = rng.integers(0, SENSOR_WIDTH, n)
        ev["y"] = rng.integers(0, SENSOR_HEIGHT, n)
        ev["p"] = rng.integers(0, 2, n)
        chunks.append(ev)
    return chunks


def per_packet_decode(path: Path) -> int:
    """The baseline: read each row with h5py and decode its packet with NumPy, one row at a time."""
    parts = []
    with h5py.File(path) as f:
        data, stamps = f["dvs/data"], f["dvs/timestamp"]
        n = int(np.flatnonzero(stamps[:] > 0)[-1]) + 1
        for i in range(n):
            _, header, payload = data[i]
            h = header.view(caer.HEADER_DTYPE)[0]
            if h["etype"] != caer.POLARITY:
                continue
            words = payload[: h["enumber"] * 8].view("<u4").reshape(-1, 2)
            d = words[:, 0]
            ev = np.empty(len(d), EVENT_DTYPE)
            ev["t"] = (np.int64(h["eoverflow"]) << 31) | words[:, 1].astype(np.int64)
            ev["x"], ev["y"], ev["p"] = d >> 17, (d >> 2) & 0x7FFF, (d >> 1) & 1
            parts.append(ev[(d & 1) == 1])
    return len(np.concatenate(parts))


def read_rows_only(path: Path) -> float:
    start = time.perf_counter()
    with h5py.File(path) as f:
        data = f["dvs/data"]
        for a in range(0, len(data), 2048):
            data[a : a + 2048, 1:]
    return time.perf_counter() - start


def peak_rss(path: Path, mode: str) -> int:
    """Peak resident set (VmHWM, bytes) of a fresh process that reads the recording in 1 s windows or whole."""
    code = (
        "import sys; from pathlib import Path; from evsteer.data.ddd17 import Recording\n"
        "rec = Recording(sys.argv[1]); a, b = rec.host_span_us\n"
        "n = sum(len(rec.events(t, t + 1_000_000)) for t in range(a - 1_000_000, b, 1_000_000)) "
        "if sys.argv[2] == 'windows' else len(rec.events())\n"
        "hwm = [l for l in Path('/proc/self/status').read_text().splitlines() if l.startswith('VmHWM')][0]\n"
        "print(n, int(hwm.split()[1]) * 1024)\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(path), mode], capture_output=True, text=True, check=True)
    return int(out.stdout.split()[1])


def output_floor(n: int) -> float:
    """Seconds to allocate and fill an n-event result from ready columns: the first-touch cost of the output."""
    t = np.arange(n, dtype=np.int64)
    x = np.ones(n, np.uint16)
    p = np.ones(n, np.uint8)
    start = time.perf_counter()
    out = _fresh_events(n)
    for a in range(0, n, 1 << 17):
        part = out[a : a + (1 << 17)]
        part["t"], part["x"], part["y"], part["p"] = (
            t[a : a + (1 << 17)],
            x[a : a + (1 << 17)],
            x[a : a + (1 << 17)],
            p[a : a + (1 << 17)],
        )
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=1e6, help="events per second")
    json_argument(parser)
    args = parser.parse_args()
    print_machine()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rec_bench.hdf5"
        t = time.perf_counter()
        write_recording(path, synthetic_events(args.seconds, args.rate), imu_rate_hz=1000.0)
        print(
            f"wrote {path.stat().st_size / 1e9:.2f} GB ({args.seconds:.0f} s at {args.rate:.2g} ev/s) "
            f"in {time.perf_counter() - t:.1f} s"
        )
        read_rows_only(path)  # warm the page cache for both decoders alike
        rows_s = read_rows_only(path)
        times = []
        for _ in range(2):  # the first call in the process, then the steady rate
            t = time.perf_counter()
            with Recording(path) as rec:
                n = len(rec.events())
            times.append(time.perf_counter() - t)
        first, ours = times
        t = time.perf_counter()
        n_base = per_packet_decode(path)
        base = time.perf_counter() - t
        assert n == n_base, (n, n_base)
        windowed, full = peak_rss(path, "windows"), peak_rss(path, "whole")
        floor = output_floor(n)
    print(f"events                      {n:,}")
    print(f"rows read only (h5py)       {rows_s:6.2f} s")
    print(f"Recording.events()          {ours:6.2f} s  {n / ours / 1e6:7.1f} M events/s  (target >= 50)")
    print(f"  first call in the process {first:6.2f} s  {n / first / 1e6:7.1f} M events/s  (numba's start included)")
    print(f"per-packet decoder          {base:6.2f} s  {n / base / 1e6:7.1f} M events/s")
    print(f"ratio                       {base / ours:6.1f}x  (target >= 4x; first call {base / first:.1f}x)")
    print(
        f"  of which the output's first touch {floor:5.2f} s (allocate + fill {n * 13 / 1e6:,.0f} MB from ready "
        f"columns); without it {n / (ours - floor) / 1e6:.1f} M events/s"
    )
    print(
        f"peak resident memory, 1 s windows {windowed / 1e6:7.1f} MB   whole read {full / 1e6:7.1f} MB "
        f"(fresh processes, interpreter and libraries included)"
    )
    print(f"threads: OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')} (decode is single-threaded)")
    figures = Figures("bench_decode")
    figures.add("Recording.events(), steady", n / ours / 1e6, "M ev/s", "per-packet decoder", n / base / 1e6, 50)
    figures.add(
        "Recording.events() vs per-packet", n / ours / 1e6, "M ev/s", "per-packet decoder", n / base / 1e6, 4, "ratio"
    )
    figures.write(args.json)


if __name__ == "__main__":
    main()
