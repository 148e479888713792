"""A user's mistake gets one line that names the key or file, and exit status 2; the traceback only with
HYDRA_FULL_ERROR=1. The config checks run in-process (cheap); a few real console scripts show the whole path."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from prepare_helpers import compose_cfg, prepare_config, write_dataset

from evsteer.cli.reproduce import main as reproduce_main
from evsteer.common import LOCK_TIMEOUT, LockTimeoutError, LockUnsupportedError, lock_timeout
from evsteer.data.manifest import ManifestError, read_manifest
from evsteer.errors import UserError, one_line, user_errors_in_one_line
from evsteer.schema import RangeError, check_ranges
from evsteer.tables.spec import compose_job as compose_train
from evsteer.training.train import init_weights

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = Path(sys.executable).parent


def single_line(text: str) -> str:
    (line,) = [line for line in text.splitlines() if line.strip()]
    return line


# --- the schema: types while Hydra composes, ranges in one step after ---------------------------------------------


@pytest.mark.parametrize(
    "override, says",
    [
        ("modality.window_ms=0", "modality.window_ms=0 is invalid: it must be > 0"),
        ("modality.window_ms=-5", "modality.window_ms=-5 is invalid: it must be > 0"),
        ("preparation.output_size=[300,400]", "preparation.output_size=[300, 400] is invalid: item 0 must be <= 260"),
        ("preparation.output_size=[64,400]", "preparation.output_size=[64, 400] is invalid: item 1 must be <= 346"),
        ("preparation.output_size=[64]", "preparation.output_size=[64] is invalid: it must have 2 items"),
        ("preparation.event_percentile=150", "preparation.event_percentile=150 is invalid: it must be <= 100"),
        ("modality.percentile=150", "modality.percentile=150 is invalid: it must be <= 100"),
        ("preparation.event_percentile=0", "preparation.event_percentile=0 is invalid: it must be > 0"),
        ("trainer.max_epochs=-1", "trainer.max_epochs=-1 is invalid: it must be >= 1"),
        ("preparation.split.val_fraction=1", "preparation.split.val_fraction=1 is invalid: it must be < 1"),
        ("preparation.augment.mirror=2", "preparation.augment.mirror=2 is invalid: it must be <= 1"),
        ("preparation.crop.height=300", "preparation.crop.height=300 is invalid: it must be <= 260"),
        ("preparation.compression=zip", "preparation.compression=zip is invalid: it must be one of blosc_lz4, lzf"),
        ("model.sequence_length=0", "model.sequence_length=0 is invalid: it must be >= 1"),
    ],
)
def test_a_value_out_of_its_range_is_named_in_one_line(override, says):
    with pytest.raises(RangeError) as err:
        check_ranges(compose_train([override]))
    assert isinstance(err.value, UserError)
    assert single_line(one_line(err.value)).startswith(says)


@pytest.mark.parametrize(
    "override, key",
    [
        ("modality.window_ms=abc", "modality.window_ms=abc"),
        ("trainer.max_epochs=1.5", "trainer.max_epochs=1.5"),
        ("init.pretrained=maybe", "init.pretrained=maybe"),
        ("preparation.output_size=[a,b]", "preparation.output_size=[a,b]"),
    ],
)
def test_a_value_of_the_wrong_type_fails_while_hydra_composes(override, key):
    with pytest.raises(ConfigCompositionException) as err:
        compose_train([override])
    line = single_line(one_line(err.value))
    assert line.startswith(f"Error merging override {key} (Value ")


def test_an_unknown_option_lists_the_options_in_one_line():
    with pytest.raises(ConfigCompositionException) as err:
        compose_train(["preset=huge"])
    assert one_line(err.value) == "preset=huge: no such option; choose one of cpu, paper, smoke"


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        ["preset=smoke"],
        ["preset=paper", "preparation=paper"],
        ["preparation=released", "modality=diff"],
        ["model=cnn_lstm", "modality=grayscale", "preset=smoke"],
        ["+arm=resnet18"],
        ["table=table3"],
    ],
)
def test_the_shipped_configs_are_within_their_ranges(overrides):
    check_ranges(compose_train(overrides))


def test_values_keep_the_type_the_yaml_gives_them():
    """Whole numbers stay int (``Number`` is int or float): config hashes and logged params are as before."""
    cfg = compose_train(["preset=smoke"])
    for key in ("modality.window_ms", "preparation.split.train_s", "preparation.trim_sigma", "trainer.max_epochs"):
        assert type(OmegaConf.select(cfg, key)) is int, key
    assert type(cfg.preparation.event_percentile) is float
    assert type(compose_train(["modality.window_ms=12.5"]).modality.window_ms) is float


# --- the manifest --------------------------------------------------------------------------------------------------


def manifest(folder: Path, text: str, **open_kw) -> Path:
    path = folder / "manifest.csv"
    with open(path, "w", newline="", **open_kw) as f:
        f.write(text)
    return path


def test_a_spreadsheet_manifest_reads_as_the_plain_one(tmp_path):
    plain = read_manifest(manifest(tmp_path, "file,subset,seed\nrec0.hdf5,day,1\nrec1.hdf5,night,\n"))
    spreadsheet = manifest(tmp_path, "file, subset, seed\r\nrec0.hdf5, day, 1\r\nrec1.hdf5, night,\r\n")
    spreadsheet.write_bytes(b"\xef\xbb\xbf" + spreadsheet.read_bytes())  # the UTF-8 BOM Excel writes
    assert read_manifest(spreadsheet) == plain
    assert [(e.file.name, e.subset, e.seed) for e in plain] == [("rec0.hdf5", "day", 1), ("rec1.hdf5", "night", None)]


def test_a_file_listed_twice_is_refused_naming_the_lines(tmp_path):
    path = manifest(tmp_path, "file,subset\nrec0.hdf5,day\nrec1.hdf5,day\n./rec0.hdf5,night\n")
    with pytest.raises(ManifestError) as err:
        read_manifest(path)
    assert one_line(err.value) == f"{path}: rec0.hdf5 is listed 2 times (lines 2, 4); keep one row"


@pytest.mark.parametrize(
    "text, says",
    [
        ("fiel,subset\nrec0.hdf5,day\n", ": missing column(s) ['file'] (expected file, subset, seed"),
        ("file,subset\nrec0.hdf5,dya\n", ":2: subset 'dya' is not one of day, day_sun, evening, night"),
        ("file,subset\n,day\n", ":2: the file column is empty"),
        ("file,subset\n", ": the manifest lists no recordings"),
    ],
)
def test_a_broken_manifest_is_named_with_its_line(tmp_path, text, says):
    path = manifest(tmp_path, text)
    with pytest.raises(ManifestError) as err:
        read_manifest(path)
    assert single_line(one_line(err.value)).startswith(f"{path}{says}")


# --- data mistakes reached through preparation: each a UserError naming the file -----------------------------------


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A manifest of two 1 s recordings."""
    return write_dataset(tmp_path_factory.mktemp("data"), seconds=1.0)


