"""Synthetic DAVIS346 driving recordings in the raw DDD17 layout: the framework's embedded default dataset.

``generate_recording`` writes one recording; ``ensure_dataset`` makes (or reuses) a whole preset with its manifest.
"""

from evsteer.data.synthetic.config import load_condition, load_preset
from evsteer.data.synthetic.dataset import ensure_dataset
from evsteer.data.synthetic.recording import generate_recording

__all__ = ["ensure_dataset", "generate_recording", "load_condition", "load_preset"]
