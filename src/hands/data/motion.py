"""Deterministic two-hand motion: smooth, interacting, interpenetration-free sequences in front of a fixed camera.

Chapter 5's synthetic data came from a motion-capture-driven physics simulation of two interacting hands (thesis
5.5, after Verschoor et al. 2018). Without mocap or a simulator, this module makes motions that keep what the
chapter needs from them: they are smooth in time, the hands approach, touch, cross and occlude each other, their
shapes vary, and no frame interpenetrates by the collision-sphere check (:mod:`hands.models.two_hands`).

A sequence is a pure function of ``(GENERATOR_VERSION, MotionConfig, seed)``:

1. **Keyframes.** Independent tracks, each a piecewise-constant sequence of random targets held for
   ``hold_s`` seconds: the articulation of each hand (plausible poses from the built-in pose sampler,
   :func:`hands.models.builtin.pose.sample_poses`, whose fingers do not interpenetrate; the left hand gets the
   mirrored pose), the orientation of each
   hand (yaw/pitch/roll about the camera axes relative to "palm to the camera, fingers up", sometimes turned to
   show the back), and the placement of the pair (the midpoint of the two hand centres and the left-minus-right
   offset, sampled per regime, see below). A hand's *centre* is its middle-finger MCP.
2. **Smoothing.** Each track is low-passed by four identical one-pole filters in cascade (two critically damped
   second-order stages, time constant ``tau_frames`` each), started at rest at the first target. The impulse
   response ``t^3 exp(-t / tau)`` is positive, so every output is a weighted mean of past targets: angles stay in
   the sampled (anatomical) ranges, and velocity and acceleration are bounded by the range of the targets
   (velocity <= range x the impulse response's peak, about 0.22 / tau, per frame).
3. **Repair.** The frames where the hands' spheres overlap are pushed apart: the left hand moves by ``+o/2`` and
   the right one by ``-o/2`` along the depth-weighted mean direction ``n`` of the overlapping sphere pairs
   (right -> left), by the overlap depth plus ``margin_m``. The per-frame pushes are spread over neighbouring
   frames by a normalised Gaussian convolution (``repair_sigma_frames``; in a run of overlapping frames each gets
   about the mean push of its neighbours, an isolated frame gets its own push, frames away from any overlap get
   nothing), added to the offset track, and the check is run again, up to ``max_repair_passes`` times. Repaired
   frames end in contact (sphere gap ~``margin_m``): this is how the motions get their touching frames.
4. **Acceptance.** A sequence is accepted when no frame interpenetrates and every vertex of both hands projects
   into the image (``view_margin_px`` inside its border, ``z >= 0.1`` m); otherwise it is drawn again from the
   next attempt's seed (``max_attempts`` attempts, then :class:`hands.errors.HandsError`).

Regimes (Fig. 5.6): ``"tzionas"`` — the hands mostly side by side, 17-30 cm apart, now and then close (5-12 cm
between the hand centres, sometimes touching), so that their boxes seldom overlap; ``"rgb2hands"`` — strong
interaction: one hand in front of the other (occlusion), crossed over (the left hand on the right's side), or side
by side and touching. Measured on 10 sequences of 60 frames each (``generate_motions(10, seed=1)``,
:func:`left_right_iou` of the projected meshes): ``tzionas`` median IoU 0.00, 27 % of the frames > 0, 10 % > 0.1,
1 % > 0.2; ``rgb2hands`` median 0.31, 99 % > 0, 71 % > 0.2, 27 % > 0.4.

Self-interpenetration (fingers of one hand through each other) is avoided, not enforced: keyframe poses are
drawn only among sampler poses whose fingers keep 1 mm apart by the sphere check; frames between keyframes are
measured (:attr:`TwoHandMotion.self_penetration`): 1-2 % of the hand-frames overlap, by at most ~1 cm, on the
sequences above (without the keyframe check: 18-38 %).

Conventions: camera frame (OpenCV, x right, y down, z forward, metres), the camera faces the person, so the
person's right hand is normally on the image's left (``x < 0``) and the left hand on the right. Arrays are
float64 numpy; hands are stacked in :data:`hands.models.two_hands.SIDES` order (0 = left, 1 = right).

Example:
    >>> motion = generate_motion(0, MotionConfig(regime="tzionas", n_frames=8))
    >>> motion.keypoints.shape, motion.vertices.shape[:2], bool((motion.penetration <= 0).all())
    ((8, 2, 21, 3), (8, 2), True)
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from hands.errors import HandsError
from hands.models.camera import PinholeCamera

__all__ = [
    "GENERATOR_VERSION",
    "REGIMES",
    "MotionConfig",
    "TwoHandMotion",
    "box_iou",
    "default_camera",
    "generate_motion",
    "generate_motions",
    "hand_boxes",
    "iou_exceedance",
    "left_right_iou",
    "smooth_track",
]

GENERATOR_VERSION = "two-hand-motion-1"
REGIMES = ("tzionas", "rgb2hands")
_DEG = math.pi / 180.0
_CENTRE_KP = 9  # middle-finger MCP: the hand centre that placements refer to
_FILTER_STAGES = 4


def default_camera() -> PinholeCamera:
    """The fixed scene camera: 256 x 256 pixels, ``fx = fy = 250`` (54 deg field of view), centred."""
    return PinholeCamera(250.0, 250.0, 127.5, 127.5, 256, 256)


@dataclass(frozen=True)
class MotionConfig:
    """What a motion sequence is made of (every field enters the fingerprint).

    Attributes:
        regime: ``"tzionas"`` (little left/right overlap) or ``"rgb2hands"`` (strong overlap).
        n_frames: frames ``T`` per sequence.
        fps: frame rate (frames per second); hold times are in seconds.
        hold_s: range of the time each keyframe target is held, seconds.
        tau_frames: time constant of each of the four smoothing stages, frames.
        shape_std: standard deviation of the person's shape coefficients (both hands share them).
        shape_clip: shape coefficients are clipped to ``[-shape_clip, shape_clip]``.
        side_shape_std: standard deviation of each hand's own deviation from the person's shape.
        p_back: probability that an orientation keyframe shows the back of the hand to the camera.
        margin_m: clearance added to each repair push, metres.
        push_gain: a repair push is ``push_gain x overlap depth + margin_m`` (> 1 converges in fewer passes).
        push_lateral: weight of the push direction's image-plane components before renormalising (``None``:
            1 for ``tzionas``, 0.3 for ``rgb2hands``, whose hands are pushed mostly in depth so that they keep
            overlapping in the image, i.e. occlude each other, rather than sliding apart).
        repair_sigma_frames: width of the Gaussian that spreads repair pushes over frames.
        max_repair_passes: repair passes before a sequence is rejected.
        max_attempts: sequences drawn before giving up.
        view_margin_px: every vertex must project at least this far inside the image border, pixels.
        hand_model: the hand model source (``"builtin"`` or a MANO file/folder).
    """

    regime: str = "rgb2hands"
    n_frames: int = 60
    fps: float = 30.0
    hold_s: tuple[float, float] = (0.4, 1.0)
    tau_frames: float = 4.0
    shape_std: float = 1.0
    shape_clip: float = 2.0
    side_shape_std: float = 0.1
    p_back: float = 0.2
    margin_m: float = 0.0015
    push_gain: float = 1.5
    push_lateral: float | None = None
    repair_sigma_frames: float = 3.0
    max_repair_passes: int = 40
    max_attempts: int = 10
    view_margin_px: float = 2.0
    hand_model: str = "builtin"

    def __post_init__(self) -> None:
        if self.regime not in REGIMES:
            raise HandsError(f"motion: regime must be one of {REGIMES}, got {self.regime!r}")
        if not (int(self.n_frames) == self.n_frames >= 2):
            raise HandsError(f"motion: n_frames must be an integer >= 2, got {self.n_frames!r}")
        lo, hi = self.hold_s
        if not (0 < lo <= hi and self.fps > 0 and self.tau_frames > 0 and self.repair_sigma_frames > 0):
            raise HandsError(
                f"motion: need 0 < hold_s[0] <= hold_s[1], fps > 0, tau_frames > 0, repair_sigma_frames > 0 "
                f"(got hold_s={self.hold_s}, fps={self.fps}, tau_frames={self.tau_frames}, "
                f"repair_sigma_frames={self.repair_sigma_frames})"
            )
        if self.max_attempts < 1 or self.max_repair_passes < 1 or self.margin_m < 0:
            raise HandsError("motion: max_attempts and max_repair_passes must be >= 1 and margin_m >= 0")

    @property
    def lateral_push_weight(self) -> float:
        """Weight of the image-plane (x, y) components of a repair push: ``push_lateral``, or by regime."""
        if self.push_lateral is not None:
            return float(self.push_lateral)
        return 1.0 if self.regime == "tzionas" else 0.3

    def fingerprint(self) -> dict[str, Any]:
        """Plain-data description of the generator (version + every field), for the dataset cache."""
        return {"generator": GENERATOR_VERSION, **asdict(self)}


@dataclass
class TwoHandMotion:
    """One two-hand motion sequence; hands in :data:`~hands.models.two_hands.SIDES` order (0 = left, 1 = right).

    Attributes:
        seed: the seed it was generated from.
        config: its :class:`MotionConfig`.
        camera: the fixed camera it is framed for.
        betas: ``(2, K)`` shape coefficients per hand.
        pose: ``(T, 2, 45)`` articulation axis-angle per hand, radians, each in its own model's axes.
        global_orient: ``(T, 2, 3)`` root axis-angle per hand, radians.
        transl: ``(T, 2, 3)`` model translation per hand, metres, camera frame.
        vertices: ``(T, 2, V, 3)`` posed vertices, metres, camera frame.
        keypoints: ``(T, 2, 21, 3)`` keypoints, metres, camera frame.
        penetration: ``(T,)`` metres, deepest left/right collision-sphere overlap (<= 0: none; minus the gap).
        self_penetration: ``(T, 2)`` metres, deepest finger-finger sphere overlap within each hand (measured,
            not enforced: the keyframe poses are free of it, frames between two keyframes seldom overlap).
        attempts: sequences drawn before this one was accepted (>= 1).
        repair_passes: repair passes this one needed (0 = none).
        repaired_frames: ``(T,)`` bool, the frames that were pushed apart.
    """

    seed: int
    config: MotionConfig
    camera: PinholeCamera
    betas: np.ndarray
    pose: np.ndarray
    global_orient: np.ndarray
    transl: np.ndarray
    vertices: np.ndarray
    keypoints: np.ndarray
    penetration: np.ndarray
    self_penetration: np.ndarray
    attempts: int = 1
    repair_passes: int = 0
    repaired_frames: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @property
    def n_frames(self) -> int:
        """``T``."""
        return int(self.pose.shape[0])

    ARRAY_NAMES = (
        "betas",
        "pose",
        "global_orient",
        "transl",
        "vertices",
        "keypoints",
        "penetration",
        "self_penetration",
        "repaired_frames",
    )

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The sequence as ``{name: array}`` (for :func:`hands.data.cache.cached`); see :meth:`from_arrays`."""
        cam = self.camera
        out = {k: np.asarray(getattr(self, k)) for k in self.ARRAY_NAMES}
        out["camera"] = np.array([cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height], dtype=np.float64)
        out["config"] = np.array(json.dumps(asdict(self.config), sort_keys=True))
        out["counters"] = np.array([self.seed, self.attempts, self.repair_passes], dtype=np.int64)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> TwoHandMotion:
        """Inverse of :meth:`to_arrays`."""
        cfg = json.loads(str(arrays["config"]))
        cfg["hold_s"] = tuple(cfg["hold_s"])
        fx, fy, cx, cy, w, h = (float(x) for x in arrays["camera"])
        seed, attempts, passes = (int(x) for x in arrays["counters"])
        return cls(
            seed=seed,
            config=MotionConfig(**cfg),
            camera=PinholeCamera(fx, fy, cx, cy, int(w), int(h)),
            attempts=attempts,
            repair_passes=passes,
            **{k: np.asarray(arrays[k]) for k in cls.ARRAY_NAMES},
        )

    def project(self, points: np.ndarray | None = None) -> np.ndarray:
        """Pixels of ``points`` (default: :attr:`vertices`): ``(..., 3)`` metres -> ``(..., 2)`` ``(u, v)``."""
        return self.camera.project(self.vertices if points is None else points)


