"""Bounded disk: finished runs keep one weights-only best checkpoint, generation and sweeps refuse to start without
the space they need, and evsteer-clean removes what can be regenerated."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import pytorch_lightning as pl
import torch
from hydra.utils import instantiate

import evsteer.cli.reproduce as reproduce
from evsteer.common import NO_SPACE_CHECK, DiskSpaceError
from evsteer.data.synthetic import compose_config
from evsteer.tables.spec import compose_job as compose_train
from evsteer.training.train import train

FREE = 2_000_000  # bytes a patched disk_usage reports free


def tiny_dataset(root: Path, seconds: float = 0.5):
    size = f"+dataset.sizes.tiny={{seed: 4, seconds: {seconds}, recordings_per_subset: 1, conditions: [day,night]}}"
    overrides = [f"dataset.root={root}", "dataset.size=tiny", "dataset.n_jobs=1", size]
    return instantiate(compose_config("synth", overrides).dataset)


@pytest.fixture
def little_space(monkeypatch):
    """A disk with FREE bytes free, whatever the real one has; the override unset."""
    real = shutil.disk_usage
    monkeypatch.setattr(shutil, "disk_usage", lambda path: real(path)._replace(free=FREE))
    monkeypatch.setenv(NO_SPACE_CHECK, "0")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """Synthetic smoke recordings and their prepared samples, shared by the runs of this module."""
    return tmp_path_factory.mktemp("data")


class FailInSecondEpoch(pl.Callback):
    """A fault after the first epoch's checkpoints: the run is to be resumed, not slimmed."""

    def on_train_epoch_start(self, trainer, pl_module):
        if trainer.current_epoch == 1:
            raise RuntimeError("fault in the second epoch")


def smoke_run(root: Path, data_dir: Path, *extra: str) -> dict[str, float]:
    overrides = ["preset=smoke", "model=pilotnet", "modality=grayscale", f"paths.root_dir={root}"]
    return train(compose_train([*overrides, f"paths.data_dir={data_dir}", f"paths.output_dir={root}/run", *extra]))


def checkpoints(root: Path) -> dict[str, dict]:
    return {p.name: torch.load(p, weights_only=False) for p in sorted((root / "run" / "checkpoints").glob("*.ckpt"))}


def test_a_finished_run_keeps_one_weights_only_best_checkpoint(tmp_path, data_dir):
    metrics = smoke_run(tmp_path, data_dir)
    (name, best), *others = checkpoints(tmp_path).items()
    assert name.startswith("best-epoch") and not others  # last.ckpt removed
    assert "state_dict" in best and not {"optimizer_states", "lr_schedulers", "callbacks"} & set(best)
    assert metrics["test/rmse_deg"] > 0 and metrics["train/rmse_deg"] > 0  # both loaded the slim best checkpoint


def test_keep_last_keeps_the_last_checkpoint_with_its_optimiser_state(tmp_path, data_dir):
    smoke_run(tmp_path, data_dir, "callbacks.slim_checkpoints.keep_last=true")
    found = checkpoints(tmp_path)
    assert sorted(found)[1] == "last.ckpt" and "optimizer_states" in found["last.ckpt"]
    assert "optimizer_states" not in found[sorted(found)[0]]


def test_a_run_that_fails_in_training_keeps_what_it_resumes_from(tmp_path, data_dir):
    with pytest.raises(RuntimeError, match="fault in the second epoch"):
        smoke_run(tmp_path, data_dir, "trainer.max_epochs=2", f"+callbacks.fault._target_={__name__}.FailInSecondEpoch")
    found = checkpoints(tmp_path)
    assert "last.ckpt" in found and all("optimizer_states" in c for c in found.values())


def test_generation_refuses_to_start_without_the_space_then_the_override_lets_it(tmp_path, little_space, monkeypatch):
    root = tmp_path / "data"
    dataset = tiny_dataset(root)
    needed = dataset.estimated_bytes(dataset.plan())
    with pytest.raises(DiskSpaceError) as refused:
        dataset.generate()
    line = str(refused.value)
    assert f"needs about {needed / 1e6:.0f} MB in {root}, which has 2 MB free" in line
    assert "EVSTEER_NO_SPACE_CHECK=1" in line and "\n" not in line
    assert not root.exists()  # nothing started
    monkeypatch.setenv(NO_SPACE_CHECK, "1")
    assert dataset.generate().is_file()


