"""InterHand2.6M's published layout: a reader for ``--data`` and a writer of tiny fixtures in the same layout.

Layout (Moon et al. 2020, release v1.0; ``<split>`` = ``train`` / ``val`` / ``test``)::

    FOLDER/annotations/<split>/InterHand2.6M_<split>_data.json          COCO-style images + annotations
    FOLDER/annotations/<split>/InterHand2.6M_<split>_camera.json        per capture, per camera calibration
    FOLDER/annotations/<split>/InterHand2.6M_<split>_joint_3d.json      per capture, per frame world joints
    FOLDER/annotations/<split>/InterHand2.6M_<split>_MANO_NeuralAnnot.json   per capture, frame, hand: MANO fit
    FOLDER/images/<split>/<file_name>    (file_name = Capture<c>/<seq_name>/cam<camera>/image<frame_idx>.jpg)

Fields read (names exactly as published):

* ``_data.json``: ``images[]`` ``{id, file_name, width, height, capture, subject, seq_name, camera, frame_idx}``;
  ``annotations[]`` ``{id, image_id, bbox [x, y, w, h] pixels, joint_valid (42 x [0/1]), hand_type ("right",
  "left", "interacting"), hand_type_valid}``.
* ``_camera.json``: ``{capture: {"campos": {camera: [3] mm}, "camrot": {camera: 3x3}, "focal": {camera: [fx, fy]},
  "princpt": {camera: [cx, cy]}}}``; world -> camera is ``p_cam = camrot (p_world - campos)`` (millimetres; the
  camera frame is OpenCV's, x right, y down, z forward).
* ``_joint_3d.json``: ``{capture: {frame_idx: {"world_coord": 42 x 3 mm, "joint_valid": 42 x [bool], "hand_type",
  "hand_type_valid"}}}``. The 42 joints are the right hand (0-20) then the left (21-41), each in InterHand's order
  (thumb tip .. thumb base, index, middle, ring, pinky, wrist last; :data:`hands.models.keypoints.INTERHAND_FROM_KP21`).
* ``_MANO_NeuralAnnot.json``: ``{capture: {frame_idx: {"right"|"left": {"pose": 48 axis-angle (root first),
  "shape": 10, "trans": 3 m} or null}}}`` in the WORLD frame, for smplx's MANO layer with its default
  ``flat_hand_mean=False`` (the 45 articulation values are offsets from MANO's ``hands_mean``).

Conversion to :class:`hands.papers.handflow.frames.HandFlowFrames` (hand axis (right, left), as InterHand's):

* ``rgb``: a square crop of side ``crop_scale x max(w, h)`` centred on the annotation's bbox, cut at integer pixels
  (zero padding outside the image) and resized to ``image_px`` with OpenCV (``INTER_AREA`` when shrinking);
  ``K = A K_image`` with ``A`` the crop-and-resize map (pixel centres at integer coordinates, as ``cv2.resize``).
* ``joints3d``: ``world_coord`` moved into the camera frame, metres, in the project's 21-keypoint order;
  ``joints2d`` their projection with ``K``; ``valid``: the annotation's ``joint_valid``, a hand's joints all
  invalid when its wrist is (as InterHand's own loader does).
* ``world_from_camera``: ``[camrot^T | campos / 1000]`` (the capture's world frame, metres).
* MANO parameters: ``pose`` = articulation + the hand model's ``hands_mean`` (this project's flat-mean
  convention), moved into the camera frame by :func:`hands.papers.handflow.synthetic.params_to_camera` with the
  hand model's rest wrist (exact for the model the parameters were fitted with; with the built-in model, which is
  not MANO, the posed hands only approximate the annotated joints). A hand without a fit (``null``/absent) gets
  zeros, and ``meta["params_valid"]`` ``(N, 2)`` says which hands have one.
* ``visible``, ``depth``, ``seg``: DOCUMENTED APPROXIMATION — the hand model posed with the camera-frame parameters
  is rendered into the crop and :func:`hands.papers.handflow.synthetic.joint_visibility` is applied to the
  annotated joints (``near`` from the posed model); ``visible &= valid``. Where a hand lacks a fit, nothing is
  rendered (``depth`` 0, ``seg`` 0) and ``visible = valid`` and inside the crop.
* ``frame``: one index per ``(capture, frame_idx)``; ``view``: the rank of the camera id among the frame's images;
  ``sequence``: one index per ``(capture, seq_name)``; crops sorted by capture, sequence, frame, camera.

:func:`write_interhand_fixture` writes a :class:`HandFlowFrames` in this layout (each crop becomes one image of
its own calibrated camera, since InterHand calibrates per capture and camera but crop intrinsics change per
frame), so that tests round-trip synthetic data through the reader. Bad input (missing file, invalid JSON, a
missing key or entry, an unreadable image) raises :class:`hands.errors.DataError` with one line naming the file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hands.papers.handflow.frames import HandFlowFrames

__all__ = ["CROP_SCALE", "annotation_path", "read_interhand", "write_interhand_fixture"]

CROP_SCALE = 1.25  # crop side / longer bbox side (InterHand's loader expands its boxes by 1.25 too)
_KINDS = ("data", "camera", "joint_3d", "MANO_NeuralAnnot")


def annotation_path(folder: str | Path, split: str, kind: str) -> Path:
    """``FOLDER/annotations/<split>/InterHand2.6M_<split>_<kind>.json`` (``kind`` one of data, camera, joint_3d,
    MANO_NeuralAnnot)."""
    if kind not in _KINDS:
        raise ValueError(f"annotation_path: kind must be one of {_KINDS}, got {kind!r}")
    return Path(folder) / "annotations" / split / f"InterHand2.6M_{split}_{kind}.json"


def _load_json(path: Path) -> Any:
    from hands.errors import DataError

    if not path.is_file():
        raise DataError(f"{path}: missing file")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: unreadable ({type(exc).__name__})") from None
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: not valid JSON ({exc})".replace("\n", " ")) from None


def _get(obj: Any, keys: tuple, path: Path, what: str) -> Any:
    """``obj[k0][k1]...`` or a one-line DataError naming ``path`` and ``what``."""
    from hands.errors import DataError

    for k in keys:
        if not isinstance(obj, dict) or k not in obj:
            raise DataError(f"{path}: no {what} (missing key {k!r})")
        obj = obj[k]
    return obj


def _array(value: Any, shape: tuple[int, ...], path: Path, what: str) -> np.ndarray:
    from hands.errors import DataError

    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{path}: {what} is not numeric") from None
    if a.size != math.prod(shape) or not np.all(np.isfinite(a)):
        raise DataError(f"{path}: {what} must be {' x '.join(map(str, shape))} finite numbers, got shape {a.shape}")
    return a.reshape(shape)


def _hands_mean(hand: Any) -> np.ndarray:
    hm = getattr(hand, "hands_mean", None)
    return np.zeros(45) if hm is None else hm.detach().double().numpy().reshape(45)


def _crop(img: np.ndarray, bbox: np.ndarray, image_px: int, crop_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Square crop around ``bbox (x, y, w, h)`` resized to ``image_px``: ``(px, px, 3)`` uint8 and the ``(3, 3)``
    map ``A`` from image pixels to crop pixels (``K_crop = A K``)."""
    import cv2

    x, y, w, h = (float(v) for v in bbox)
    side = max(1, int(round(max(w, h) * crop_scale)))
    x0 = int(round(x + 0.5 * w - 0.5 * side))
    y0 = int(round(y + 0.5 * h - 0.5 * side))
    patch = np.zeros((side, side, 3), np.uint8)
    hi, wi = img.shape[:2]
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + side, wi), min(y0 + side, hi)
    if sx1 > sx0 and sy1 > sy0:
        patch[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = img[sy0:sy1, sx0:sx1]
    interp = cv2.INTER_AREA if side > image_px else cv2.INTER_LINEAR
    out = patch if side == image_px else cv2.resize(patch, (image_px, image_px), interpolation=interp)
    s = image_px / side
    A = np.array([[s, 0.0, s * (0.5 - x0) - 0.5], [0.0, s, s * (0.5 - y0) - 0.5], [0.0, 0.0, 1.0]])
    return out, A


def read_interhand(
    folder: str | Path,
    split: str,
    image_px: int,
    hand_model: str = "builtin",
    crop_scale: float = CROP_SCALE,
    limit: int | None = None,
) -> HandFlowFrames:
    """Read an InterHand2.6M-format folder (module docstring) into :class:`HandFlowFrames`.

    Args:
        folder: the dataset root (holding ``annotations/`` and ``images/``).
        split: ``"train"``, ``"val"`` or ``"test"`` (any name the files use).
        image_px: crop side, pixels.
        hand_model: the hand model the MANO parameters are posed with (rest wrists, ``hands_mean``, visibility).
        crop_scale: crop side / the bbox's longer side.
        limit: read only the first ``limit`` images in sorted order (None: all).

    Returns:
        :class:`HandFlowFrames` (``meta``: source, folder, split, ``params_valid``, ``hand_type``, ``file_name``).

    Raises:
        DataError: a missing or corrupt file, a missing entry (one line naming the file).
    """
    import cv2

    from hands.errors import DataError
    from hands.models.camera import project
    from hands.models.keypoints import KP21_FROM_INTERHAND
    from hands.papers.handflow.synthetic import (
        joint_visibility,
        nearest_vertex_distance,
        params_to_camera,
        pose_two_hands,
        rest_wrists,
    )
    from hands.papers.rgb2hands.synthetic import hand_assets
    from hands.render.two_hands import render_two_hands

    if int(image_px) < 8:
        raise ValueError(f"read_interhand: image_px must be >= 8, got {image_px}")
    px = int(image_px)
    paths = {k: annotation_path(folder, split, k) for k in _KINDS}
    data = _load_json(paths["data"])
    cameras = _load_json(paths["camera"])
    joints_db = _load_json(paths["joint_3d"])
    mano_db = _load_json(paths["MANO_NeuralAnnot"])
    p_data = paths["data"]
    if (
        not isinstance(data, dict)
        or not isinstance(data.get("images"), list)
        or not isinstance(data.get("annotations"), list)
    ):
        raise DataError(f"{p_data}: expected an object with lists 'images' and 'annotations'")
    images = {}
    for k, im in enumerate(data["images"]):
        for key in ("id", "file_name", "capture", "seq_name", "camera", "frame_idx"):
            if not isinstance(im, dict) or key not in im:
                raise DataError(f"{p_data}: images[{k}] lacks {key!r}")
        images[im["id"]] = im
    anns = []
    for k, ann in enumerate(data["annotations"]):
        for key in ("image_id", "bbox", "joint_valid"):
            if not isinstance(ann, dict) or key not in ann:
                raise DataError(f"{p_data}: annotations[{k}] lacks {key!r}")
        if ann["image_id"] not in images:
            raise DataError(f"{p_data}: annotations[{k}] refers to the unknown image {ann['image_id']!r}")
        im = images[ann["image_id"]]
        anns.append((str(im["capture"]), str(im["seq_name"]), int(im["frame_idx"]), str(im["camera"]), k, ann, im))
    anns.sort(key=lambda a: a[:5])
    if limit is not None:
        anns = anns[: int(limit)]
    if not anns:
        raise DataError(f"{p_data}: no annotated images")

    model = hand_assets(hand_model).model
    means = np.stack([_hands_mean(model.right), _hands_mean(model.left)])
    faces = (hand_assets(hand_model).faces[0], hand_assets(hand_model).faces[1])
    features = hand_assets(hand_model).features
    kp_order = list(KP21_FROM_INTERHAND)
    n = len(anns)
    n_betas = int(model.n_betas)
    out = HandFlowFrames.zeros(n, px, n_betas)
    params_valid = np.zeros((n, 2), bool)
    frame_ids: dict[tuple[str, int], int] = {}
    seq_ids: dict[tuple[str, str], int] = {}
    views: dict[int, int] = {}
    p_cam, p_j3d, p_mano = paths["camera"], paths["joint_3d"], paths["MANO_NeuralAnnot"]
    for i, (cap, seq, fidx, cam, k, ann, im) in enumerate(anns):
        where = f"capture {cap} camera {cam}"
        campos = _array(_get(cameras, (cap, "campos", cam), p_cam, f"campos of {where}"), (3,), p_cam, "campos")
        camrot = _array(_get(cameras, (cap, "camrot", cam), p_cam, f"camrot of {where}"), (3, 3), p_cam, "camrot")
        focal = _array(_get(cameras, (cap, "focal", cam), p_cam, f"focal of {where}"), (2,), p_cam, "focal")
        princpt = _array(_get(cameras, (cap, "princpt", cam), p_cam, f"princpt of {where}"), (2,), p_cam, "princpt")
        entry = _get(joints_db, (cap, str(fidx)), p_j3d, f"joints of capture {cap} frame {fidx}")
        world = _array(_get(entry, ("world_coord",), p_j3d, "world_coord"), (42, 3), p_j3d, "world_coord")
        valid42 = _array(ann["joint_valid"], (42,), p_data, f"annotations[{k}].joint_valid") > 0
        bbox = _array(ann["bbox"], (4,), p_data, f"annotations[{k}].bbox")
        img_path = Path(folder) / "images" / split / str(im["file_name"])
        img = cv2.imread(str(img_path), cv2.IMREAD_COLOR) if img_path.is_file() else None
        if img is None:
            raise DataError(f"{img_path}: missing or unreadable image")
        crop, A = _crop(img[..., ::-1], bbox, px, crop_scale)
        K_img = np.array([[focal[0], 0.0, princpt[0]], [0.0, focal[1], princpt[1]], [0.0, 0.0, 1.0]])
        K = A @ K_img
        R, c_m = camrot, campos / 1000.0
        t = -R @ c_m
        cam_j = ((world / 1000.0) @ R.T + t).reshape(2, 21, 3)[:, kp_order]  # (right, left), project order
        valid = valid42.reshape(2, 21)[:, kp_order]
        valid &= valid[:, :1]  # a hand whose wrist is not annotated is not annotated (InterHand's loader)
        wfc = np.eye(4)
        wfc[:3, :3], wfc[:3, 3] = R.T, c_m
        cap_mano = _get(mano_db, (cap,), p_mano, f"MANO fits of capture {cap}")
        frame_mano = cap_mano.get(str(fidx)) if isinstance(cap_mano, dict) else None
        for h, side in enumerate(("right", "left")):
            fit = frame_mano.get(side) if isinstance(frame_mano, dict) else None
            if fit is None:
                continue
            what = f"capture {cap} frame {fidx} {side}"
            pose48 = _array(_get(fit, ("pose",), p_mano, f"pose of {what}"), (48,), p_mano, f"pose of {what}")
            shape = _array(_get(fit, ("shape",), p_mano, f"shape of {what}"), (10,), p_mano, f"shape of {what}")
            trans = _array(_get(fit, ("trans",), p_mano, f"trans of {what}"), (3,), p_mano, f"trans of {what}")
            out["betas"][i, h, : min(10, n_betas)] = shape[: min(10, n_betas)]
            out["pose"][i, h] = pose48[3:] + means[h]
            out["global_orient"][i, h] = pose48[:3]
            out["transl"][i, h] = trans
            params_valid[i, h] = True
        wrists = rest_wrists(model, out["betas"][i : i + 1])[0]
        go, tr = params_to_camera(R, t, out["global_orient"][i], out["transl"][i], wrists)
        out["global_orient"][i] = np.where(params_valid[i, :, None], go, 0.0)
        out["transl"][i] = np.where(params_valid[i, :, None], tr, 0.0)
        uv = np.asarray(project(cam_j, K))
        inside = (uv >= -0.5).all(-1) & (uv <= px - 0.5).all(-1) & (cam_j[..., 2] > 0)
        visible = valid & inside
        if params_valid[i].all():
            b, g, p_, tl = (out[k_][i : i + 1] for k_ in ("betas", "global_orient", "pose", "transl"))
            kp_m, v_m = pose_two_hands(model, b, g, p_, tl)
            v_sides = v_m[0, ::-1]
            if np.all(v_sides[..., 2] > 1e-3):
                maps = render_two_hands(v_sides, faces, K, px, px, features, kp_m[0, ::-1, 0])
                seg6 = np.choose(maps.seg, [0, 2, 1]).astype(np.uint8)
                visible = valid & joint_visibility(seg6, maps.depth, cam_j, K, nearest_vertex_distance(kp_m[0], v_m[0]))
                out["depth"][i], out["seg"][i] = maps.depth, seg6
        out["rgb"][i] = crop
        out["K"][i] = K
        out["world_from_camera"][i] = wfc
        out["joints3d"][i] = cam_j
        out["joints2d"][i] = uv
        out["valid"][i] = valid
        out["visible"][i] = visible
        fkey = (cap, fidx)
        f_id = frame_ids.setdefault(fkey, len(frame_ids))
        out["frame"][i] = f_id
        out["view"][i] = views.get(f_id, 0)
        views[f_id] = views.get(f_id, 0) + 1
        out["sequence"][i] = seq_ids.setdefault((cap, seq), len(seq_ids))
    meta = {
        "source": "interhand2.6m",
        "folder": str(folder),
        "split": split,
        "hand_model": str(hand_model),
        "crop_scale": float(crop_scale),
        "params_valid": params_valid.tolist(),
        "hand_type": [str(a[5].get("hand_type", "")) for a in anns],
        "file_name": [str(a[6]["file_name"]) for a in anns],
        "visibility": "rendered posed hand model (approximation), joint_visibility & valid",
    }
    return HandFlowFrames(**out, meta=meta)


def write_interhand_fixture(
    folder: str | Path, frames: HandFlowFrames, split: str = "test", hand_model: str = "builtin"
) -> Path:
    """Write ``frames`` as a tiny InterHand2.6M-format dataset under ``folder`` (module docstring); returns it.

    Every crop becomes one JPEG image of its own camera (id ``"VVFFFFFF"``: view + 1, frame), the capture is the
    sequence id, ``seq_name`` ``"<sequence>_handflow"``; world joints come from the first crop of each frame
    (``world_from_camera``), MANO fits from the same crop moved back into the world (``pose`` minus the model's
    ``hands_mean``); the bbox makes :func:`read_interhand` (default ``crop_scale``) cut the whole image.
    """
    import cv2

    from hands.models.keypoints import INTERHAND_FROM_KP21
    from hands.papers.handflow.synthetic import params_to_camera, rest_wrists
    from hands.papers.rgb2hands.synthetic import hand_assets

    root = Path(folder)
    model = hand_assets(hand_model).model
    means = np.stack([_hands_mean(model.right), _hands_mean(model.left)])
    order = list(INTERHAND_FROM_KP21)
    px = frames.image_px
    images, anns = [], []
    cameras: dict[str, dict[str, dict[str, Any]]] = {}
    joints: dict[str, dict[str, Any]] = {}
    mano: dict[str, dict[str, Any]] = {}
    w_box = px / CROP_SCALE
    for i in range(len(frames)):
        cap, fidx, view = int(frames.sequence[i]), int(frames.frame[i]), int(frames.view[i])
        cam = f"{view + 1:02d}{fidx:06d}"
        seq = f"{cap:04d}_handflow"
        file_name = f"Capture{cap}/{seq}/cam{cam}/image{fidx}.jpg"
        path = root / "images" / split / file_name
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), np.ascontiguousarray(frames.rgb[i][..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 95]):
            raise OSError(f"{path}: could not write the image")
        wfc = frames.world_from_camera[i].astype(np.float64)
        K = frames.K[i].astype(np.float64)
        c = cameras.setdefault(str(cap), {"campos": {}, "camrot": {}, "focal": {}, "princpt": {}})
        c["campos"][cam] = (wfc[:3, 3] * 1000.0).tolist()
        c["camrot"][cam] = wfc[:3, :3].T.tolist()
        c["focal"][cam] = [float(K[0, 0]), float(K[1, 1])]
        c["princpt"][cam] = [float(K[0, 2]), float(K[1, 2])]
        valid = frames.valid[i]
        valid42 = np.concatenate([valid[0, order], valid[1, order]])
        both = valid.any(axis=1)
        hand_type = "interacting" if both.all() else ("right" if both[0] else "left")
        images.append(
            {
                "id": i,
                "file_name": file_name,
                "width": px,
                "height": px,
                "capture": cap,
                "subject": cap,
                "seq_name": seq,
                "camera": cam,
                "frame_idx": fidx,
            }
        )
        anns.append(
            {
                "id": i,
                "image_id": i,
                "bbox": [0.5 * px - 0.5 * w_box, 0.5 * px - 0.5 * w_box, w_box, w_box],
                "joint_valid": [[int(v)] for v in valid42],
                "hand_type": hand_type,
                "hand_type_valid": 1,
            }
        )
        per_cap = joints.setdefault(str(cap), {})
        if str(fidx) in per_cap:
            continue
        j_world = frames.joints3d[i].astype(np.float64) @ wfc[:3, :3].T + wfc[:3, 3]
        world42 = np.concatenate([j_world[0, order], j_world[1, order]]) * 1000.0
        per_cap[str(fidx)] = {
            "world_coord": world42.tolist(),
            "joint_valid": [[bool(v)] for v in valid42],
            "hand_type": hand_type,
            "hand_type_valid": True,
        }
        wrists = rest_wrists(model, frames.betas[i : i + 1])[0]
        go, tr = params_to_camera(wfc[:3, :3], wfc[:3, 3], frames.global_orient[i], frames.transl[i], wrists)
        fits = {}
        for h, side in enumerate(("right", "left")):
            art = frames.pose[i, h].astype(np.float64) - means[h]
            fits[side] = {
                "pose": np.concatenate([go[h], art]).tolist(),
                "shape": frames.betas[i, h].astype(np.float64).tolist(),
                "trans": tr[h].tolist(),
            }
        mano.setdefault(str(cap), {})[str(fidx)] = fits
    contents = {
        "data": {"images": images, "annotations": anns},
        "camera": cameras,
        "joint_3d": joints,
        "MANO_NeuralAnnot": mano,
    }
    for kind, obj in contents.items():
        p = annotation_path(root, split, kind)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(obj), encoding="utf-8")
    return root