# ------------------------------------------------------------------------------------------ smoothing
def smooth_track(targets: np.ndarray, tau: float, stages: int = _FILTER_STAGES) -> np.ndarray:
    """Low-pass a track by ``stages`` identical one-pole filters in cascade, started at rest at ``targets[0]``.

    Each stage is ``y_t = y_{t-1} + a (x_t - y_{t-1})`` with ``a = 1 - exp(-1 / tau)``; the cascade's impulse
    response is positive (a discrete gamma kernel), so every output is a convex combination of the inputs.

    Args:
        targets: ``(T, D)`` piecewise-constant (or any) targets.
        tau: time constant of each stage, frames (> 0).
        stages: number of stages (2 = one critically damped second-order filter).

    Returns:
        ``(T, D)`` smoothed track, same dtype.

    Example:
        >>> y = smooth_track(np.r_[np.zeros(3), np.ones(60)][:, None], tau=3.0)
        >>> float(y[0, 0]), bool(np.all(np.diff(y[:, 0]) >= 0)), round(float(y[-1, 0]), 3)
        (0.0, True, 1.0)
    """
    if targets.ndim != 2 or not tau > 0:
        raise ValueError(f"smooth_track: targets must be (T, D) and tau > 0, got {targets.shape}, tau={tau}")
    a = 1.0 - math.exp(-1.0 / tau)
    y = np.array(targets, dtype=np.float64)
    for _ in range(stages):
        out = np.empty_like(y)
        state = y[0].copy()
        for t in range(len(y)):
            state += a * (y[t] - state)
            out[t] = state
        y = out
    return y.astype(targets.dtype, copy=False)


