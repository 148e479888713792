"""Raw DDD17/DDD20 recordings: ``caer`` byte layout, ``decode`` rows to events and frames with diagnostics,
``heap`` payload cells straight from the file, ``polarity`` the fused event pass, ``clock`` device <-> host time,
``recording`` the reading API, ``writer`` the recorder; ``summary``, ``example`` on top.
"""

from evsteer.data.ddd17.caer import EVENT_DTYPE
from evsteer.data.ddd17.clock import ClockFit, ClockModel, ClockSegment, robust_clock_fit
from evsteer.data.ddd17.decode import Diagnostics
from evsteer.data.ddd17.recording import Recording, RecordingError
from evsteer.data.ddd17.writer import write_recording

__all__ = [
    "EVENT_DTYPE",
    "ClockFit",
    "ClockModel",
    "ClockSegment",
    "Diagnostics",
    "Recording",
    "RecordingError",
    "robust_clock_fit",
    "write_recording",
]
