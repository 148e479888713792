"""Synthetic DAVIS346 driving recordings in the raw DDD17 layout: the framework's embedded default dataset.

``SyntheticDataset`` (the ``dataset=synthetic`` config node) makes or reuses a whole dataset with its manifest;
``generate_recording`` writes one recording under a condition given by name, mapping or ``Condition``.
"""

from evsteer.data.synthetic.config import Condition, Size, compose_config, load_condition
from evsteer.data.synthetic.dataset import SyntheticDataset
from evsteer.data.synthetic.recording import generate_recording

__all__ = ["Condition", "Size", "SyntheticDataset", "compose_config", "generate_recording", "load_condition"]
