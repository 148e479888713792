"""``evsteer-probe``: the linear probe alone, in seconds: how much of the steering a linear map of coarse inputs gets.

evsteer-probe subset=day_sun modality=events      # the samples evsteer-train would prepare for these overrides
evsteer-probe dataset=ddd17 dataset.root=/path preparation=paper probe.grid=[8,8]

It takes the train config (dataset, subset, modality, preparation, preset and the ``probe`` node), prepares the
same samples a training run would (reusing their cache) and prints the probe's train, validation and test EVA and
RMSE: a check on real data before GPU hours, and the floor a CNN should beat.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from evsteer.data.prepare import prepare
from evsteer.paths import CONF_SOURCE
from evsteer.probe import linear_probe


@hydra.main(version_base="1.3", config_path=CONF_SOURCE, config_name="train")
def main(cfg: DictConfig) -> None:
    data = prepare(cfg.dataset, cfg.subset.name, cfg.modality, cfg.preparation)
    result = linear_probe(data, cfg.probe.grid, cfg.probe.alphas)
    print(
        f"{cfg.dataset.name} / {cfg.subset.name} / {cfg.modality.name} {cfg.modality.window_ms:g} ms / "
        f"preparation {cfg.preparation.name} / preset {cfg.preset}"
    )
    print("\n".join(result.report()))


if __name__ == "__main__":
    main()
