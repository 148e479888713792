"""``evsteer-prepare``: prepare (or reuse) the cached samples of a dataset for one modality and integration time."""

from __future__ import annotations

import json
import logging

import hydra
from omegaconf import DictConfig

from evsteer.data.prepare import prepare
from evsteer.errors import reports_user_errors, user_errors_in_one_line
from evsteer.paths import CONF_SOURCE
from evsteer.schema import check_ranges

log = logging.getLogger(__name__)


@reports_user_errors
@hydra.main(version_base="1.3", config_path=CONF_SOURCE, config_name="prepare")
def main(cfg: DictConfig) -> None:
    with user_errors_in_one_line():
        check_ranges(cfg)
        data = prepare(cfg.dataset, cfg.subset.name, cfg.modality, cfg.preparation)
    keys = (
        "modality",
        "window_us",
        "window_events",
        "n_samples",
        "n_sequences",
        "label_stats",
        "event_clip",
        "prepared_now",
        "prepare_timing_s",
        "cache_dir",
    )
    summary = {k: data.info[k] for k in keys if k in data.info}
    summary["input_shape"] = list(data.input_shape)
    log.info("prepared %s", json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