def _holds(rng: np.random.Generator, cfg: MotionConfig) -> np.ndarray:
    """``(T,)`` int: index of the keyframe target active at each frame (targets change every hold)."""
    lo, hi = (max(1, round(h * cfg.fps)) for h in cfg.hold_s)
    idx = np.empty(cfg.n_frames, dtype=np.int64)
    t, k = 0, 0
    while t < cfg.n_frames:
        n = int(rng.integers(lo, hi + 1))
        idx[t : t + n] = k
        t, k = t + n, k + 1
    return idx


# ------------------------------------------------------------------------------------------ keyframes
def _placement_key(rng: np.random.Generator, regime: str) -> np.ndarray:
    """One placement target: ``(6,)`` = midpoint of the hand centres (3) and left-minus-right offset (3), m."""
    mid = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.03), rng.uniform(0.52, 0.64)])
    u = rng.uniform
    if regime == "tzionas":
        dx = u(0.17, 0.30) if rng.random() < 0.7 else u(0.05, 0.12)
        off = [dx, u(-0.05, 0.05), u(-0.06, 0.06)]
    else:
        mode = rng.choice(3, p=[0.45, 0.25, 0.30])
        sign = 1.0 if rng.random() < 0.5 else -1.0
        if mode == 0:  # one hand in front of the other
            off = [u(-0.05, 0.05), u(-0.04, 0.04), sign * u(0.04, 0.10)]
        elif mode == 1:  # crossed: the left hand on the right hand's side
            off = [u(-0.10, -0.02), u(-0.05, 0.05), sign * u(0.03, 0.08)]
        else:  # side by side, touching
            off = [u(0.02, 0.08), u(-0.04, 0.04), u(-0.03, 0.03)]
    return np.concatenate([mid, off])


