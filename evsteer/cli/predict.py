"""evsteer-predict RUN_ID_OR_CHECKPOINT RECORDING: run a trained model over a recording with the run's own
preparation, and write a CSV, a video and a summary figure.

evsteer-predict 7e9cb8a54c7847da9c0f6bb844941d97 data/synthetic/default/day_sun/rec0.hdf5
evsteer-predict outputs/train/2026-12-23/14-04-31/checkpoints/best-epoch005.ckpt REC.hdf5 --split test
evsteer-predict RUN_ID REC.hdf5 --frame-step 2 --log-artifacts     # also logged under the run, predict/<stem>/
evsteer-predict RUN_ID REC.hdf5 --no-video --still 30               # the CSV, the summary and one frame at 30 s

The recording is prepared as the run prepared its own (the same cache file where the run made one), its inputs
scaled as fitted on the run's training windows and its predictions mapped back to degrees by the run's label
normalisation. The CSV has one row per window with an input and a label: time_s, t_us (host µs of the window's
end, as in the run's test_predictions.csv), truth_deg, prediction_deg, speed_kmh and split (train, val, test
under the run's protocol; none for a window of a test or validation sequence that the run's guard or evaluation
filter leaves out). The video (MP4, or a GIF without the video extra) shows every --frame-step-th window at real
time: the APS frame, the model's input, wheels at the true and the predicted angle and the trace beneath;
summary.png the whole trace, the error histogram and truth against prediction, with the RMSE and EVA.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from mlflow.tracking import MlflowClient

from evsteer.errors import UserError, one_line
from evsteer.metrics import steering_metrics
from evsteer.paths import PROJECT_ROOT
from evsteer.predict.infer import SPLIT_NAMES, replay
from evsteer.predict.outputs import write_csv, write_still, write_summary, write_video
from evsteer.predict.source import SourceError, checkpoint_file, is_run_id, run_checkpoint
from evsteer.tables.spec import compose_train
from evsteer.training.record import RunRecord, load_checkpoint
from evsteer.training.store import MissingStoreError, require_store

PROG = "evsteer-predict"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("source", metavar="RUN_ID_OR_CHECKPOINT", help="an MLflow run id, or a checkpoint file")
    parser.add_argument("recording", metavar="RECORDING", type=Path, help="a raw recording (DDD17 HDF5 layout)")
    parser.add_argument("--tracking-uri", help="MLflow store (default: the train config's logger.tracking_uri)")
    parser.add_argument("--out", type=Path, help="output folder (default: outputs/predict/<run>-<recording stem>/)")
    parser.add_argument("--split", choices=SPLIT_NAMES[:3], help="only the windows of this split of the run")
    parser.add_argument("--frame-step", type=int, default=1, help="video of every N-th window (default 1: all)")
    parser.add_argument("--no-video", action="store_true", help="the CSV and the summary only")
    parser.add_argument("--still", type=float, metavar="SECONDS", help="also the video frame at this time: still.png")
    parser.add_argument("--cache-dir", type=Path, help="where the recording's cache goes (default: the run's)")
    parser.add_argument(
        "--rotate180",
        action=argparse.BooleanOptionalAction,
        help="read the recording rotated by 180 degrees "
        "(default: as the run read it, unrotated for a recording the run did not prepare)",
    )
    parser.add_argument("--log-artifacts", action="store_true", help="log the outputs under the run, predict/<stem>/")
    args = parser.parse_args(argv)
    if args.frame_step < 1:
        parser.error(f"--frame-step must be >= 1, got {args.frame_step}")
    return args


def title(record: RunRecord, recording: Path) -> str:
    """What the summary figure says it shows."""
    cfg = record.config
    return (
        f"{recording.name}: run {record.name}\n{cfg['model']['name']} on {cfg['modality']['name']} "
        f"{cfg['modality']['window_ms']:g} ms, dataset {cfg['dataset']['name']} {cfg['subset']['name']}, "
        f"preset {cfg['preset']}, seed {cfg['seed']}"
    )


def predict(args: argparse.Namespace, tracking_uri: str, download_dir: Path) -> list[str]:
    """Everything the command does; the lines it prints."""
    run_given = is_run_id(args.source)
    checkpoint = run_checkpoint(tracking_uri, args.source, download_dir) if run_given else checkpoint_file(args.source)
    state_dict, record = load_checkpoint(checkpoint)
    cache_dir = args.cache_dir or Path(record.config["preparation"]["cache_dir"])
    result = replay(record, state_dict, args.recording, cache_dir, args.split, args.rotate180)
    if len(result.samples) == 0:
        which = f" of the {args.split} split" if args.split else ""
        raise SourceError(f"{args.recording}: no window{which} with an input and a label under run {record.name}")
    out = args.out or PROJECT_ROOT / "outputs" / "predict" / f"{record.name}-{args.recording.stem}"
    out.mkdir(parents=True, exist_ok=True)
    written = [write_csv(result, out / "predictions.csv")]
    lines = []
    if not args.no_video:
        video, frames, fps = write_video(result, out / "video", args.frame_step)
        written.append(video)
        lines.append(f"video: {frames} frames, drawn and encoded at {fps:.0f} frames/s")
    if args.still is not None:
        written.append(write_still(result, out / "still.png", args.still))
    written.append(write_summary(result, out / "summary.png", title(record, args.recording)))
    metrics = steering_metrics(result.samples.labels_deg, result.prediction_deg)
    lines.insert(0, f"{len(result.samples)} windows: RMSE {metrics['rmse_deg']:.2f} deg, EVA {metrics['eva']:.3f}")
    lines += [f"wrote {path}" for path in written]
    if args.log_artifacts:
        lines.append(log_outputs(record, args, tracking_uri if run_given else None, out))
    return lines


def log_outputs(record: RunRecord, args: argparse.Namespace, tracking_uri: str | None, out: Path) -> str:
    """Log the output folder under the run, ``predict/<recording stem>/``; the line that says where."""
    run_id = args.source if tracking_uri is not None else record.run_id
    uri = tracking_uri or args.tracking_uri or record.tracking_uri
    if not run_id or not uri:
        raise SourceError(f"{args.source}: the checkpoint names no MLflow run to log the outputs under")
    require_store(uri)
    artifact_path = f"predict/{args.recording.stem}"
    MlflowClient(tracking_uri=uri).log_artifacts(run_id, str(out), artifact_path=artifact_path)
    return f"logged {out} as artifacts {artifact_path}/ of run {run_id} in {uri}"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    tracking_uri = args.tracking_uri or (compose_train().logger.tracking_uri if is_run_id(args.source) else None)
    try:
        with tempfile.TemporaryDirectory(prefix="evsteer-predict-") as download_dir:
            print("\n".join(predict(args, tracking_uri, Path(download_dir))))
    except (UserError, MissingStoreError) as exc:
        print(f"{PROG}: {one_line(exc)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
