"""``evsteer-synth``: make (or reuse) the configured synthetic dataset and print its manifest's path."""

from __future__ import annotations

from pathlib import Path

import hydra
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig

from evsteer.data.synthetic.dataset import SyntheticDataset
from evsteer.errors import UserError, reports_user_errors, user_errors_in_one_line
from evsteer.paths import CONF_SOURCE
from evsteer.schema import check_ranges


def synthesize(cfg: DictConfig) -> Path:
    """Manifest of ``cfg.dataset``, made unless complete (``cfg.force``: always), with previews if ``cfg.preview``."""
    target = cfg.dataset.get("_target_")
    if not target or not issubclass(get_class(target), SyntheticDataset):
        raise UserError(
            f"evsteer-synth makes synthetic datasets; dataset={cfg.dataset.name} is not one (_target_: {target}): "
            "use dataset=synthetic"
        )
    return instantiate(cfg.dataset).generate(force=bool(cfg.force), preview=bool(cfg.preview))


@reports_user_errors
@hydra.main(version_base="1.3", config_path=CONF_SOURCE, config_name="synth")
def main(cfg: DictConfig) -> None:
    with user_errors_in_one_line():
        check_ranges(cfg)
        print(synthesize(cfg))


if __name__ == "__main__":
    main()
