"""The ``hands track`` command: a video or image folder -> two fitted hands per frame (chapter 5).

``hands track VIDEO|FOLDER [--checkpoint CKPT | --run RUN_ID] [--out DIR]``. The network checkpoint is, in order:
``--checkpoint`` (a file written by ``Predictor.save``), the ``network/network.pt`` artifact of MLflow run
``--run``, else the newest such artifact of a finished ``Ours (full fit)`` row of Table 5.2 in the project's
store (:data:`DEFAULT_ROW`). What is written: :mod:`hands.papers.rgb2hands.track`. Bad input (a missing or
unreadable video, no checkpoint, a corrupt checkpoint) is one line and exit code 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hands.errors import HandsError

__all__ = ["DEFAULT_ROW", "add_parser", "find_checkpoint", "run"]

DEFAULT_ROW = "Ours (full fit)"
ARTIFACT = "network/network.pt"
EXPERIMENT = "hands/rgb2hands"


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("track", help="track two hands in a video or image folder (chapter 5 network + fitter)")
    p.add_argument("source", type=Path, metavar="VIDEO|FOLDER", help="a video file or a folder of images")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--checkpoint", type=Path, metavar="CKPT", help="a network checkpoint file")
    which.add_argument("--run", metavar="RUN_ID", help="an MLflow run that logged network/network.pt")
    p.add_argument("--out", type=Path, metavar="DIR", help="output folder (default: tracks/<source name>)")
    p.add_argument("--max-frames", type=int, metavar="N", help="only the first N frames")
    p.add_argument("--fx", type=float, help="focal length in pixels of the square crop (default: training camera)")
    p.add_argument(
        "--root", metavar="DIR", help="project folder (default: $HANDS_ROOT or the nearest with experiments/)"
    )
    p.add_argument("--tracking-uri", metavar="URI", help="MLflow store (default: the project's)")
    return p


def find_checkpoint(uri: str, run_id: str | None, work: Path) -> Path:
    """Download ``network/network.pt`` of ``run_id`` (or of the newest finished default row) into ``work``."""
    from hands.harness.runner import _store_exists
    from hands.harness.tracking import Tracker

    if not _store_exists(uri):
        raise HandsError(f"no MLflow store yet at {uri}: run `hands reproduce 5.2` first, or give --checkpoint CKPT")
    tracker = Tracker(uri)
    client = tracker.client
    if run_id is None:
        exp = client.get_experiment_by_name(EXPERIMENT)
        runs = []
        if exp is not None:
            runs = client.search_runs(
                [exp.experiment_id],
                filter_string=f"tags.`hands.row` = '{DEFAULT_ROW}' and attributes.status = 'FINISHED'",
                order_by=["attributes.start_time DESC"],
                max_results=200,
            )
        for r in runs:
            if any(a.path == ARTIFACT for a in client.list_artifacts(r.info.run_id, "network")):
                run_id = r.info.run_id
                break
        if run_id is None:
            raise HandsError(
                f"no finished '{DEFAULT_ROW}' run with a {ARTIFACT} in {uri}: run `hands reproduce 5.2`, "
                "or give --checkpoint CKPT / --run RUN_ID"
            )
    else:
        try:
            client.get_run(run_id)
        except Exception:
            raise HandsError(f"no MLflow run {run_id} in {uri}") from None
        if not any(a.path == ARTIFACT for a in client.list_artifacts(run_id, "network")):
            raise HandsError(f"MLflow run {run_id} has no {ARTIFACT} (only the row that trained the network logs it)")
    work.mkdir(parents=True, exist_ok=True)
    return Path(client.download_artifacts(run_id, ARTIFACT, str(work)))


def run(args: argparse.Namespace) -> int:
    import tempfile

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from hands.harness.project import find_project
    from hands.papers.rgb2hands import track

    if args.max_frames is not None and args.max_frames < 1:
        raise HandsError(f"--max-frames must be >= 1, got {args.max_frames}")
    frames, fps = track.read_frames(args.source, args.max_frames)  # bad input fails before anything heavy
    project = find_project(args.root)
    console = Console(stderr=True)
    with tempfile.TemporaryDirectory(prefix="hands-track-") as tmp:
        ckpt = args.checkpoint
        if ckpt is None:
            ckpt = find_checkpoint(project.tracking_uri(args.tracking_uri), args.run, Path(tmp))
        elif not ckpt.is_file():
            raise HandsError(f"{ckpt}: no such checkpoint file")
        import torch

        from hands.data.motion import default_camera
        from hands.models.two_hands import TwoHandModel
        from hands.papers.rgb2hands.fitter import FitterConfig
        from hands.papers.rgb2hands.module import load_predictor

        predictor = load_predictor(ckpt)
        px = int(predictor.image_px or 64)
        small, crop = track.square_crop(frames, px)
        cam = default_camera().resized(px, px)
        K = cam.K.copy()
        if args.fx is not None:
            K[0, 0] = K[1, 1] = args.fx / crop.scale
        model = TwoHandModel("builtin", dtype=torch.float32)
        out = args.out or Path("tracks") / args.source.stem
        with Progress(
            TextColumn("{task.description:<8}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
            console=console,
        ) as bar:  # fmt: skip
            tasks: dict[str, Any] = {}

            def progress(stage: str, done: int, total: int) -> None:
                if stage not in tasks:
                    tasks[stage] = bar.add_task(stage, total=total)
                bar.update(tasks[stage], completed=done)

            _, fit = track.track_frames(small, predictor, FitterConfig(), model, K, progress=progress)
            written = track.write_outputs(out, frames, crop, K, fit, model, fps, progress=progress)
    for what, path in written.items():
        print(f"{what}: {path}")
    return 0
