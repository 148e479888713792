"""Composition of the evsteer-train config: every group, invalid choices, incompatible combinations, --cfg job."""

import subprocess
import sys

import pytest
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from evsteer.paths import CONF_DIR
from evsteer.tables.spec import compose_job as compose_train
from evsteer.training.tracking import config_hash, run_name, run_tags
from evsteer.training.train import ConfigError, check_config

# The key of each group's node that says which option it holds, as that option's file sets it (a preset: `preset`).
MARKS = {
    "dataset": "name",
    "subset": "name",
    "modality": "name",
    "preparation": "name",
    "model": "name",
    "init": "name",
    "loss": "_target_",
    "trainer": "accelerator",
    "callbacks": "model_checkpoint._target_",
    "logger": "_target_",
}
GROUPS = (*MARKS, "preset")


def options(group):
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def leaves(node, prefix=""):
    """Dotted key -> value of a nested dict's leaves, interpolations left as written."""
    flat = {}
    for key, value in node.items():
        flat.update(leaves(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
    return flat


def own_values(group, option):
    """Dotted key -> value of what an option file sets itself (its defaults list left out)."""
    node = OmegaConf.to_container(OmegaConf.load(CONF_DIR / group / f"{option}.yaml"))
    node.pop("defaults", None)
    return leaves(node)


@pytest.mark.parametrize("group, option", [(g, o) for g in GROUPS for o in options(g)])
def test_every_group_option_composes(group, option):
    extra = ["dataset.manifest=/tmp/m.csv"] if (group, option) == ("dataset", "manifest") else []
    cfg = compose_train([f"{group}={option}", *extra, "paths.output_dir=/tmp/out"])
    OmegaConf.resolve(cfg)
    if group == "preset":
        assert cfg.preset == option
    else:
        mark = own_values(group, option).get(MARKS[group])
        assert mark is not None and OmegaConf.select(cfg[group], MARKS[group]) == mark
    assert cfg.model.net._target_.startswith("evsteer.models.")
    assert cfg.logger.tracking_uri.startswith("sqlite:///")


@pytest.mark.parametrize("group", [g for g in MARKS if len(options(g)) > 1])
def test_each_option_of_a_group_has_its_own_mark(group):
    marks = [own_values(group, option).get(MARKS[group]) for option in options(group)]
    assert None not in marks and len(set(marks)) == len(marks)


@pytest.mark.parametrize("preset", options("preset"))
def test_what_a_preset_sets_wins_over_the_groups_it_tunes(preset):
    own = own_values("preset", preset)
    composed = leaves(OmegaConf.to_container(compose_train([f"preset={preset}"]), resolve=False))
    assert {key: composed[key] for key in own} == own
    without = leaves(OmegaConf.to_container(compose_train(["~preset"]), resolve=False))
    assert any(without.get(key) != value for key, value in own.items())  # it does change something


def test_groups_have_the_issue_options():
    assert options("model") == ["cnn_lstm", "pilotnet", "resnet18", "resnet18_late_fusion", "resnet50"]
    assert options("init") == ["imagenet", "random"]
    assert {"smoke", "cpu", "paper"} <= set(options("preset"))
    assert {"grayscale", "diff", "events"} <= set(options("modality"))
    assert {"voxel", "time_surface", "events_fixed_count", "fusion"} <= set(options("modality"))


def test_defaults_and_presets():
    cfg = compose_train(["paths.output_dir=/tmp/out"])
    assert (cfg.model.name, cfg.modality.name, cfg.modality.window_ms, cfg.subset.name, cfg.preset) == (
        "resnet50",
        "events",
        50,
        "day_sun",
        "cpu",
    )
    paper = compose_train(["preset=paper"])
    assert paper.optimizer.lr == 1e-4 and paper.data.batch_size == 32
    assert paper.trainer.max_epochs == 100 and paper.trainer.limit_train_batches == 2000
    assert paper.trainer.accelerator == "gpu"
    smoke = compose_train(["preset=smoke"])
    assert smoke.trainer.max_epochs == 1 and smoke.dataset.size == "smoke"


def test_any_integration_time_composes():
    assert compose_train(["modality.window_ms=12.5"]).modality.window_ms == 12.5


def test_invalid_choice_lists_the_options():
    with pytest.raises(ConfigCompositionException) as err:
        compose_train(["model=resnet34"])
    message = str(err.value)
    assert "resnet34" in message and "Available options" in message
    for name in options("model"):
        assert name in message


def test_table_slot_takes_files_of_the_table_group(tmp_path):
    table_dir = tmp_path / "table"
    table_dir.mkdir()
    (table_dir / "demo.yaml").write_text(
        "# @package _global_\ntable:\n  name: demo\n  row: r1\n  column: c1\n  sweep_id: abc\nmodel: {name: resnet18}\n"
    )
    cfg = compose_train([f"hydra.searchpath=[file://{tmp_path}]", "table=demo", "paths.output_dir=/tmp/out"])
    assert cfg.table.name == "demo" and cfg.model.name == "resnet18"
    tags = run_tags(cfg)
    assert (tags["table"], tags["row"], tags["column"], tags["sweep_id"]) == ("demo", "r1", "c1", "abc")


def test_the_paper_tables_are_the_table_group_on_the_search_path():
    assert compose_train(["table=table3"]).table.name == "table3"
    with pytest.raises(ConfigCompositionException) as err:
        compose_train(["table=table9"])
    message = str(err.value)
    assert "Could not find 'table/table9'" in message and "table3" in message


@pytest.mark.parametrize("model", ["pilotnet", "cnn_lstm"])
def test_imagenet_init_for_a_baseline_is_refused(model):
    cfg = compose_train([f"model={model}", "init=imagenet"])
    with pytest.raises(ConfigError, match=f"model={model} has none: use init=random"):
        check_config(cfg)


def test_missing_resume_checkpoint_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="no checkpoint file"):
        check_config(compose_train([f"ckpt_path={tmp_path}/last.ckpt"]))


def test_tags_name_and_hash():
    cfg = compose_train(["model=resnet18", "subset=night", "modality=diff", "seed=3", "paths.output_dir=/tmp/a"])
    tags = run_tags(cfg)
    assert {k: tags[k] for k in ("subset", "modality", "window_ms", "model", "init", "preset", "seed")} == {
        "subset": "night",
        "modality": "diff",
        "window_ms": "50",
        "model": "resnet18",
        "init": "random",
        "preset": "cpu",
        "seed": "3",
    }
    assert run_name(tags) == "resnet18-random-diff50ms-night-cpu-seed3"
    fallback = {**tags, "init": "imagenet", "init_effective": "random (ImageNet weights unavailable)"}
    assert run_name(fallback) == "resnet18-imagenet-fallback-random-diff50ms-night-cpu-seed3"
    assert run_name({**tags, "init": "imagenet", "init_effective": "imagenet"}).startswith("resnet18-imagenet-diff")
    assert "table" not in tags
    same = compose_train(
        [
            "model=resnet18",
            "subset=night",
            "modality=diff",
            "seed=3",
            "paths.output_dir=/tmp/b",
            "data.num_workers=2",
            "logger.tracking_uri=http://elsewhere:5000",
        ]
    )
    assert config_hash(same) == tags["config_hash"]
    for change in ("seed=4", "modality.window_ms=25", "optimizer.lr=0.01", "model=resnet50"):
        other = compose_train(
            ["model=resnet18", "subset=night", "modality=diff", "seed=3", change, "paths.output_dir=/tmp/a"]
        )
        assert config_hash(other) != tags["config_hash"], change


def test_cfg_job_prints_the_resolved_config():
    out = subprocess.run(
        [sys.executable, "-m", "evsteer.training.train", "--cfg", "job", "--resolve", "model=pilotnet", "preset=smoke"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "name: pilotnet" in out.stdout and "tracking_uri: sqlite:///" in out.stdout


def test_input_too_small_for_the_baselines_is_refused():
    cfg = compose_train(["model=cnn_lstm", "preparation.output_size=[32,43]"])
    with pytest.raises(ConfigError, match=r"at least 61 x 61 pixels, but preparation.output_size is \[32, 43\]"):
        check_config(cfg)
    check_config(compose_train(["model=resnet18", "preparation.output_size=[32,43]"]))