def data_mistake(tmp_path: Path, manifest_path: Path, *overrides: str) -> str:
    with pytest.raises(UserError) as err:
        prepare_config(compose_cfg(manifest_path, tmp_path / "cache", *overrides))
    return single_line(one_line(err.value))


def test_a_missing_root_or_an_empty_folder_says_where_the_manifest_goes(tmp_path):
    line = data_mistake(tmp_path, tmp_path / "nowhere" / "manifest.csv")
    assert line.startswith(f"{tmp_path}/nowhere/manifest.csv: no manifest file (no folder {tmp_path}/nowhere)")
    assert "write manifest.csv there" in line
    (tmp_path / "empty").mkdir()
    assert data_mistake(tmp_path, tmp_path / "empty" / "manifest.csv").startswith(
        f"{tmp_path}/empty/manifest.csv: no manifest file; point dataset.root"
    )


def test_a_manifest_naming_a_missing_recording(tmp_path, dataset):
    path = manifest(tmp_path, f"file,subset\n{dataset.parent}/rec0.hdf5,day\ngone.hdf5,day\n")
    assert "do not exist" in data_mistake(tmp_path, path) and "gone.hdf5" in data_mistake(tmp_path, path)


def test_a_bad_subset_in_the_manifest(tmp_path, dataset):
    path = manifest(tmp_path, f"file,subset\n{dataset.parent}/rec0.hdf5,sunny\n")
    assert data_mistake(tmp_path, path) == f"{path}:2: subset 'sunny' is not one of day, day_sun, evening, night"


def test_a_truncated_recording(tmp_path, dataset):
    recording = tmp_path / "rec0.hdf5"
    recording.write_bytes((dataset.parent / "rec0.hdf5").read_bytes()[:5000])
    path = manifest(tmp_path, "file,subset\nrec0.hdf5,day\n")
    assert data_mistake(tmp_path, path, "subset=day").startswith(f"{recording}: not an HDF5 file, or truncated")


def test_a_renamed_signal(tmp_path, dataset):
    line = data_mistake(tmp_path, dataset, "subset=day", "preparation.signals.steering=steering_angle")
    assert line.startswith(f"{dataset.parent}/rec0.hdf5: no steering signal 'steering_angle' (signals present:")


