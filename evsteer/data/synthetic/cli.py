"""``evsteer-synth``: generate (or reuse) a synthetic dataset preset; prints the manifest's path."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from evsteer.paths import CONF_DIR
from evsteer.data.synthetic.dataset import ensure_dataset


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="synth")
def main(cfg: DictConfig) -> None:
    if cfg.dataset.kind != "synthetic":
        raise SystemExit(f"evsteer-synth makes synthetic datasets; dataset={cfg.dataset.name} is of kind {cfg.dataset.kind}")
    manifest = ensure_dataset(cfg.dataset.root, cfg.dataset.preset, int(cfg.dataset.n_jobs), force=bool(cfg.force),
                              preview=bool(cfg.preview))
    print(manifest)


if __name__ == "__main__":
    main()
