"""Chapter 5 end to end: ``--data`` in the user format, and ``hands track`` on a video the test writes.

One tiny reproduction of the Full row (a real network, a real fit, a real MLflow store) is shared by the tests.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hands.cli import main

REPO = Path(__file__).resolve().parents[2]
FULL_ROW = r"^(Ours \(full fit\)|Depth fit, offline \(Tzionas et al\. style\))$"


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """A project with the 5.2 spec, the user's data (written from synthetic test frames) and one tiny run."""
    from hands.papers.rgb2hands.synthetic import make_sets
    from hands.papers.rgb2hands.userdata import write_user_folder

    root = tmp_path_factory.mktemp("proj")
    (root / "experiments").mkdir()
    shutil.copy(REPO / "experiments" / "table-5.2.yaml", root / "experiments")
    data = {"image_px": 32, "n_train_sequences": 1, "train_frames": 6, "n_test_sequences": 1, "test_frames": 10}
    sets = make_sets(data, "builtin", root / "cache", 0)
    write_user_folder(sets["test_rgb2hands"], root / "user" / "test_rgb2hands")
    write_user_folder(sets["test_tzionas"], root / "user" / "test_tzionas")
    code = main(
        ["reproduce", "5.2", "--profile", "tiny", "--root", str(root), "--data", str(root / "user"), "--rows", FULL_ROW]
    )
    assert code == 0
    return root, sets


def test_user_data_runs_the_method_and_marks_what_it_cannot_run(project):
    root, _ = project
    folder = root / "tables" / "tiny"
    path = next(p for p in (folder / "table-5.2.json", folder / "table-5.2.partial.json") if p.exists())
    rows = {r["name"]: r for r in json.loads(path.read_text())["rows"]}
    ours = rows["Ours (full fit)"]
    assert ours["status"] == "ok"
    assert ours["cells"]["RGB2HANDS 2D"]["mean"] is not None and ours["cells"]["RGB2HANDS 3D"]["mean"] is not None
    # the depth fit needs a depth image, which the user's RGB frames do not have: n/a, not a failure
    depth = rows["Depth fit, offline (Tzionas et al. style)"]
    assert depth["status"] == "ok"
    assert all(c["mean"] is None for c in depth["cells"].values())


def _video(path: Path, frames: np.ndarray) -> Path:
    import cv2

    h, w = frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (w, h))
    for f in frames:
        writer.write(np.ascontiguousarray(f[..., ::-1]))
    writer.release()
    return path


def test_track_a_video_with_the_full_rows_logged_network(project, tmp_path):
    import cv2

    root, sets = project
    rgb = sets["test_rgb2hands"].rgb[:6]
    big = np.stack([cv2.resize(f, (48, 40), interpolation=cv2.INTER_LINEAR) for f in rgb])  # not square: cropped
    video = _video(tmp_path / "clip.mp4", big)
    out = tmp_path / "out"
    assert main(["track", str(video), "--root", str(root), "--out", str(out)]) == 0
    meta = json.loads((out / "params.json").read_text())
    assert len(meta["frames"]) == 6
    left = meta["frames"][0]["left"]
    assert len(left["betas"]) == 10 and len(left["pose"]) == 45 and np.array(left["keypoints3d"]).shape == (21, 3)
    params = np.load(out / "params.npz")
    assert params["keypoints2d"].shape == (6, 2, 21, 2) and np.isfinite(params["transl"]).all()
    assert len(list((out / "meshes").glob("*.ply"))) == 6
    import trimesh

    mesh = trimesh.load(out / "meshes" / "000000.ply", process=False)
    assert len(mesh.vertices) == 2 * 778
    cap = cv2.VideoCapture(str(out / "overlay.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 6 and int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == 48


def test_track_bad_input_is_one_line_exit_2(project, tmp_path, capsys):
    root, _ = project
    bad_video = tmp_path / "broken.mp4"
    bad_video.write_text("this is not a video")
    empty = tmp_path / "empty"
    empty.mkdir()
    bad_ckpt = tmp_path / "net.pt"
    bad_ckpt.write_bytes(b"garbage")
    frames_dir = tmp_path / "frames"
    frames_dir.mkdir()
    import cv2

    cv2.imwrite(str(frames_dir / "000000.png"), np.zeros((32, 32, 3), np.uint8))
    cases = [
        (["track", str(tmp_path / "missing.mp4")], "no such video or folder"),
        (["track", str(bad_video)], "not a readable video"),
        (["track", str(empty)], "no images"),
        (["track", str(frames_dir), "--checkpoint", str(tmp_path / "none.pt")], "no such checkpoint file"),
        (["track", str(frames_dir), "--checkpoint", str(bad_ckpt)], "not a readable rgb2hands network checkpoint"),
        (["track", str(frames_dir), "--root", str(tmp_path)], "no MLflow store yet"),
        (["track", str(frames_dir), "--root", str(root), "--run", "0123456789abcdef"], "no MLflow run"),
    ]
    for argv, message in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, (argv, err)