def _orientation_key(rng: np.random.Generator, p_back: float) -> np.ndarray:
    """One orientation target ``(yaw, pitch, roll)`` in radians about the camera's y, x, z axes."""
    yaw = rng.uniform(-45, 45) + (180.0 if rng.random() < p_back else 0.0)
    return np.array([yaw, rng.uniform(-30, 30), rng.uniform(-30, 30)]) * _DEG


# Right hand "palm to the camera, fingers up": canonical -x (fingers) -> camera -y, canonical -y (palm) -> -z,
# canonical +z (thumb) -> +x (towards the image centre for a right hand on the image's left).
_R0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_M = np.diag([-1.0, 1.0, 1.0])


def _rot(axis: int, a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    r = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., i, i], r[..., i, j], r[..., j, i], r[..., j, j] = c, -s, s, c
    return r


def _orientation_matrices(angles: np.ndarray, side: str) -> np.ndarray:
    """``(T, 3)`` (yaw, pitch, roll) -> ``(T, 3, 3)`` root rotations of one hand (left = mirrored right)."""
    r = _rot(2, angles[:, 2]) @ _rot(0, angles[:, 1]) @ _rot(1, angles[:, 0]) @ _R0
    return _M @ r @ _M if side == "left" else r


# ------------------------------------------------------------------------------------------ generation
@lru_cache(maxsize=4)
def _two_hand_model(source: str) -> Any:
    import torch

    from hands.models.two_hands import TwoHandModel

    return TwoHandModel(source, dtype=torch.float64)


