"""A "real-like" training set: what the thesis's tracked RGB-D recordings look like to the network (5.5, A.3, A.4).

The thesis's real data are single-hand RGB-D recordings in front of a green screen, labelled by a depth-based
tracker (Mueller et al. 2019) whose fit is reprojected from the depth to the colour camera, composited into
two-hand frames (A.4). This module imitates each step, so that the data ablation of Table 5.2 / Fig. 5.8
(``w.o. real-like``, ``w.o. synthetic``) compares two sets that differ the way the thesis's do:

1. **Single-hand recordings of few persons.** ``n_persons`` (default 4) persons, each with one shape (both hands
   share it) and one skin (:func:`hands.papers.rgb2hands.synthetic.skin_albedo` under the ``"lab"`` look).
   Sequence ``i`` belongs to person ``i % n_persons``; its two hands are the two hand tracks of one
   ``"tzionas"``-regime motion (:func:`hands.data.motion.generate_motion`, seed ``seed * 100003 + i``) posed with
   the person's shape. The motion's left track is the mirror of a right-hand track, i.e. a flipped single-hand
   recording (A.4: "flipped accordingly to obtain a pair of left and right hands").
2. **Composition (A.4).** Each hand is translated independently: its mean hand centre (middle MCP) is moved to a
   random image position (the pair's horizontal separation ``U(0.05, 0.45) x`` the image width, either order,
   so the hands may overlap or cross; depth ``+-4 cm``), the shift held for the whole sequence and pulled back so
   that the sequence's union box stays inside the image where it fits. Both hands are then rendered together, so
   the depth buffer orders them where they overlap (A.4's depth-ordered occlusion). The interactions are not
   physical: the hands may intersect (as in the thesis's composites).
3. **Green screen.** The TRUE hands are shaded (``"lab"`` look: the test sets' camera, soft frontal light and
   range of skin tones, no forearm: the thesis removes the body by colour segmentation) over a green screen with
   a brightness gradient, blurred and noised by the camera stage, then colour-keyed
   (``alpha = clip((0.3 - (G - max(R, B))) / 0.15, 0, 1)``: edge pixels keep a green fringe, shadowed screen
   may leak through) and composited onto a random ``"indoor"`` background.
4. **Tracker labels.** Every label (``seg``, ``dense``, ``intra``, ``inter``, ``keypoints2d/3d``, ``occluded``,
   ``heat_sigma``, ``palm`` and the parameters ``betas``, ``pose``, ``global_orient``, ``transl``) comes from a
   perturbed fit, NOT the truth: the true parameters plus a smooth per-sequence error, :data:`TRACKER_ERROR`:
   articulation targets with std 3 deg per axis-angle component, root rotation 2 deg, translation 3 mm per axis
   (each a piecewise-constant track held 0.5-1.5 s and smoothed by :func:`hands.data.motion.smooth_track`,
   ``tau = 6`` frames, which shrinks the stds by roughly a third), and a constant shape error with std 0.3 per
   coefficient. The resulting 3-D keypoint error is about 7.5-8 mm mean (seed 0; the tests check 4-16 mm), and
   the tracker's silhouettes overlap the true ones with IoU ~0.8.
5. **Holes (A.3).** The labels are seen by the depth camera, ``BASELINE_M`` = 2.5 cm to the right of the colour
   camera (same intrinsics), and transferred to the colour image: a labelled colour pixel whose 3-D point is hidden
   from the depth camera (its depth render is > 5 mm in front of it: the parallax shadow beside every depth
   discontinuity, on one side) or falls on a depth pixel without a reading (Kinect-like dropouts at depth edges,
   :func:`hands.data.depth.kinect_noise`) gets no label; so does a random blob or two near the hands. The loss mask
   is the intersection of the depth foreground and the colour-key foreground (A.3): ``label_mask`` is False in the
   holes and where the tracker's silhouette and the colour-key matte disagree. In the holes ``dense``, ``intra``
   and ``inter`` are 0; ``seg`` keeps the tracker's label (masked anyway). Measured (3 sequences x 10 frames, seed 0):
   21 / 28 / 49 % of the tracker's hand pixels are masked at 128 / 64 / 32 px (hands are ~30 px wide at 128 px,
   so their edges and the parallax shadow, ``f b / z`` ~ 6 px at 128 px, weigh much; at 32 px most is edge).

``depth`` is the true hands' rendered depth with Kinect-like noise (colour-aligned); ``annotated`` every 5th
frame. The sets differ in appearance statistics (real-like: the test camera's blur, cast and noise, the test
lighting and tone range, indoor backgrounds, green fringes, no arms; synthetic: renderer-like hard light, any tone,
busy backgrounds, arms), in motion (composited vs physically interacting) and in label quality (tracker errors
and holes vs exact).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hands.papers.rgb2hands.frames import TwoHandFrames

__all__ = ["BASELINE_M", "GENERATOR_VERSION", "TRACKER_ERROR", "RealLikeTruth", "generate_reallike"]

GENERATOR_VERSION = "rgb2hands-reallike-1"
BASELINE_M = 0.025
TRACKER_ERROR = {"pose_deg": 3.0, "orient_deg": 2.0, "transl_mm": 3.0, "betas": 0.3, "tau_frames": 6.0}
_GREEN = np.array([0.15, 0.75, 0.2])
_HOLE_TOL_M = 0.005


@dataclass
class RealLikeTruth:
    """What the real-like frames really show (for tests; the frames' labels are the tracker's).

    Attributes:
        keypoints3d: ``(N, 2, 21, 3)`` true keypoints, metres.
        seg: ``(N, H, W)`` uint8 true segmentation of the hands in ``rgb``.
        betas, pose, global_orient, transl: the true parameters, shapes as in :class:`TwoHandFrames`.
    """

    keypoints3d: np.ndarray
    seg: np.ndarray
    betas: np.ndarray
    pose: np.ndarray
    global_orient: np.ndarray
    transl: np.ndarray


def _smooth_error(rng: np.random.Generator, n: int, dim: int, std: float, fps: float = 30.0) -> np.ndarray:
    """``(n, dim)`` smooth error track: held N(0, std) targets (0.5-1.5 s) through :func:`smooth_track`."""
    from hands.data.motion import smooth_track

    idx = np.empty(n, dtype=np.int64)
    t, k = 0, 0
    while t < n:
        h = int(rng.integers(int(0.5 * fps), int(1.5 * fps) + 1))
        idx[t : t + h] = k
        t, k = t + h, k + 1
    keys = std * rng.standard_normal((k, dim))
    return smooth_track(keys[idx], TRACKER_ERROR["tau_frames"])


def _forward(model, betas, pose, orient, transl):
    import torch

    t = pose.shape[0]
    with torch.no_grad():
        out = model(
            betas=torch.as_tensor(np.broadcast_to(betas, (t, *betas.shape[-2:])).copy()),
            pose=torch.as_tensor(pose),
            global_orient=torch.as_tensor(orient),
            transl=torch.as_tensor(transl),
        )
    return out.vertices.numpy(), out.keypoints.numpy()


def _place(rng: np.random.Generator, model, betas, motion, cam) -> np.ndarray:
    """New ``(T, 2, 3)`` translations: each hand's track shifted independently (module docstring, step 2)."""
    transl = motion.transl.copy()
    v, kp = _forward(model, betas, motion.pose, motion.global_orient, transl)
    w = cam.width
    sep = rng.uniform(0.05, 0.45) * w * (1.0 if rng.random() < 0.5 else -1.0)
    mid = np.array([cam.cx + rng.uniform(-0.1, 0.1) * w, cam.cy + rng.uniform(-0.1, 0.1) * w])
    for h in range(2):
        centre = kp[:, h, 9].mean(axis=0)  # (3,) mean hand centre
        z = centre[2] + rng.uniform(-0.04, 0.04)
        target = mid + np.array([(0.5 if h == 0 else -0.5) * sep, rng.uniform(-0.08, 0.08) * w])
        shift = np.array([(target[0] - cam.cx) * z / cam.fx, (target[1] - cam.cy) * z / cam.fy, z]) - centre
        for _ in range(3):  # keep the sequence's union box inside the image where it fits
            pts = v[:, h] + shift
            uv = cam.project(pts)
            lo, hi = uv.min(axis=(0, 1)), uv.max(axis=(0, 1))
            size = np.array([cam.width - 1.0, cam.height - 1.0])
            fits = hi - lo < size - 2.0
            move = np.where(lo < 1.0, 1.0 - lo, np.where(hi > size - 1.0, size - 1.0 - hi, 0.0))
            move = np.where(fits, move, 0.0)
            if not np.any(move):
                break
            zc = float(pts[..., 2].mean())
            shift[:2] += move * zc / np.array([cam.fx, cam.fy])
        transl[:, h] += shift
    return transl


