"""APS + DVS fusion: the fused cache and its alignment, the stacked channels, the late-fusion network, a smoke run."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import torchvision
from hydra import compose, initialize_config_dir
from mlflow.tracking import MlflowClient
from prepare_helpers import compose_cfg, prepare_config, write_dataset, write_drive

from evsteer.cli.reproduce import sweep_needs
from evsteer.data.ddd17 import RecordingError
from evsteer.data.manifest import ManifestEntry, write_manifest
from evsteer.data.prepare import component
from evsteer.data.representations import EventCounts, Fusion, Grayscale, GrayscaleDiff
from evsteer.data.settings import PreparationError
from evsteer.models.late_fusion import LateFusionInputError, LateFusionResNet
from evsteer.models.resnet import adapt_first_conv
from evsteer.paths import CONF_DIR
from evsteer.tables.estimate import estimate
from evsteer.tables.spec import compose_job, load_table_spec
from evsteer.training.train import build_module, train

FUSION = "evsteer.data.representations.Fusion"
SMALL = "preparation.output_size=[26,35]"


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> tuple[Path, Path]:
    """One 7 s recording (frame k: every pixel 300 * (k + 1), one every 50 ms) and a cache folder for it."""
    root = tmp_path_factory.mktemp("fusion")
    return write_dataset(root / "drives", n=1, seconds=7.0, rate_hz=5_000), root / "cache"


@pytest.fixture(scope="module")
def prepared(drives):
    """The same recording prepared as fusion, as events alone and as grayscale alone."""
    manifest, cache = drives
    return {
        m: prepare_config(compose_cfg(manifest, cache, f"modality={m}", SMALL))
        for m in ("fusion", "events", "grayscale")
    }


def test_the_fused_cache_holds_both_parts_on_one_grid_under_a_key_of_its_own(prepared):
    fusion, events, grayscale = (prepared[m].info["cache_files"][0] for m in ("fusion", "events", "grayscale"))
    assert len({fusion, events, grayscale}) == 3  # the cache kind enters the key
    with h5py.File(fusion) as f, h5py.File(events) as e, h5py.File(grayscale) as g:
        n = len(f["t_end_us"])
        assert f["counts"].dtype == np.uint16 and f["counts"].shape == (n, 2, 26, 35)
        assert f["count_hist"].shape == (n, 2, 256) and f["frames"].dtype == np.uint16
        assert f["frames"].shape == (len(f["frame_t_us"]), 26, 35) and f["frame_index"].shape == (n, 2)
        np.testing.assert_array_equal(f["counts"][:], e["counts"][:])
        np.testing.assert_array_equal(f["frames"][:], g["frames"][:])
        np.testing.assert_array_equal(f["frame_index"][:], g["frame_index"][:])
    assert prepared["fusion"].input_shape == (3, 26, 35)


def test_each_window_gets_the_last_frame_whose_exposure_ended_before_its_end(prepared):
    data = prepared["fusion"]
    with h5py.File(data.info["cache_files"][0]) as f:
        frame_t, t_end, chosen = f["frame_t_us"][:], f["t_end_us"][:], f["frame_index"][:, 0]
    for k, end in enumerate(t_end):  # window ends are exclusive, as for the events
        latest = -1
        for j, t in enumerate(frame_t):
            if t < end:
                latest = j
        assert chosen[k] == latest
    for split in data.splits.values():  # the frame channel shows that frame: frame j is 300 * (j + 1) everywhere
        expected = np.array([max(j for j, t in enumerate(frame_t) if t < end) for end in split.t_us])
        frame_channel = split.inputs(slice(None))[:, -1]
        expected_values = np.broadcast_to((300 * (expected + 1) / 65535.0)[:, None, None], frame_channel.shape)
        np.testing.assert_allclose(frame_channel, expected_values, rtol=1e-6)


def test_the_channels_are_the_event_channels_then_the_frame_each_scaled_as_alone(prepared):
    fusion, events, grayscale = (prepared[m] for m in ("fusion", "events", "grayscale"))
    assert fusion.info["event_clip"] == events.info["event_clip"]  # the same training windows here
    for name, split in fusion.splits.items():
        fused = split.inputs(slice(None))
        for alone, channels in ((events, slice(0, 2)), (grayscale, slice(2, 3))):
            other = alone.split(name)
            at = {w: i for i, w in enumerate(other.window)}
            np.testing.assert_array_equal(fused[:, channels], other.inputs([at[w] for w in split.window]))


def fusion_node(*overrides: str):
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        return compose("train", overrides=["modality=fusion", *overrides]).modality


def test_one_window_ms_sets_both_parts_and_the_event_part_is_swapped_by_a_group_override():
    node = fusion_node("modality.window_ms=25")
    fusion = component(node)
    assert isinstance(fusion, Fusion) and isinstance(fusion.events, EventCounts) and type(fusion.frames) is Grayscale
    assert fusion.events.window_ms == fusion.frames.window_ms == 25 and fusion.channels == 3
    assert fusion.cache_kind == "fusion-events"
    swapped = fusion_node("modality@modality.events=diff")
    assert swapped.events._target_ == "evsteer.data.representations.GrayscaleDiff"
    with pytest.raises(PreparationError, match="modality.events=diff reads the APS frames"):
        component(swapped)
    with pytest.raises(PreparationError, match="modality.events.window_ms=10 differs from modality.window_ms=50"):
        component(fusion_node("modality.events.window_ms=10"))
    with pytest.raises(PreparationError, match="modality.frames must be the grayscale representation"):
        Fusion("fusion", 50, events=EventCounts("events", 50), frames=GrayscaleDiff("diff", 50))


def test_late_fusion_stems_see_their_own_channels():
    torch.manual_seed(0)
    net = LateFusionResNet("resnet18", 256, (3, 32, 40), FUSION).eval()
    x = torch.rand(4, 3, 32, 40)
    assert net(x).shape == (4,)
    no_frame = x.clone()
    no_frame[:, 2] = 0
    with torch.no_grad():
        before, after = net.features(x), net.features(no_frame)
    assert before.shape == (4, 1024)
    torch.testing.assert_close(before[:, :512], after[:, :512])  # the event stem
    assert not torch.allclose(before[:, 512:], after[:, 512:])  # the frame stem


def test_late_fusion_takes_imagenet_weights_in_both_stems():
    state = torchvision.models.resnet18(weights=None).state_dict()
    net = LateFusionResNet("resnet18", 256, (3, 32, 40), FUSION, imagenet_state=state)
    torch.testing.assert_close(net.event_stem.conv1.weight, adapt_first_conv(state["conv1.weight"], 2))
    torch.testing.assert_close(net.frame_stem.conv1.weight, adapt_first_conv(state["conv1.weight"], 1))
    torch.testing.assert_close(net.frame_stem.layer4[1].bn2.weight, state["layer4.1.bn2.weight"])


@pytest.mark.parametrize(
    "modality, channels",
    [("evsteer.data.representations.EventCounts", 2), ("evsteer.data.representations.Grayscale", 1), (FUSION, 1)],
)
def test_late_fusion_refuses_an_input_that_is_not_fused(modality, channels):
    with pytest.raises(LateFusionInputError, match="needs modality=fusion") as info:
        LateFusionResNet("resnet18", 256, (channels, 32, 40), modality)
    assert "\n" not in str(info.value)


def test_the_fusion_study_has_the_four_columns_and_no_paper_numbers():
    spec = load_table_spec("fusion")
    assert spec.is_study and [c.key for c in spec.columns] == [
        "fusion_grayscale",
        "fusion_events",
        "fusion_early",
        "fusion_late",
    ]
    late = compose_job(["table=fusion", "+arm=fusion_late"])
    assert (late.model.name, late.modality.name, late.subset.name, late.init.name) == (
        "resnet18_late_fusion",
        "fusion",
        "all",
        "imagenet",
    )
    early = compose_job(["table=fusion", "+arm=fusion_early"])
    assert (early.model.name, early.modality.name, early.modality.window_ms) == ("resnet18", "fusion", 50)


def test_the_late_fusion_config_builds_a_network_whose_stems_both_learn_from_fused_samples(prepared):
    """The fast twin of the smoke run below: the config's network on prepared fused samples, one backward pass."""
    data = prepared["fusion"]
    cfg = compose_job(["modality=fusion", "model=resnet18_late_fusion", SMALL])
    net = build_module(cfg, data, None).net
    assert isinstance(net, LateFusionResNet) and net.event_channels == 2
    train_split = data.split("train")
    x = torch.from_numpy(train_split.inputs(slice(0, 8)))
    loss = torch.nn.functional.mse_loss(net(x), torch.from_numpy(train_split.labels_norm[:8]))
    loss.backward()
    assert torch.isfinite(loss)
    assert net.event_stem.conv1.weight.grad.abs().sum() > 0 and net.frame_stem.conv1.weight.grad.abs().sum() > 0