def _free_poses(model: Any, betas: np.ndarray, n: int, seed: int) -> np.ndarray:
    """``n`` plausible articulations ``(n, 45)`` (right-hand axes) whose fingers keep 1 mm apart (sphere check).

    Candidates come from the built-in pose sampler, four per pose needed (about 70 % pass); the first ``n`` that
    pass are kept, topped up by the least-overlapping others if too few pass.
    """
    import torch

    from hands.models.builtin.pose import sample_poses
    from hands.models.two_hands import self_penetration

    cand = sample_poses(4 * n, seed=seed)
    b = torch.as_tensor(betas)[None]
    with torch.no_grad():
        out = model.right(betas=b.expand(len(cand), -1), pose=torch.as_tensor(cand))
        c, r = model.spheres[1](out, b)
        pen = self_penetration(model.spheres[1], c, r).numpy()
    ok = np.flatnonzero(pen <= -0.001)
    rest = np.setdiff1d(np.argsort(pen, kind="stable"), ok, assume_unique=True)
    return cand[np.sort(np.r_[ok[:n], rest[: max(0, n - len(ok))]])]


def _draw(cfg: MotionConfig, rng: np.random.Generator, model: Any) -> dict[str, np.ndarray]:
    """Smoothed tracks of one attempt (before repair)."""
    t, n_betas = cfg.n_frames, model.n_betas
    person = np.clip(cfg.shape_std * rng.standard_normal(n_betas), -cfg.shape_clip, cfg.shape_clip)
    betas = np.stack([person + cfg.side_shape_std * rng.standard_normal(n_betas) for _ in range(2)])
    betas = np.clip(betas, -cfg.shape_clip, cfg.shape_clip)
    aa_mirror = np.tile([1.0, -1.0, -1.0], 15)
    pose, angles = np.empty((t, 2, 45)), np.empty((t, 2, 3))
    for h in range(2):  # 0 = left, 1 = right
        idx = _holds(rng, cfg)
        keys = _free_poses(model, betas[h], int(idx[-1]) + 1, int(rng.integers(2**31)))
        pose[:, h] = smooth_track(keys[idx] * (aa_mirror if h == 0 else 1.0), cfg.tau_frames)
        idx = _holds(rng, cfg)
        keys = np.stack([_orientation_key(rng, cfg.p_back) for _ in range(int(idx[-1]) + 1)])
        angles[:, h] = smooth_track(keys[idx], cfg.tau_frames)
    idx = _holds(rng, cfg)
    keys = np.stack([_placement_key(rng, cfg.regime) for _ in range(int(idx[-1]) + 1)])
    placement = smooth_track(keys[idx], cfg.tau_frames)
    return {"betas": betas, "pose": pose, "angles": angles, "placement": placement}


