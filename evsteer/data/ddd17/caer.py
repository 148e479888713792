"""The byte layout of raw DDD17/DDD20 recordings: cAER packets of the DAVIS346 stream and the HDF5 row blocks.

One row of ``dvs/data`` is ``[host µs as ASCII digits, 28-byte header, payload]``. This module holds the layout only
(constants, dtypes, encoders); decoding whole blocks of rows lives in ``decode``.
"""

from __future__ import annotations

import numpy as np

from evsteer.common import SENSOR_HEIGHT, SENSOR_WIDTH

WIDTH = SENSOR_WIDTH
HEIGHT = SENSOR_HEIGHT

ALLOC_ROWS = 2048  # every dataset starts at this many rows and grows by as many, hence a zero tail ...
CHUNK_ROWS = 128  # ... and is chunked, and written, in whole blocks of this many rows

# the OpenXC signal groups the recorder (ddd20-utils record.py) creates in every file, whether the car sends them or not
SIGNAL_GROUPS = (
    "accelerator_pedal_position",
    "brake_pedal_status",
    "engine_speed",
    "fine_odometer_since_restart",
    "fuel_consumed_since_restart",
    "fuel_level",
    "headlamp_status",
    "high_beam_status",
    "ignition_status",
    "lateral_acceleration",
    "latitude",
    "longitude",
    "longitudinal_acceleration",
    "odometer",
    "parking_brake_status",
    "steering_wheel_angle",
    "torque_at_transmission",
    "transmission_gear_position",
    "gear_lever_position",
    "vehicle_speed",
    "windshield_wiper_status",
)

EVENT_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])  # a decoded polarity event

HEADER_DTYPE = np.dtype(
    [
        ("etype", "<i2"),
        ("esource", "<i2"),
        ("esize", "<i4"),
        ("eoffset", "<i4"),
        ("eoverflow", "<i4"),
        ("ecapacity", "<i4"),
        ("enumber", "<i4"),
        ("evalid", "<i4"),
    ]
)
HEADER_SIZE = HEADER_DTYPE.itemsize  # 28

SPECIAL, POLARITY, FRAME, IMU6, IMU9 = 0, 1, 2, 3, 4
ETYPE_NAMES = {SPECIAL: "special", POLARITY: "polarity", FRAME: "frame", IMU6: "imu6", IMU9: "imu9"}

POLARITY_SIZE = 8
FRAME_HEADER_SIZE = 36  # nine uint32 words
FRAME_SIZE = FRAME_HEADER_SIZE + WIDTH * HEIGHT * 2
IMU6_SIZE = 36
IMU9_SIZE = 48
SPECIAL_SIZE = 8
EVENT_SIZES = {SPECIAL: SPECIAL_SIZE, POLARITY: POLARITY_SIZE, FRAME: FRAME_SIZE, IMU6: IMU6_SIZE, IMU9: IMU9_SIZE}
# eoffset: where an event's main timestamp lies (libcaer: the frame's is ts_endframe, word 2)
TS_OFFSETS = {SPECIAL: 4, POLARITY: 4, FRAME: 8, IMU6: 4, IMU9: 4}

TS_BITS = 31
TS_MASK = (1 << TS_BITS) - 1

# special event types (bits 1..7 of the data word)
TIMESTAMP_WRAP = 0
TIMESTAMP_RESET = 1
WRAP_MARKER_TS = 0x7FFFFFFF  # libcaer stamps TIMESTAMP_WRAP with INT32_MAX in a packet of the ending epoch

# frame info word (libcaer frame.h): bit 0 valid, bits 1..3 the number of color channels
FRAME_COLOR_CHANNELS_SHIFT = 1
GRAYSCALE = 1
FRAME_INFO = 1 | GRAYSCALE << FRAME_COLOR_CHANNELS_SHIFT


def encode_header(etype: int, eoverflow: int, number: int, valid: int, esource: int = 1) -> np.ndarray:
    """One 28-byte packet header as uint8, sized as cAER sends packets: capacity = number of events."""
    header = np.zeros(1, HEADER_DTYPE)
    header[0] = (etype, esource, EVENT_SIZES[etype], TS_OFFSETS[etype], eoverflow, number, number, valid)
    return header.view(np.uint8)


def polarity_words(
    x: np.ndarray, y: np.ndarray, p: np.ndarray, t: np.ndarray, valid: np.ndarray | None = None
) -> np.ndarray:
    """(N, 2) uint32 ``[data, ts]`` words of polarity events; ``t`` is the full device time (low 31 bits kept)."""
    valid_bit = np.ones(len(x), np.uint32) if valid is None else np.asarray(valid, np.uint32) & 1
    data = (
        valid_bit
        | (np.asarray(p, np.uint32) & 1) << 1
        | (np.asarray(y, np.uint32) & 0x7FFF) << 2
        | (np.asarray(x, np.uint32) & 0x7FFF) << 17
    )
    words = np.empty((len(x), 2), np.uint32)
    words[:, 0] = data
    words[:, 1] = np.asarray(t, np.int64) & TS_MASK
    return words


def frame_payload(
    image: np.ndarray, ts_start_frame: int, ts_end_frame: int, ts_start_exposure: int, ts_end_exposure: int
) -> np.ndarray:
    """Payload of one full-sensor grayscale frame event (36-byte header, then uint16 pixels row-major).

    The four times are full device times; like every libcaer timestamp only their low 31 bits are stored, the epoch
    goes in the packet's ``eoverflow``.
    """
    if image.shape != (HEIGHT, WIDTH) or image.dtype != np.uint16:
        raise ValueError(f"frame must be uint16 {(HEIGHT, WIDTH)}, got {image.dtype} {image.shape}")
    times = np.array([ts_start_frame, ts_end_frame, ts_start_exposure, ts_end_exposure], np.int64) & TS_MASK
    header = np.array([FRAME_INFO, *times, WIDTH, HEIGHT, 0, 0], "<u4")
    return np.concatenate([header.view(np.uint8), image.astype("<u2", copy=False).reshape(-1).view(np.uint8)])


def special_payload(kind: int, t: int, data: int = 0) -> np.ndarray:
    """Payload of one special event (``kind`` in bits 1..7, ``data`` in bits 8..31)."""
    word = np.array([1 | (kind & 0x7F) << 1 | (data & 0xFFFFFF) << 8, t & TS_MASK], "<u4")
    return word.view(np.uint8)


def imu6_payload(t: np.ndarray, accel: np.ndarray, gyro: np.ndarray, temperature: float = 25.0) -> np.ndarray:
    """Payload of IMU6 events: info, timestamp, accel xyz, gyro xyz, temperature (9 x 4 bytes each)."""
    n = len(t)
    words = np.zeros((n, 9), "<u4")
    words[:, 0] = 1
    words[:, 1] = np.asarray(t, np.int64) & TS_MASK
    floats = words.view("<f4")
    floats[:, 2:5] = accel
    floats[:, 5:8] = gyro
    floats[:, 8] = temperature
    return words.reshape(-1).view(np.uint8)