@pytest.mark.slow
def test_a_smoke_run_trains_late_fusion_on_the_fused_input(tmp_path, drives):
    manifest, cache = drives
    cfg = compose_job(
        [
            "preset=smoke",
            "dataset=manifest",
            f"dataset.manifest={manifest}",
            "subset=all",
            "modality=fusion",
            "model=resnet18_late_fusion",
            f"paths.root_dir={tmp_path}",
            f"paths.output_dir={tmp_path}/run",
            f"preparation.cache_dir={cache}",
            "preparation.split.train_s=4",
            "preparation.split.test_s=2",
            "preparation.split.val_fraction=0.34",
            SMALL,
        ]
    )
    metrics = train(cfg)
    assert np.isfinite(metrics["test/rmse_deg"]) and np.isfinite(metrics["train/rmse_deg"])
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    (run,) = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert run.info.status == "FINISHED"
    assert (run.data.tags["model"], run.data.tags["modality"]) == ("resnet18_late_fusion", "fusion")


def test_the_fusion_sweep_is_estimated_and_its_space_counted(tmp_path):
    """What ``evsteer-reproduce fusion`` does before its sweep (the smoke twin below runs it whole)."""
    args = ["table=fusion", "preset=smoke", f"paths.root_dir={tmp_path}"]
    guess = estimate(f"sqlite:///{tmp_path}/mlflow.db", args)
    assert guess.jobs == 4
    assert guess.to_train == {("resnet18", "smoke"): 3, ("resnet18_late_fusion", "smoke"): 1}
    assert guess.fallback_weights == {"resnet18": None}  # ImageNet init where the weights can be had
    late = LateFusionResNet("resnet18", 256, (2, 64, 86), FUSION)
    late_bytes = sum(t.numel() * t.element_size() for t in late.state_dict().values())
    needs = sweep_needs(guess, tmp_path / "multirun")
    assert needs[str(tmp_path / "multirun")] > late_bytes  # the largest model's checkpoints while it trains