def _normalised_spread(push: np.ndarray, sigma: float) -> np.ndarray:
    """Spread per-frame pushes ``(T, 3)`` (zero where none is needed) over neighbouring frames.

    ``num(t) = sum_s k(t - s) push(s)`` and ``den(t) = max(1, sum_s k(t - s) [push(s) != 0])`` with a peak-1
    Gaussian ``k``: inside a run of pushed frames each gets about their mean push, an isolated frame its own.
    """
    t = len(push)
    d = np.arange(t)[:, None] - np.arange(t)[None, :]
    k = np.exp(-0.5 * (d / sigma) ** 2)
    mask = np.any(push != 0, axis=1).astype(np.float64)
    return (k @ push) / np.maximum(1.0, k @ mask)[:, None]


def _pose_all(model: Any, tracks: dict[str, np.ndarray], offset: np.ndarray) -> tuple[Any, dict[str, np.ndarray]]:
    """Forward both hands for every frame; ``offset (T, 3)`` is the repair's extra left-minus-right offset."""
    import torch

    from hands.models.rotations import matrix_to_axis_angle

    t = len(offset)
    betas = torch.as_tensor(tracks["betas"])[None].expand(t, -1, -1)
    pose = torch.as_tensor(tracks["pose"])
    rot = np.stack([_orientation_matrices(tracks["angles"][:, h], side) for h, side in enumerate(("left", "right"))], 1)
    mid, off = tracks["placement"][:, :3], tracks["placement"][:, 3:] + offset
    centre = np.stack([mid + off / 2, mid - off / 2], axis=1)  # (T, 2, 3) hand centres, left then right
    transl = np.empty((t, 2, 3))
    for h, sph in enumerate(model.spheres):
        kp = sph.rest_keypoints(torch.as_tensor(tracks["betas"][h : h + 1])).numpy()[0]
        j0, c0 = kp[0], kp[_CENTRE_KP]
        # root rotation pivots about J0: centre = R (c0 - J0) + J0 + transl
        transl[:, h] = centre[:, h] - j0 - rot[:, h] @ (c0 - j0)
    orient = matrix_to_axis_angle(torch.as_tensor(rot))
    params = {"pose": pose, "global_orient": orient, "transl": torch.as_tensor(transl)}
    with torch.no_grad():
        out = model(betas=betas, **params)
    return out, {"betas": tracks["betas"], **{k: v.numpy() for k, v in params.items()}}