def test_the_recording_estimate_is_an_upper_one(tmp_path):
    dataset = tiny_dataset(tmp_path / "data", seconds=1.0)
    estimate = dataset.estimated_bytes(dataset.plan())
    made = sum(p.stat().st_size for p in (tmp_path / "data").glob("rec*.hdf5")) if dataset.generate() else 0
    assert 0.3 * estimate < made <= estimate


def test_evsteer_synth_says_so_in_one_line(tmp_path):
    """A recording longer than any disk holds (8.7 PB): refused whatever the machine's free space."""
    huge = "+dataset.sizes.huge={seed: 1, seconds: 1.0e9, recordings_per_subset: 1, conditions: [day]}"
    args = [f"paths.root_dir={tmp_path}", f"dataset.root={tmp_path}/data", "dataset.size=huge", huge]
    out = subprocess.run(
        [sys.executable, "-m", "evsteer.data.synthetic.cli", *args], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr
    (line,) = out.stderr.splitlines()
    assert line.startswith("generating 1 recording(s) of synthetic/huge needs about 8700000.0 GB in ")
    assert line.endswith(
        "free: free some space (evsteer-clean --dry-run lists what can be regenerated), write "
        "elsewhere, or use EVSTEER_NO_SPACE_CHECK=1 to start anyway"
    )
    assert not (tmp_path / "data").exists()


def test_a_sweep_refuses_to_start_without_the_space(tmp_path, little_space, monkeypatch, capsys):
    started = []
    monkeypatch.setattr(reproduce, "run_child", lambda command, env: started.append(env) or 1)
    argv = ["table1", "preset=smoke", f"paths.root_dir={tmp_path}"]
    assert reproduce.main(argv) == 2 and not started
    (line,) = [x for x in capsys.readouterr().err.splitlines() if "needs about" in x]
    assert line.startswith("evsteer-reproduce: the sweep of table1 needs about ")
    assert f"in {tmp_path}/multirun and {tmp_path}/data/synthetic/smoke and " in line
    assert line.endswith("or use --no-space-check to start anyway")
    reproduce.main([*argv, "--no-space-check"])
    assert len(started) == 1 and started[0][NO_SPACE_CHECK] == "1"  # the child's generation is not refused either


def write(path: Path, size: int = 1000, age_s: float = 3600.0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x" * size)
    stamp = time.time() - age_s
    os.utime(path, (stamp, stamp))
    return path


def dead_pid() -> int:
    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


@pytest.fixture
def workspace(tmp_path) -> Path:
    """A workspace with one of each thing evsteer-clean tells apart."""
    ws = tmp_path / "ws"
    finished = ws / "outputs/train/2026-01-01/10-00-00"
    write(finished / ".hydra/config.yaml"), write(finished / "test_predictions.csv")
    write(finished / "checkpoints/best-epoch003.ckpt", 50_000)
    resumable = ws / "outputs/train/2026-01-01/11-00-00"
    write(resumable / ".hydra/config.yaml"), write(resumable / "checkpoints/last.ckpt", 70_000)
    running = ws / "outputs/train/2026-01-01/12-00-00"
    write(running / ".hydra/config.yaml", age_s=5), write(running / "train.log", age_s=5)
    kept_last = ws / "outputs/train/2026-01-01/13-00-00"  # finished, last.ckpt kept with keep_last=true
    write(kept_last / ".hydra/config.yaml"), write(kept_last / "test_predictions.csv")
    write(kept_last / "checkpoints/last.ckpt", 70_000)
    sweep = ws / "multirun/table1/table1-20260101T000000"
    write(sweep / "multirun.yaml")
    for job in ("0", "1"):
        write(sweep / job / ".hydra/config.yaml"), write(sweep / job / "test_predictions.csv")
    cache = ws / "data/cache/samples"
    write(cache / "rec1490000000-0a94e2f8cefafe68.h5", 30_000)
    write(cache / "rec1490000000-5.h5", 30_000, age_s=5)  # just prepared: a job may be about to read it
    write(cache / "rec1490000000-4.h5.corrupt-20260101T000000-1234", 25_000)  # cache.set_aside's name
    write(cache / f".rec1490000000-1.{dead_pid()}-0123abcd.tmp.h5", 20_000)
    write(cache / f"rec1490000000-3.h5.tmp{dead_pid()}", 20_000)  # the cache writer's name before common's
    write(cache / f".rec1490000000-2.{os.getpid()}-0123abcd.tmp.h5", 20_000, age_s=0)  # its writer lives: this one
    tiny_dataset(ws / "data/synthetic/tiny").generate()
    real = ws / "data/ddd17"
    write(real / "rec1487417411.hdf5", 10_000)
    (real / "manifest.csv").write_text("file,subset,seed,duration_s,config_hash\nrec1487417411.hdf5,day,,60,\n")
    write(ws / "results/table1.md"), write(ws / "mlflow.db", 4000), write(ws / "mlflow.db.lock", 0)
    write(ws / "mlflow.db.claims/0123abcd.lock", 0)  # a table cell's claim (evsteer.training.claims)
    write(ws / "mlartifacts/synthetic/1/a/artifacts/x.csv")
    return ws


def files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def run_clean(ws: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "evsteer.cli.clean", *args, f"paths.root_dir={ws}"],
        capture_output=True,
        text=True,
        timeout=120,
    )


def clean(ws: Path, *args: str) -> list[str]:
    out = run_clean(ws, *args)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.splitlines()


def kept_lines(lines: list[str]) -> list[str]:
    return [line for line in lines if line.split()[0] == "kept"]


def test_clean_dry_run_lists_what_and_how_many_bytes_and_removes_nothing(workspace):
    before = files(workspace)
    lines = clean(workspace, "--dry-run")
    assert files(workspace) == before
    listed = {line.split()[-1] for line in lines if line.split()[0] != "kept" and "in all" not in line}
    cache = workspace / "data/cache/samples"
    assert {
        str(workspace / "outputs/train/2026-01-01/10-00-00"),
        str(workspace / "multirun/table1/table1-20260101T000000"),  # the sweep as a whole
        str(cache / "rec1490000000-0a94e2f8cefafe68.h5"),
    } <= listed
    damaged = [line for line in lines if line.endswith("rec1490000000-4.h5.corrupt-20260101T000000-1234")]
    assert len(damaged) == 1 and "damaged cache set aside" in damaged[0]
    assert "the best weights go with the run folder unless the run logged its model" in lines[-2]
    assert lines[-1] == "evsteer-clean: would remove 6 item(s), 0 MB (dry run)"
    kept = kept_lines(lines)
    assert len(kept) == 4
    assert f"{cache}/rec1490000000-5.h5 (changed in the last 10 minutes; --force removes it)" in kept[0]
    assert "11-00-00 (holds last.ckpt" in kept[1] and "12-00-00 (changed in the last 10" in kept[2]
    assert "13-00-00 (holds last.ckpt: it can resume, or keep_last kept it; --force removes it)" in kept[3]


def test_clean_removes_what_can_be_regenerated_and_keeps_the_rest(workspace):
    clean(workspace)
    left = files(workspace)
    assert not any(p.startswith(("outputs/train/2026-01-01/10-00-00", "multirun")) for p in left)
    assert "outputs/train/2026-01-01/11-00-00/checkpoints/last.ckpt" in left  # can still resume
    assert "outputs/train/2026-01-01/12-00-00/train.log" in left  # may be running
    assert "outputs/train/2026-01-01/13-00-00/checkpoints/last.ckpt" in left  # kept on purpose (keep_last)
    assert sorted(p for p in left if p.startswith("data/cache")) == [
        f"data/cache/samples/.rec1490000000-2.{os.getpid()}-0123abcd.tmp.h5",  # a live writer's
        "data/cache/samples/rec1490000000-5.h5",  # recent: a job may be using it
    ]  # the damaged cache set aside went
    assert {"results/table1.md", "mlflow.db", "mlflow.db.lock", "data/ddd17/rec1487417411.hdf5"} <= left
    assert len([p for p in left if p.startswith("data/synthetic/tiny/rec")]) == 2  # datasets only with --data


def test_clean_data_and_mlflow_only_when_asked_and_never_real_recordings(workspace):
    lines = clean(workspace, "--data", "--mlflow", "--force")
    left = files(workspace)
    assert not (workspace / "data/synthetic/tiny").exists() and not (workspace / "outputs/train/2026-01-01").exists()
    assert {"data/ddd17/rec1487417411.hdf5", "data/ddd17/manifest.csv", "results/table1.md"} <= left
    assert [p for p in left if p.startswith("data/cache")] == [
        f"data/cache/samples/.rec1490000000-2.{os.getpid()}-0123abcd.tmp.h5"  # --force: even the recent cache
    ]
    assert not {"mlflow.db", "mlflow.db.lock"} & left and not (workspace / "mlartifacts").exists()
    assert not (workspace / "mlflow.db.claims").exists()
    assert kept_lines(lines) == [] and lines[-1].startswith("evsteer-clean: removed ")


def test_clean_mlflow_removes_the_configured_store_and_never_a_server(workspace):
    store = workspace / "store"
    write(store / "runs.db", 4000), write(store / "runs.db.lock", 0), write(store / "art/synthetic/1/x.csv")
    clean(
        workspace,
        "--mlflow",
        f"logger.tracking_uri=sqlite:///{store}/runs.db",
        f"logger.artifact_location={store}/art/${{logger.experiment_name}}",
    )
    assert not store.exists() or files(store) == set()
    assert {"mlflow.db", "mlflow.db.lock", "mlartifacts/synthetic/1/a/artifacts/x.csv"} <= files(workspace)
    lines = clean(workspace, "--mlflow", "logger.tracking_uri=http://localhost:5000")
    assert [line for line in kept_lines(lines) if "MLflow" in line] == [
        f"{'kept':>9}  {'MLflow store':<12}  http://localhost:5000 (a server's store, not a SQLite file: "
        "evsteer-clean never touches it)"
    ]
    assert {"mlflow.db", "mlflow.db.lock", "mlartifacts/synthetic/1/a/artifacts/x.csv"} <= files(workspace)


CLAIM_HOLDER = """import sys, time
from pathlib import Path
from evsteer.training.claims import claim
with claim(Path(sys.argv[1]), "4567cdef", "table1 pilotnet/random seed 0"):
    print("held", flush=True)
    time.sleep(600)
"""


def test_clean_mlflow_keeps_the_claim_of_a_cell_that_a_sweep_is_training(workspace):
    claims = workspace / "mlflow.db.claims"
    holder = subprocess.Popen([sys.executable, "-c", CLAIM_HOLDER, str(claims)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        lines = clean(workspace, "--mlflow", "--force")
        assert not (claims / "0123abcd.lock").exists() and (claims / "4567cdef.lock").is_file()  # the free one went
        (kept,) = [line for line in kept_lines(lines) if "claim" in line]
        assert kept.split()[:3] == ["kept", "lock", "file"]
        assert kept.endswith(
            f"{claims / '4567cdef.lock'} (a table cell's claim, held by a sweep training that cell now)"
        )
        assert not (workspace / "mlflow.db").exists()
    finally:
        holder.kill()
        holder.wait(10)


def test_clean_mlflow_judges_the_artifact_folder_by_its_resolved_name(workspace):
    """A resolver around another folder that ends in the experiment's name: the folder it gives goes, not its
    parent (the config's text alone would read as one folder per experiment)."""
    store = workspace / "store"
    write(store / "art/synthetic/1/x.csv"), write(store / "other.txt")
    clean(
        workspace,
        "--mlflow",
        f"+paths.art={store}/art",
        f"logger.artifact_location='${{oc.select:paths.art,{store}/x/${{logger.experiment_name}}}}'",
    )
    assert not (store / "art").exists() and (store / "other.txt").is_file()


def test_clean_with_a_bad_override_says_so_in_one_line_and_removes_nothing(workspace):
    before = files(workspace)
    out = run_clean(workspace, "preset=huge")
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr == "evsteer-clean: preset=huge: no such option; choose one of cpu, paper, smoke\n"
    assert files(workspace) == before


def test_evsteer_clean_is_a_console_script():
    import tomllib

    project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
    assert project["scripts"]["evsteer-clean"] == "evsteer.cli.clean:main"