@pytest.mark.slow
def test_reproduce_fusion_on_smoke_writes_the_study(tmp_path, drives):
    manifest, cache = drives
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "evsteer.cli.reproduce",
            "fusion",
            "preset=smoke",
            "dataset=manifest",
            f"dataset.manifest={manifest}",
            f"paths.root_dir={tmp_path}",
            f"preparation.cache_dir={cache}",
            "preparation.split.train_s=4",
            "preparation.split.test_s=2",
            "preparation.split.val_fraction=0.34",
            SMALL,
        ],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "fusion estimate: 4 runs in the grid, 4 to train" in out.stdout
    table = (tmp_path / "results" / "fusion.md").read_text()
    assert table.startswith("# Study fusion: APS + DVS fusion on the whole dataset")
    assert "missing" not in table and "Fusion (late) EVA (ours)" in table
    rows = list(csv.DictReader(open(tmp_path / "results" / "fusion.csv")))
    assert {r["column"] for r in rows} == {"fusion_grayscale", "fusion_events", "fusion_early", "fusion_late"}
    assert all(r["status"] == "ok" and r["n_seeds"] == "1" for r in rows)


def test_a_recording_whose_event_part_is_blank_is_refused_under_fusion(tmp_path):
    """Frames alone do not make a fused input: each part is checked for an input that is not all zero."""
    silent = write_drive(tmp_path / "silent.hdf5", seconds=7.0, rate_hz=0)
    manifest = write_manifest(tmp_path / "manifest.csv", [ManifestEntry(silent, "day")])
    with pytest.raises(RecordingError, match="the events input of all .* windows is zero .no polarity events"):
        prepare_config(compose_cfg(manifest, tmp_path / "cache", "modality=fusion", SMALL))