def _push_directions(model: Any, out: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: deepest overlap ``(T,)`` m and the unit push direction ``(T, 3)`` (right -> left)."""
    import torch

    from hands.models.two_hands import pairwise_penetration

    with torch.no_grad():
        c, r = model.collision_spheres(out)
        pen = pairwise_penetration(c[:, 0], r[:, 0], c[:, 1], r[:, 1])  # (T, Sl, Sr)
        d = c[:, 0, :, None] - c[:, 1, None, :]  # (T, Sl, Sr, 3) right sphere -> left sphere
        w = pen.clamp_min(0.0)
        n = (w[..., None] * d / d.norm(dim=-1, keepdim=True).clamp_min(1e-9)).sum(dim=(1, 2))
        fallback = out.keypoints[:, 0, _CENTRE_KP] - out.keypoints[:, 1, _CENTRE_KP]
        n = torch.where(n.norm(dim=-1, keepdim=True) > 1e-9, n, fallback)
        n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    return pen.flatten(1).amax(dim=1).numpy(), n.numpy()


def _consistent_directions(direction: np.ndarray, bad: np.ndarray, pen: np.ndarray, cfg: MotionConfig) -> np.ndarray:
    """Unit push directions ``(T, 3)`` that change slowly from frame to frame.

    The raw per-frame directions are weighted by the image-plane weight, then by the overlap depth, averaged over
    neighbouring frames (Gaussian, ``2 x repair_sigma_frames``) and renormalised; within a run of overlapping
    frames a direction that turns by more than 90 deg from the previous frame's is flipped, so that neighbouring
    pushes never cancel in :func:`_normalised_spread` (deeply interlocked hands are then pushed through to the
    side the run started on).
    """
    lat = cfg.lateral_push_weight
    d = direction * np.array([lat, lat, 1.0])
    d /= np.linalg.norm(d, axis=1, keepdims=True).clip(1e-9)
    t = np.arange(len(d))
    k = np.exp(-0.5 * ((t[:, None] - t[None, :]) / (2.0 * cfg.repair_sigma_frames)) ** 2)
    w = np.where(bad, pen, 0.0)
    smooth = k @ (w[:, None] * d)
    norm = np.linalg.norm(smooth, axis=1, keepdims=True)
    d = np.where(norm > 1e-9, smooth / norm.clip(1e-12), d)
    prev = None
    for i in range(len(d)):
        if not bad[i]:
            prev = None if i == 0 or not bad[i - 1] else prev
            continue
        if prev is not None and d[i] @ prev < 0:
            d[i] = -d[i]
        prev = d[i]
    return d


def _in_view(camera: PinholeCamera, vertices: np.ndarray, margin: float) -> bool:
    if np.any(vertices[..., 2] < 0.1):
        return False
    uv = camera.project(vertices)
    lo, hi = margin, np.array([camera.width - 1 - margin, camera.height - 1 - margin])
    return bool(np.all(uv >= lo) and np.all(uv <= hi))


def generate_motion(
    seed: int, config: MotionConfig | None = None, camera: PinholeCamera | None = None
) -> TwoHandMotion:
    """Generate one two-hand motion sequence (deterministic in ``(config, camera, seed)``).

    Args:
        seed: non-negative integer seed.
        config: the :class:`MotionConfig` (default: ``rgb2hands``, 60 frames).
        camera: the fixed camera (default: :func:`default_camera`).

    Returns:
        :class:`TwoHandMotion` whose every frame passes the sphere check and is in view.

    Raises:
        HandsError: bad seed, or no acceptable sequence in ``max_attempts`` draws.
    """
    cfg = config or MotionConfig()
    camera = camera or default_camera()
    if not (isinstance(seed, int | np.integer) and seed >= 0):
        raise HandsError(f"motion: seed must be a non-negative integer, got {seed!r}")
    model = _two_hand_model(cfg.hand_model)
    why = ""
    for attempt in range(cfg.max_attempts):
        rng = np.random.default_rng([int(seed), REGIMES.index(cfg.regime), attempt])
        tracks = _draw(cfg, rng, model)
        offset = np.zeros((cfg.n_frames, 3))
        repaired = np.zeros(cfg.n_frames, dtype=bool)
        for n_pass in range(cfg.max_repair_passes + 1):
            out, params = _pose_all(model, tracks, offset)
            pen, direction = _push_directions(model, out)
            bad = pen > 0
            if not bad.any() or n_pass == cfg.max_repair_passes:
                break
            repaired |= bad
            direction = _consistent_directions(direction, bad, pen, cfg)
            push = np.where(bad[:, None], (cfg.push_gain * pen + cfg.margin_m)[:, None] * direction, 0.0)
            offset = offset + _normalised_spread(push, cfg.repair_sigma_frames)
        vertices = out.vertices.numpy()
        if bad.any():
            why = f"{int(bad.sum())} frame(s) still interpenetrate after {cfg.max_repair_passes} repair passes"
            continue
        if not _in_view(camera, vertices, cfg.view_margin_px):
            why = "a hand leaves the camera's view"
            continue
        return TwoHandMotion(
            seed=int(seed),
            config=cfg,
            camera=camera,
            betas=params["betas"],
            pose=params["pose"],
            global_orient=params["global_orient"],
            transl=params["transl"],
            vertices=vertices,
            keypoints=out.keypoints.numpy(),
            penetration=pen,
            self_penetration=model.self_penetration(out).numpy(),
            attempts=attempt + 1,
            repair_passes=n_pass,
            repaired_frames=repaired,
        )
    raise HandsError(f"motion: no acceptable sequence for seed {seed} in {cfg.max_attempts} attempts ({why})")


def generate_motions(
    n: int, seed: int, config: MotionConfig | None = None, camera: PinholeCamera | None = None
) -> list[TwoHandMotion]:
    """``n`` sequences from seeds ``seed * 100003 + i`` (a data set of sequences, deterministic in ``seed``)."""
    return [generate_motion(seed * 100003 + i, config, camera) for i in range(n)]


# ------------------------------------------------------------------------------------------ overlap (Fig. 5.6)
def hand_boxes(uv: np.ndarray) -> np.ndarray:
    """Tight 2-D bounding boxes of point sets.

    Args:
        uv: ``(..., N, 2)`` pixel coordinates.

    Returns:
        ``(..., 4)`` boxes ``(u_min, v_min, u_max, v_max)``, pixels.
    """
    if uv.ndim < 2 or uv.shape[-1] != 2:
        raise ValueError(f"hand_boxes: uv must be (..., N, 2), got {uv.shape}")
    return np.concatenate([uv.min(axis=-2), uv.max(axis=-2)], axis=-1)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union of boxes ``(..., 4)`` ``(u_min, v_min, u_max, v_max)`` -> ``(...)`` in [0, 1].

    Example:
        >>> float(box_iou(np.array([0.0, 0, 2, 2]), np.array([1.0, 0, 3, 2])))
        0.3333333333333333
    """
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area = lambda x: (x[..., 2] - x[..., 0]) * (x[..., 3] - x[..., 1])  # noqa: E731
    union = area(a) + area(b) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def left_right_iou(motion: TwoHandMotion, points: str = "vertices") -> np.ndarray:
    """Per-frame IoU of the left and right hands' projected 2-D bounding boxes (the overlap of thesis Fig. 5.6).

    Args:
        motion: the sequence.
        points: ``"vertices"`` (box of the whole projected mesh, i.e. of the silhouette as if unoccluded) or
            ``"keypoints"`` (box of the 21 keypoints, as an annotation-based box would be).

    Returns:
        ``(T,)`` IoU in [0, 1].
    """
    if points not in ("vertices", "keypoints"):
        raise ValueError(f"left_right_iou: points must be 'vertices' or 'keypoints', got {points!r}")
    boxes = hand_boxes(motion.project(getattr(motion, points)))  # (T, 2, 4)
    return box_iou(boxes[:, 0], boxes[:, 1])


def iou_exceedance(ious: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Fig. 5.6's curve: the fraction of frames whose IoU is greater than each threshold.

    Args:
        ious: ``(N,)`` per-frame IoUs.
        thresholds: ``(M,)``.

    Returns:
        ``(M,)`` fractions in [0, 1] (multiply by 100 for the thesis's percentages).
    """
    ious = np.asarray(ious, dtype=np.float64).ravel()
    if ious.size == 0:
        raise ValueError("iou_exceedance: no IoUs given")
    return (ious[None, :] > np.asarray(thresholds, dtype=np.float64).ravel()[:, None]).mean(axis=1)
