"""Input representations as components: each module owns one representation's cache, inputs and scaling.

``conf/modality/*.yaml`` chooses one by ``_target_``; preparation only calls the ``Representation`` interface.
"""

from evsteer.data.representations.base import Representation
from evsteer.data.representations.event_counts import EventCounts
from evsteer.data.representations.fusion import Fusion
from evsteer.data.representations.grayscale import Grayscale
from evsteer.data.representations.grayscale_diff import GrayscaleDiff
from evsteer.data.representations.time_surface import TimeSurface
from evsteer.data.representations.voxel_grid import VoxelGrid

__all__ = ["EventCounts", "Fusion", "Grayscale", "GrayscaleDiff", "Representation", "TimeSurface", "VoxelGrid"]