def test_imagenet_weights_that_cannot_be_had_are_a_user_mistake(tmp_path):
    with pytest.raises(UserError) as err:
        init_weights(compose_train(["model=resnet18", "init=imagenet", f"init.weights_path={tmp_path}/absent.pth"]))
    assert single_line(one_line(err.value)).endswith("or train with init=random")


# --- the reporting: one line and exit 2 in-process, and through the real console scripts ---------------------------


def test_a_mistake_in_a_job_ends_it_in_one_line_with_exit_2(capsys, monkeypatch):
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    with pytest.raises(SystemExit) as exit_, user_errors_in_one_line():
        check_ranges(compose_train(["trainer.max_epochs=0"]))
    assert exit_.value.code == 2
    assert capsys.readouterr().err == "trainer.max_epochs=0 is invalid: it must be >= 1\n"
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(RangeError), user_errors_in_one_line():
        check_ranges(compose_train(["trainer.max_epochs=0"]))


@pytest.mark.parametrize("error", [LockTimeoutError, LockUnsupportedError])
def test_a_lock_that_cannot_be_had_ends_a_job_in_one_line(capsys, monkeypatch, tmp_path, error):
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    lock = tmp_path / ".locks" / "rec0.hdf5.lock"
    with pytest.raises(SystemExit) as exit_, user_errors_in_one_line():
        raise error(f"{lock}: the way out")
    assert exit_.value.code == 2
    assert capsys.readouterr().err == f"{lock}: the way out\n"


def test_a_lock_timeout_that_is_no_number_ends_a_job_in_one_line(capsys, monkeypatch):
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    monkeypatch.setenv(LOCK_TIMEOUT, "10min")
    with pytest.raises(SystemExit) as exit_, user_errors_in_one_line():
        lock_timeout()
    assert exit_.value.code == 2
    assert (
        capsys.readouterr().err
        == f"{LOCK_TIMEOUT}='10min': not a number of seconds (unset it to wait as long as it takes)\n"
    )


def run_script(tmp_path: Path, script: str, *overrides: str, full_error: bool = False) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("HYDRA_FULL_ERROR", None)
    if full_error:
        env["HYDRA_FULL_ERROR"] = "1"
    command = [str(SCRIPTS / script), f"paths.root_dir={tmp_path}", *overrides]
    return subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    "script, overrides, says",
    [
        ("evsteer-train", ["preset=huge"], "preset=huge: no such option; choose one of cpu, paper, smoke"),
        ("evsteer-prepare", ["modality.window_ms=abc"], "Error merging override modality.window_ms=abc (Value 'abc'"),
        ("evsteer-train", ["preset=smoke", "trainer.max_epochs=-1"], "trainer.max_epochs=-1 is invalid"),
        ("evsteer-probe", ["preparation.event_percentile=150"], "preparation.event_percentile=150 is invalid"),
        ("evsteer-prepare", ["dataset=ddd17", "dataset.root={tmp}/none"], "{tmp}/none/manifest.csv: no manifest"),
        ("evsteer-synth", ["dataset=ddd17"], "evsteer-synth makes synthetic datasets; dataset=ddd17 is not one"),
    ],
)
def test_a_console_script_prints_one_line_and_exits_2(tmp_path, script, overrides, says):
    done = run_script(tmp_path, script, *(o.format(tmp=tmp_path) for o in overrides))
    assert done.returncode == 2, done.stderr
    assert single_line(done.stderr).startswith(says.format(tmp=tmp_path))
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "data").exists()  # no work started


def test_hydra_full_error_shows_the_traceback(tmp_path):
    done = run_script(tmp_path, "evsteer-prepare", "modality.window_ms=0", full_error=True)
    assert done.returncode == 1
    assert "Traceback (most recent call last)" in done.stderr
    assert done.stderr.rstrip().endswith("RangeError: modality.window_ms=0 is invalid: it must be > 0")


def test_anything_else_keeps_hydras_report(tmp_path):
    """A failure that is no user mistake (here an argument the representation does not take) is reported by Hydra
    as before, and exits 1."""
    done = run_script(tmp_path, "evsteer-prepare", "+modality.bogus=1")
    assert done.returncode == 1
    assert done.stderr.startswith("Error executing job with overrides")
    assert "unexpected keyword argument 'bogus'" in done.stderr
    assert "Set the environment variable HYDRA_FULL_ERROR=1 for a complete stack trace." in done.stderr


def test_evsteer_reproduce_names_an_unknown_option_in_one_line(capsys):
    assert reproduce_main(["table1", "preset=huge"]) == 2
    assert (
        capsys.readouterr().err == "evsteer-reproduce: preset=huge: no such option; choose one of cpu, paper, smoke\n"
    )
