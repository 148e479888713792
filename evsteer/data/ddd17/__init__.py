"""Raw DDD17/DDD20 recordings: reader, writer and the cAER packet layout."""

from evsteer.data.ddd17.reader import ClockFit, Diagnostics, Recording, RecordingError, robust_clock_fit
from evsteer.data.ddd17.writer import EVENT_DTYPE, ClockModel, write_recording

__all__ = [
    "ClockFit",
    "ClockModel",
    "Diagnostics",
    "EVENT_DTYPE",
    "Recording",
    "RecordingError",
    "robust_clock_fit",
    "write_recording",
]