def _colour_key(img: np.ndarray) -> np.ndarray:
    """Green-screen matte of ``(H, W, 3)`` in [0, 1]: ``(H, W)`` alpha (1 = foreground)."""
    greenness = img[..., 1] - np.maximum(img[..., 0], img[..., 2])
    return np.clip((0.3 - greenness) / 0.15, 0.0, 1.0)


def _screen(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A green screen ``(H, W, 3)`` with a random brightness gradient."""
    yy, xx = np.mgrid[0:h, 0:w] / max(h - 1, 1)
    a = rng.uniform(0, 2 * np.pi)
    g = 0.8 + 0.35 * (0.5 + (xx - 0.5) * np.cos(a) + (yy - 0.5) * np.sin(a))
    return np.clip(_GREEN * rng.uniform(0.9, 1.1, 3) * g[..., None], 0.0, 1.0)


def _blob_mask(rng: np.random.Generator, h: int, w: int, near: np.ndarray) -> np.ndarray:
    """One or two random elliptical blobs centred on random pixels of ``near`` (``(H, W)`` bool)."""
    out = np.zeros((h, w), bool)
    ids = np.flatnonzero(near)
    if ids.size == 0:
        return out
    yy, xx = np.mgrid[0:h, 0:w]
    for _ in range(int(rng.integers(1, 3))):
        r0, c0 = divmod(int(rng.choice(ids)), w)
        ry, rx = rng.uniform(0.005, 0.025, 2) * w + 0.6
        out |= ((yy - r0) / ry) ** 2 + ((xx - c0) / rx) ** 2 <= 1.0
    return out


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    out = mask.copy()
    for _ in range(r):
        p = np.pad(out, 1)
        out = p[1:-1, 1:-1] | p[:-2, 1:-1] | p[2:, 1:-1] | p[1:-1, :-2] | p[1:-1, 2:]
    return out


def generate_reallike(
    n_sequences: int,
    n_frames: int,
    image_px: int,
    seed: int,
    n_persons: int = 4,
    hand_model: str = "builtin",
    return_truth: bool = False,
    first_sequence_id: int = 0,
    zoom: float = 1.0,
) -> TwoHandFrames | tuple[TwoHandFrames, RealLikeTruth]:
    """The real-like set (module docstring): ``n_sequences x n_frames`` frames, ids from ``first_sequence_id``.

    Deterministic in the arguments (motions from seeds ``seed * 100003 + i``, persons from
    ``default_rng([seed, 3, p])``, everything else from ``default_rng([seed, 2, i])``).

    Args:
        n_sequences: sequences (>= 1).
        n_frames: frames per sequence (>= 2).
        image_px: image side, pixels.
        seed: non-negative data seed.
        n_persons: recorded persons (>= 1).
        hand_model: hand model source.
        return_truth: also return the :class:`RealLikeTruth`.
        first_sequence_id: the ``sequence`` id of the first sequence.
        zoom: focal-length factor of the colour and depth cameras
            (:func:`hands.papers.rgb2hands.synthetic.scene_camera`; also the motions' in-view check).

    Returns:
        :class:`TwoHandFrames` (labels = the tracker's), and the truth if asked.
    """
    from hands.data.motion import generate_motion
    from hands.papers.rgb2hands import synthetic as syn
    from hands.render.raycast import render_buffers
    from hands.render.two_hands import render_two_hands

    if n_sequences < 1 or n_frames < 2 or image_px < 8 or n_persons < 1:
        raise ValueError(
            f"generate_reallike: need n_sequences >= 1, n_frames >= 2, image_px >= 8, n_persons >= 1, got "
            f"{n_sequences}, {n_frames}, {image_px}, {n_persons}"
        )
    px = int(image_px)
    cam = syn.scene_camera(px, zoom)
    K = cam.K
    assets = syn.hand_assets(hand_model)
    model = assets.model
    look = syn.LOOKS["lab"]
    deg = np.pi / 180.0
    persons = []
    for p in range(n_persons):
        prng = np.random.default_rng([int(seed), 3, p])
        b = np.clip(prng.standard_normal(model.n_betas), -2.0, 2.0)
        persons.append((np.stack([b, b]), syn.skin_albedo(assets, prng, look)))
    parts, truths = [], []
    for i in range(int(n_sequences)):
        rng = np.random.default_rng([int(seed), 2, i])
        betas, albedo = persons[i % n_persons]
        cfg = syn.motion_config("tzionas", int(n_frames), hand_model, zoom)
        motion = generate_motion(int(seed) * 100003 + i, cfg, cam)
        transl = _place(rng, model, betas, motion, cam)
        t_n = motion.n_frames
        pose_f = motion.pose + _smooth_error(rng, t_n, 90, TRACKER_ERROR["pose_deg"] * deg).reshape(t_n, 2, 45)
        orient_f = motion.global_orient + _smooth_error(rng, t_n, 6, TRACKER_ERROR["orient_deg"] * deg).reshape(
            t_n, 2, 3
        )
        transl_f = transl + _smooth_error(rng, t_n, 6, TRACKER_ERROR["transl_mm"] / 1000.0).reshape(t_n, 2, 3)
        betas_f = betas + TRACKER_ERROR["betas"] * rng.standard_normal(betas.shape)
        v_true, kp_true = _forward(model, betas, motion.pose, motion.global_orient, transl)
        v_fit, kp_fit = _forward(model, betas_f, pose_f, orient_f, transl_f)
        out = syn._allocate(t_n, px, model.n_betas)
        seg_true = np.zeros((t_n, px, px), np.uint8)
        light = syn._light(rng, look)
        cast = 1.0 + look.cast * rng.standard_normal(3)
        screen = _screen(rng, px, px)
        bg = syn.procedural_background(rng, px, px, look.background, look.skin_blobs).astype(np.float64)
        faces = (assets.faces[0], assets.faces[1])
        shift = np.array([BASELINE_M, 0.0, 0.0])
        for t in range(t_n):
            true = render_two_hands(v_true[t], faces, K, px, px, assets.features, kp_true[t, :, 0])
            fit = render_two_hands(v_fit[t], faces, K, px, px, assets.features, kp_fit[t, :, 0])
            lab = syn.frame_labels(fit, v_fit[t], kp_fit[t], K)
            # the RGB: true hands over the green screen, the camera stage, then the colour key and a new background
            img = screen.copy()
            fg, colour = syn.shade_hands(true, v_true[t], assets, albedo, light)
            img[fg] = colour
            if look.blur:
                img = syn._blur3(img)
            img = img * cast + look.noise * rng.standard_normal(img.shape)
            alpha = _colour_key(np.clip(img, 0.0, 1.0))[..., None]
            comp = alpha * img + (1.0 - alpha) * bg + 0.5 * look.noise * rng.standard_normal(img.shape)
            out["rgb"][t] = np.clip(np.rint(comp * 255.0), 0, 255).astype(np.uint8)
            # the depth camera (BASELINE_M to the right): its view of the fitted meshes and its dropouts
            dbuf = render_buffers([(v_fit[t, h] - shift, assets.faces[h]) for h in range(2)], K, px, px)
            dcam = syn.noisy_depth(dbuf.depth, rng, edge_drop_prob=0.3)
            hand = lab["seg"] > 0
            rr, cc = np.nonzero(hand)
            pts = np.stack([(cc - K[0, 2]) / K[0, 0], (rr - K[1, 2]) / K[1, 1], np.ones(cc.size)], 1)
            pts = pts * fit.depth[rr, cc][:, None] - shift
            uv = pts[:, :2] / pts[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
            c2, r2 = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
            ok = (c2 >= 0) & (c2 < px) & (r2 >= 0) & (r2 < px)
            d2 = dcam[np.clip(r2, 0, px - 1), np.clip(c2, 0, px - 1)]
            seen = ok & (d2 > 0) & (d2 >= pts[:, 2] - _HOLE_TOL_M)
            hole = np.zeros((px, px), bool)
            hole[rr[~seen], cc[~seen]] = True
            hole |= _blob_mask(rng, px, px, hand) & _dilate(hand, 1)
            key_fg = alpha[..., 0] > 0.5
            mask = ~hole & ~(hand ^ key_fg)
            out["label_mask"][t] = mask
            gone = hole & hand
            out["seg"][t] = lab["seg"]
            out["dense"][t] = np.where(gone[..., None], 0.0, lab["dense"])
            out["intra"][t] = np.where(gone, 0.0, lab["intra"])
            out["inter"][t] = np.where(gone, 0.0, lab["inter"])
            out["depth"][t] = syn.noisy_depth(true.depth, rng)
            for k in ("keypoints2d", "occluded", "heat_sigma", "palm"):
                out[k][t] = lab[k]
            seg_true[t] = true.seg
        out["K"][:] = K
        out["keypoints3d"][:] = kp_fit
        out["betas"][:] = betas_f
        out["pose"][:] = pose_f
        out["global_orient"][:] = orient_f
        out["transl"][:] = transl_f
        out["sequence"][:] = int(first_sequence_id) + i
        out["frame"][:] = np.arange(t_n)
        out["annotated"][:] = np.arange(t_n) % syn.ANNOTATE_EVERY == 0
        parts.append(TwoHandFrames(**out))
        truths.append(
            RealLikeTruth(
                kp_true,
                seg_true,
                np.broadcast_to(betas, (t_n, *betas.shape)).copy(),
                motion.pose,
                motion.global_orient,
                transl,
            )
        )
    frames = TwoHandFrames.concatenate(parts)
    if not return_truth:
        return frames
    truth = RealLikeTruth(
        *(np.concatenate([getattr(t, k) for t in truths]) for k in RealLikeTruth.__dataclass_fields__)
    )
    return frames, truth
