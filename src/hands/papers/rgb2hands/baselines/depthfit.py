"""Depth-based two-hand fitting: the stand-in for the depth methods of Table 5.2 (thesis 5.6.3).

The thesis compares its RGB tracker with two depth-based two-hand trackers, Tzionas et al. (2016, offline,
4960 ms/frame, the lowest 2-D error on TZIONAS) and Mueller et al. (2019, real-time, 33 ms/frame). Neither can
be rerun here, so both are stood in for by one model fit to the frames' depth image (``TwoHandFrames.depth``,
metres, 0 = no measurement) with the project's batched Levenberg-Marquardt (:func:`hands.fitting.solve`). The
two variants use the SAME energy; only the budget differs (:data:`DEPTHFIT_DEFAULTS`):

* ``"realtime"`` — **Depth fit, real-time (Mueller et al. style)**: per frame 10 LM iterations warm-started from
  the previous frame's result.
* ``"offline"`` — **Depth fit, offline (Tzionas et al. style)**: per frame 50 LM iterations from each of 8 starts
  (the previous frame's result and 7 perturbations of it; for a hand that is (re)initialised, 7 orientation
  hypotheses around "facing the camera": yaw +-60 deg, pitch and roll +-35 deg, a quarter of them turned to show the
  back of the hand); for each hand the start whose final energy (that hand's residual rows) is lowest is kept
  (all starts in one LM batch). 50 x 8 rather than e.g. 150 x 4: on the 64 px test frames the LM has converged
  after ~40 iterations (100 iterations gave the same energies), and from the centroid start more starts find lower
  minima (3 TZIONAS-like frames: 12 starts x 30 iterations gave a mean keypoint error of 6.5-9.5 mm on 4 of 6
  hands against 7.5-38.6 mm from one start).

Their runtime is measured (wall clock of everything done for a frame: data preparation, the solve, the choice of
the restart), never copied from the thesis.

Parameters (per frame, per hand ``h``; left then right, :data:`hands.models.two_hands.SIDES`): ``x_h = (betas (K),
pose (45), global_orient (3), transl (3))`` as :class:`~hands.models.two_hands.TwoHandModel` takes them, ``2 (K +
51)`` per frame (122 for the built-in model); the parameter layout of :func:`pack_params`.

Energy ``E(x) = 1/2 sum r_i^2`` (the LM's cost; each term's residuals are scaled by ``sqrt(weight / count)``, so a
weight multiplies the term's MEAN squared residual and does not depend on the image size or on the subsampling):

1. **Data-to-model** (``w_d2m_plane``, ``w_d2m_point``; mm). The depth pixels of hand ``h`` (the pixels whose
   segmentation is ``h + 1`` and whose depth is > 0) are back-projected to camera-frame points
   (:func:`hands.models.camera.depth_to_points`) and subsampled to ``n_points`` per hand (evenly over the
   row-major pixel order; repeated cyclically when a hand has fewer). Each point ``p`` is matched to the closest
   face centroid ``c`` of that hand's current mesh (``torch.cdist`` on the detached centroids, re-found at every
   residual evaluation, i.e. every LM iteration, as in ICP); the residuals are the point-to-plane distance
   ``n . (p - c)`` to that face's plane (unit face normal ``n``: ~0 for points on the surface, the main term) and,
   with a small weight, the point-to-point offset ``p - c`` (3 residuals; it stops the mesh from sliding along its
   planes, and it is not exactly 0 at the truth: the centroids are ~5 mm apart). Face centroids stand in for
   "closest surface point": the closest point on a triangle is not smooth in the parameters and costs more.
2. **Model-to-data depth** (``w_m2d_depth``; mm). Every ``face_stride``-th face centroid of hand ``h`` that faces
   the camera (outward normal . centroid < 0) is projected with ``K`` and the measured depth ``D`` is read
   bilinearly there. Where all 4 surrounding pixels are measured pixels of hand ``h`` and their depths span less
   than ``edge_m`` (1 cm; across a depth edge, e.g. a finger over the palm, the bilinear depth is meaningless at
   ~8 mm pixels) the residual is ``z - D`` (the model's depth vs the measured one), dropped (0) when
   ``|z - D| > tau_occ_m`` (a front-facing part hidden by another part of the same hand); where all 4 are pixels of
   the other hand it is the free-space violation ``max(0, D - z - free_space_tol_m)`` (a model in front of the
   surface the camera sees; behind it, it is merely occluded); elsewhere (edges, background) 0: the silhouette term
   handles the background. Two-sided only on smooth own-hand depth: so the term is ~0 at the truth even at 64 px.
3. **Silhouette** (``w_sil``; pixels). Every ``vertex_stride``-th vertex of hand ``h`` is projected; its residual
   is ``max(0, DT_h(u, v) + d_out - sil_margin_px)`` where ``DT_h`` is the Euclidean distance transform (pixels) to
   the pixels of hand ``h``, set to 0 on the other hand's pixels (an occluded vertex of ``h`` lies behind them;
   the occlusion-aware silhouette of thesis 5.5), sampled bilinearly at the projection clamped into the image,
   and ``d_out`` the L1 distance of the projection outside the image. The margin (0.7 px) absorbs the sub-pixel
   offset of the true silhouette vertices from the nearest hand pixel centre, so the term is 0 at the truth.
4. **Priors**, the same kinds as the RGB fitter's Omega_0 / Omega_overlap (thesis Eq. 5.10-5.11): shape Tikhonov
   ``w_shape |beta|^2``; the pose prior on the articulation's deviation ``d = theta - theta_mean`` from the
   model's mean articulation (``hands_mean``), soft-thresholded (``max(0, |d| - pose_threshold) d / |d|``:
   continuous at the threshold, unlike the thesis's hard ``1_{>t}``; poses near the mean are not penalised);
   left/right shape symmetry ``w_sym |beta_l - beta_r|^2``; temporal smoothness towards the previous frame's
   result (``w_temporal_*`` on betas, articulation, global orientation (rad) and translation (mm)), for a hand
   that was tracked in the previous frame; left/right collision: for every collision sphere of each hand
   (:meth:`TwoHandModel.collision_spheres`, radii fixed at the start of each frame's solve) its deepest
   penetration into the other hand's spheres, ``max_j max(0, r_i + r_j - |c_i - c_j|)`` in mm (``w_collision``).

Which hand a depth pixel belongs to: the methods the thesis compares segment the hands themselves (Tzionas et al.
fit to the whole depth map with a skin/hand segmentation, Mueller et al. predict a per-pixel left/right
segmentation with a CNN); here the fit is given the frames' ground-truth segmentation ``seg``, an advantage over
the RGB method, which predicts its own (:data:`NOTE`).

Initialisation (no ground-truth pose is ever used): a sequence's first frame, and any frame where a hand was not
tracked in the previous frame (it had fewer than ``min_points`` depth pixels), starts that hand at the mean pose
(``betas = 0``, the model's mean articulation) with the mean orientation facing the camera (palm to the camera,
fingers up: the orientation of the motion generator at zero yaw/pitch/roll, :mod:`hands.data.motion`), translated
so that the centroid of its mesh lies ``depth_offset_m`` (1 cm, about half a hand's thickness: the camera sees the
front surface) behind the centroid of its segmented point cloud. A hand without any depth pixels keeps its previous
estimate (its data terms are off), or on a sequence's first frame is placed 15 cm to its side of the other hand's
start (x > 0 for the left hand, the camera faces the person), else at (+-0.1, 0, 0.5) m.

Jacobian (forward mode, :func:`hands.fitting.solve`): every residual row belongs to one hand and is
differentiated with respect to that hand's parameters only, so the Jacobian is block diagonal and one tangent per
parameter pair (61 colours for 122 parameters, ``jac_sparsity``) gives it. To make that exact for the rows, the
few quantities that are held in the Jacobian (their values are always the current ones, so the energy and the
LM's acceptance test are exact; only the step is Gauss-Newton-like): the face normals of the point-to-plane and the
front-facing test (as in point-to-plane ICP), the closest faces and the deepest collision partner (piecewise
constant anyway), the other hand's sphere centres in a collision row and the other hand's shape in a symmetry row
(each hand gets its half of the symmetry term and its own spheres' penetrations, so both hands are pushed), and the
sphere radii (from the shape at the start of each frame's solve).

Batching: frames of the same time index of all sequences are solved together (one batch, times the restarts);
``runtime_ms`` of a frame is the time of its batch divided by the frames in it. The module imports torch lazily
(the CLI can import it cheaply).

Measured (64 px, float32, 2 shared CPU cores under load, ``nice -n 19``; ``benchmarks/bench_rgb2hands_depthfit.py``):
real-time ~1.4 s/frame CPU (2.5-3.4 s wall), offline ~20 s/frame CPU (30-60 s wall), offline / real-time 12-17x
in the same run. The forward-mode Jacobian dominates (~55 ms CPU per frame and iteration, a third of it the LBS
tangents of the two meshes), so neither variant is real-time here. From the centroid start a local LM lands in
local minima: first frames of 4 TZIONAS-like sequences, mean keypoint error real-time 32.5 mm / 2.97 px, offline
23.6 mm / 2.2 px (lower energy on every frame; the energy at the truth is lower still, ~0.3-0.6 vs 1.7-7).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hands.papers.rgb2hands.config import DEPTH as _DEPTH

if TYPE_CHECKING:
    from hands.models.two_hands import TwoHandModel
    from hands.papers.rgb2hands.frames import TwoHandFrames

__all__ = [
    "DEPTHFIT_DEFAULTS",
    "METHOD_NAMES",
    "NOTE",
    "VARIANTS",
    "DepthFitResult",
    "DepthTrack",
    "depth_energy",
    "fit_depth_sequences",
    "initial_params",
    "pack_params",
    "track_depth",
    "unpack_params",
]

VARIANTS = ("realtime", "offline")
METHOD_NAMES = {
    "realtime": "Depth fit, real-time (Mueller et al. style)",
    "offline": "Depth fit, offline (Tzionas et al. style)",
}
NOTE = (
    "The depth-fit baselines are given the ground-truth left/right segmentation of the depth image; the depth "
    "methods they stand for segment the hands themselves, and the RGB method predicts its own segmentation."
)

DEPTHFIT_DEFAULTS: dict[str, Any] = _DEPTH  # its one home: hands.papers.rgb2hands.config (torch-free)

# Right hand "palm to the camera, fingers up" (hands.data.motion at zero yaw/pitch/roll); left = M R M.
_R0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_MIRROR = np.diag([-1.0, 1.0, 1.0])
_TERMS = ("d2m", "m2d_depth", "sil", "shape", "pose", "sym", "temporal", "collision")


@dataclass
class DepthFitResult:
    """What a depth-fit baseline gives for ``N`` frames (the fields of the baselines' ``MethodResult``).

    Attributes:
        keypoints3d: ``(N, 2, 21, 3)`` float64 metres, camera frame, left then right.
        keypoints2d: ``(N, 2, 21, 2)`` float64 pixels, their projections with ``frames.K``.
        missed: ``(N,)`` bool, always False (the fit gives an estimate for every frame).
        runtime_ms: ``(N,)`` float64 measured wall time per frame, milliseconds.
    """

    keypoints3d: np.ndarray
    keypoints2d: np.ndarray
    missed: np.ndarray
    runtime_ms: np.ndarray


@dataclass
class DepthTrack:
    """The full output of :func:`track_depth` for ``N`` frames.

    Attributes:
        params: ``(N, 2, K + 51)`` float64 fitted parameters (:func:`pack_params` layout).
        keypoints3d: ``(N, 2, 21, 3)`` metres.
        keypoints2d: ``(N, 2, 21, 2)`` pixels.
        energy: ``(N,)`` final energy of each frame (the kept start's LM cost).
        runtime_ms: ``(N,)`` milliseconds.
        tracked: ``(N, 2)`` bool, the hand had >= ``min_points`` depth pixels (its data terms were on).
    """

    params: np.ndarray
    keypoints3d: np.ndarray
    keypoints2d: np.ndarray
    energy: np.ndarray
    runtime_ms: np.ndarray
    tracked: np.ndarray

    def result(self) -> DepthFitResult:
        n = self.params.shape[0]
        return DepthFitResult(self.keypoints3d, self.keypoints2d, np.zeros(n, dtype=bool), self.runtime_ms)


# ------------------------------------------------------------------------------------------ parameters
def pack_params(betas: np.ndarray, pose: np.ndarray, global_orient: np.ndarray, transl: np.ndarray) -> np.ndarray:
    """``(..., 2, K)``, ``(..., 2, 45)``, ``(..., 2, 3)``, ``(..., 2, 3)`` -> ``(..., 2, K + 51)`` float64."""
    parts = [np.asarray(a, dtype=np.float64) for a in (betas, pose, global_orient, transl)]
    return np.concatenate(parts, axis=-1)


def unpack_params(params: Any, n_betas: int) -> tuple[Any, Any, Any, Any]:
    """Inverse of :func:`pack_params` (numpy or torch): ``betas, pose, global_orient, transl``."""
    k = n_betas
    return params[..., :k], params[..., k : k + 45], params[..., k + 45 : k + 48], params[..., k + 48 : k + 51]


def resolve_config(config: dict | None) -> dict[str, Any]:
    """:data:`DEPTHFIT_DEFAULTS` overridden by ``config`` (nested dicts merged); unknown keys are a ValueError."""
    cfg = copy.deepcopy(DEPTHFIT_DEFAULTS)
    for key, value in (config or {}).items():
        if key not in cfg:
            raise ValueError(f"depthfit: unknown config key {key!r} (known: {', '.join(sorted(cfg))})")
        if isinstance(cfg[key], dict):
            if not isinstance(value, dict) or set(value) - set(cfg[key]):
                raise ValueError(f"depthfit: config {key!r} must be a dict with keys from {sorted(cfg[key])}")
            cfg[key].update(value)
        else:
            cfg[key] = value
    for v in VARIANTS:
        if int(cfg["iterations"][v]) < 0 or int(cfg["restarts"][v]) < 1:
            raise ValueError(
                f"depthfit: need iterations >= 0 and restarts >= 1, got {cfg['iterations']}, {cfg['restarts']}"
            )
    if int(cfg["n_points"]) < 1 or int(cfg["face_stride"]) < 1 or int(cfg["vertex_stride"]) < 1:
        raise ValueError("depthfit: n_points, face_stride and vertex_stride must be >= 1")
    return cfg


# ------------------------------------------------------------------------------------------ per-frame data
@dataclass
class _FrameData:
    """Torch tensors of ``B`` frames (one problem each), see :func:`_prepare`."""

    points: Any  # (B, 2, Np, 3) metres
    has_data: Any  # (B, 2) float 0/1
    depth: Any  # (B, H, W) metres
    label: Any  # (B, H, W) long seg, 0 where there is no depth measurement
    dt: Any  # (B, 2, H, W) pixels
    K: Any  # (B, 3, 3)
    prev: Any  # (B, 2, K + 51) previous result (temporal term)
    has_prev: Any  # (B, 2) float 0/1
    radii: Any  # (B, 2, S) collision sphere radii

    def repeat(self, r: int) -> _FrameData:
        return _FrameData(*(t.repeat_interleave(r, 0) for t in self.__dict__.values()))


def _hand_points(depth: np.ndarray, seg: np.ndarray, k: np.ndarray, n_points: int) -> tuple[list, list]:
    """Per hand: all segmented points ``(n_h, 3)`` and the ``(n_points, 3)`` subsample (None if no pixel)."""
    from hands.models.camera import depth_to_points

    full, sub = [], []
    for h in range(2):
        d = np.where(seg == h + 1, depth, 0.0).astype(np.float64)
        pts = depth_to_points(d, k)
        full.append(pts)
        if len(pts) == 0:
            sub.append(None)
            continue
        idx = np.linspace(0, len(pts) - 1, n_points).round().astype(np.int64) if len(pts) >= n_points else None
        sub.append(pts[idx] if idx is not None else np.resize(pts, (n_points, 3)))
    return full, sub


def _distance_maps(seg: np.ndarray) -> np.ndarray:
    """``(2, H, W)`` distance (pixels) to each hand's pixels, 0 on both hands' pixels (occlusion-aware)."""
    from scipy.ndimage import distance_transform_edt

    out = np.zeros((2,) + seg.shape)
    for h in range(2):
        own = seg == h + 1
        if own.any():
            out[h] = distance_transform_edt(~own)
        else:
            out[h] = 0.0  # no pixel of this hand: its data terms are off anyway
        out[h][seg == 2 - h] = 0.0
    return out


class _Energy:
    """The depth-fit energy of ``B`` frames as an LM residual function ``x (B, 2 (K + 51)) -> r (B, R)``."""

    def __init__(self, model: TwoHandModel, cfg: dict[str, Any], data: _FrameData):
        import torch

        self.model, self.cfg, self.data = model, cfg, data
        self.k = model.n_betas
        self.dt = model.right.v_template.dtype
        self.faces = [model.left.faces, model.right.faces]
        self.fsub = [torch.arange(0, f.shape[0], int(cfg["face_stride"])) for f in self.faces]
        self.vsub = torch.arange(0, model.right.n_vertices, int(cfg["vertex_stride"]))
        self.sign = [_outward_sign(hand) for hand in model.hands]
        means = [
            hand.hands_mean if hand.hands_mean is not None else torch.zeros(45, dtype=self.dt) for hand in model.hands
        ]
        self.pose_mean = torch.stack(means)  # (2, 45)
        self.weights = {t: 1.0 for t in _TERMS}

    def terms(self, x: Any) -> dict[str, Any]:
        """``{term: (B, R_term) residuals}`` at ``x (B, P)`` (already scaled by sqrt(weight / count))."""
        import torch

        cfg, d, m = self.cfg, self.data, self.model
        b = x.shape[0]
        xh = x.reshape(b, 2, -1)
        betas, pose, go, tr = unpack_params(xh, self.k)
        out = m(betas=betas, pose=pose, global_orient=go, transl=tr)
        h_img, w_img = d.depth.shape[1:]
        res: dict[str, list] = {t: [] for t in _TERMS}

        def add(term: str, hand: int, r: Any) -> None:
            res[term].append((hand, r))

        for h in range(2):
            v = out.vertices[:, h]
            faces = self.faces[h]
            # face centroids and unit outward normals of the current mesh, held fixed in the Jacobian
            tri = v.detach()[:, faces]  # (B, F, 3, 3)
            cen_d = tri.mean(2)
            nrm = torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]) * self.sign[h]
            nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            on = d.has_data[:, h : h + 1]
            # 1. data-to-model: each point to its closest face centroid (plane + point), mm
            p = d.points[:, h]
            idx = torch.cdist(p, cen_d).argmin(-1)  # (B, Np), re-found at every evaluation
            cs = _face_centroids(v, faces[idx])
            ns = torch.gather(nrm, 1, idx[..., None].expand(-1, -1, 3))
            off = (p - cs) * 1000.0
            n_p = p.shape[1]
            add("d2m", h, ((off * ns).sum(-1) * on) * (cfg["w_d2m_plane"] / (2 * n_p)) ** 0.5)
            add("d2m", h, (off * on[..., None]).flatten(1) * (cfg["w_d2m_point"] / (2 * n_p)) ** 0.5)
            # 2. model-to-data depth on front-facing face centroids, mm
            fs = self.fsub[h]
            cf, nf = _face_centroids(v, faces[fs][None].expand(v.shape[0], -1, -1)), nrm[:, fs]
            front = (nf * cen_d[:, fs]).sum(-1) < 0
            uv = _project(cf, d.K)
            own4, other4 = _corners_all(d.label, uv, h + 1), _corners_all(d.label, uv, 2 - h)
            a, b_, c, e, fu, fv = _corners(d.depth, uv)
            dep = (1 - fu) * (1 - fv) * a + fu * (1 - fv) * b_ + (1 - fu) * fv * c + fu * fv * e
            span = torch.maximum(torch.maximum(a, b_), torch.maximum(c, e)) - torch.minimum(
                torch.minimum(a, b_), torch.minimum(c, e)
            )
            diff = (cf[..., 2] - dep) * 1000.0
            smooth = span < cfg["edge_m"]
            own = front & own4 & smooth & (diff.abs() < 1000.0 * cfg["tau_occ_m"])
            other = front & other4
            free = torch.relu(-diff - 1000.0 * cfg["free_space_tol_m"])
            r = torch.where(own, diff, torch.where(other, free, torch.zeros_like(diff)))
            add("m2d_depth", h, r * on * (cfg["w_m2d_depth"] / (2 * cf.shape[1])) ** 0.5)
            # 3. silhouette: every vertex onto the hand's pixels (occlusion-aware distance transform), px
            vs = v[:, self.vsub]
            uv = _project(vs, d.K)
            lim = uv.new_tensor([w_img - 1, h_img - 1])
            uvc = torch.minimum(torch.maximum(uv, torch.zeros_like(uv)), lim)
            outside = (uv - uvc).abs().sum(-1)
            r = torch.relu(_bilinear(d.dt[:, h], uvc) + outside - cfg["sil_margin_px"])
            add("sil", h, r * on * (cfg["w_sil"] / (2 * vs.shape[1])) ** 0.5)
            # 4. priors
            add("shape", h, betas[:, h] * cfg["w_shape"] ** 0.5)
            dev = pose[:, h] - self.pose_mean[h]
            nd = ((dev * dev).sum(-1, keepdim=True) + 1e-12).sqrt()
            add("pose", h, torch.relu(nd - cfg["pose_threshold"]) * dev / nd * cfg["w_pose"] ** 0.5)
            pb, pp, pg, pt = unpack_params(d.prev[:, h], self.k)
            on_t = d.has_prev[:, h : h + 1]
            add("temporal", h, (betas[:, h] - pb) * on_t * cfg["w_temporal_shape"] ** 0.5)
            add("temporal", h, (pose[:, h] - pp) * on_t * cfg["w_temporal_pose"] ** 0.5)
            add("temporal", h, (go[:, h] - pg) * on_t * cfg["w_temporal_global"] ** 0.5)
            add("temporal", h, (tr[:, h] - pt) * 1000.0 * on_t * cfg["w_temporal_transl"] ** 0.5)
            # left/right shape symmetry, one half per hand (the other hand's shape held in the Jacobian)
            add("sym", h, (betas[:, h] - betas[:, 1 - h].detach()) * (cfg["w_sym"] / 2) ** 0.5)
        # collision: each sphere's deepest penetration into the other hand's spheres, mm
        cen_s = [_sphere_centres(m.spheres[h], out.hands[h], betas[:, h]) for h in range(2)]
        wc = cfg["w_collision"] ** 0.5
        for h in range(2):  # each sphere of hand h against the other hand's (held in the Jacobian)
            other = cen_s[1 - h].detach()
            with torch.no_grad():  # its deepest partner: argmax_j (r_i + r_j - |c_i - c_j|)
                j = (d.radii[:, 1 - h, None, :] - torch.cdist(cen_s[h].detach(), other)).argmax(2)  # (B, S)
            cj = torch.gather(other, 1, j[..., None].expand(-1, -1, 3))
            gap = ((cen_s[h] - cj) ** 2).sum(-1).clamp_min(1e-18).sqrt()
            pen = torch.relu(d.radii[:, h] + torch.gather(d.radii[:, 1 - h], 1, j) - gap) * 1000.0  # (B, S)
            add("collision", h, pen * wc)
        self.owners = [(t, h, r.shape[1]) for t in _TERMS for h, r in res[t]]
        return {t: torch.cat([r for _, r in v], 1) * self.weights[t] ** 0.5 for t, v in res.items()}

    def sparsity(self, p_hand: int) -> Any:
        """``(R, 2 p_hand)`` bool Jacobian pattern: the rows of hand ``h`` depend on its own parameters only."""
        import torch

        rows = [torch.zeros(n, 2 * p_hand, dtype=torch.bool) for _, _, n in self.owners]
        for r, (_, h, _) in zip(rows, self.owners, strict=True):
            r[:, h * p_hand : (h + 1) * p_hand] = True
        return torch.cat(rows, 0)

    def __call__(self, x: Any) -> Any:
        import torch

        return torch.cat(list(self.terms(x).values()), 1)


def _outward_sign(hand: Any) -> float:
    """+1 if ``cross(v1 - v0, v2 - v0)`` of the hand's faces points outwards (rest pose), else -1."""
    v = hand.v_template
    tri = v[hand.faces]
    n = __import__("torch").linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out = ((tri.mean(1) - v.mean(0)) * n).sum(-1)
    return 1.0 if float((out > 0).float().mean()) > 0.5 else -1.0


def _face_centroids(v: Any, faces: Any) -> Any:
    """Centroids ``(B, N, 3)`` of the faces ``(B, N, 3)`` (vertex indices) of ``v (B, V, 3)``."""
    import torch

    b, n = faces.shape[:2]
    g = torch.gather(v, 1, faces.reshape(b, -1, 1).expand(-1, -1, 3))
    return g.reshape(b, n, 3, 3).mean(2)


def _sphere_centres(spheres: Any, hand_out: Any, betas: Any) -> Any:
    """Posed collision sphere centres ``(B, S, 3)`` (as :class:`BoneSpheres`, without recomputing the radii)."""
    import torch

    c = spheres.rest_centers(betas)
    a = hand_out.transforms[:, spheres.joints]
    return torch.einsum("bsij,bsj->bsi", a[..., :3, :3], c) + a[..., :3, 3]


def _project(p: Any, k: Any) -> Any:
    """``(B, N, 3)`` metres, ``K (B, 3, 3)`` -> ``(B, N, 2)`` pixels (the camera module's convention)."""
    z = p[..., 2].clamp_min(1e-6)
    u = (k[:, None, 0, 0] * p[..., 0] + k[:, None, 0, 1] * p[..., 1]) / z + k[:, None, 0, 2]
    v = k[:, None, 1, 1] * p[..., 1] / z + k[:, None, 1, 2]
    return __import__("torch").stack([u, v], -1)


def _flat_index(img: Any, col: Any, row: Any) -> Any:
    return row * img.shape[2] + col


def _corners(img: Any, uv: Any) -> tuple[Any, Any, Any, Any, Any, Any]:
    import torch

    h, w = img.shape[1:]
    u = uv[..., 0].clamp(0, w - 1)
    v = uv[..., 1].clamp(0, h - 1)
    u0 = torch.floor(u.detach()).clamp(0, max(w - 2, 0)).long()
    v0 = torch.floor(v.detach()).clamp(0, max(h - 2, 0)).long()
    u1, v1 = (u0 + 1).clamp(max=w - 1), (v0 + 1).clamp(max=h - 1)
    flat = img.flatten(1)
    g = [torch.gather(flat, 1, _flat_index(img, a, b)) for a, b in ((u0, v0), (u1, v0), (u0, v1), (u1, v1))]
    return (*g, u - u0.to(u.dtype), v - v0.to(v.dtype))


def _bilinear(img: Any, uv: Any) -> Any:
    """Bilinear ``img (B, H, W)`` at ``uv (B, N, 2)`` (clamped into the image), differentiable in ``uv``."""
    a, b, c, d, fu, fv = _corners(img, uv)
    return (1 - fu) * (1 - fv) * a + fu * (1 - fv) * b + (1 - fu) * fv * c + fu * fv * d


def _corners_all(label: Any, uv: Any, value: int) -> Any:
    """``(B, N)`` bool: all 4 pixels around ``uv`` have label ``value``."""
    a, b, c, d, _, _ = _corners(label, uv)
    return (a == value) & (b == value) & (c == value) & (d == value)


# ------------------------------------------------------------------------------------------ initialisation
def initial_params(frames: TwoHandFrames, index: int, model: TwoHandModel, config: dict | None = None) -> np.ndarray:
    """The start of a hand without a previous estimate: ``(2, K + 51)`` float64 (module docstring).

    Mean shape and articulation, the mean orientation facing the camera, the mesh centroid ``depth_offset_m``
    behind the centroid of the hand's segmented depth points. Uses only ``depth``, ``seg`` and ``K`` of frame
    ``index``.
    """
    cfg = resolve_config(config)
    full, _ = _hand_points(frames.depth[index], frames.seg[index], frames.K[index], 1)
    return _init_from_points(full, model, cfg, np.full(2, True))


def _camera_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """``R_z(roll) R_x(pitch) R_y(yaw)`` about the camera axes (radians), as the motion generator composes them."""

    def rot(axis: int, a: float) -> np.ndarray:
        c, s_ = np.cos(a), np.sin(a)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        r = np.eye(3)
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s_, s_, c
        return r

    return rot(2, roll) @ rot(0, pitch) @ rot(1, yaw)


def _orientation_hypotheses(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 2, 3)`` (yaw, pitch, roll) offsets per hand for the restarts of a (re)initialised hand, radians."""
    deg = np.pi / 180.0
    yaw = rng.uniform(-60, 60, (n, 2)) + 180.0 * (rng.random((n, 2)) < 0.25)
    return np.stack([yaw, rng.uniform(-35, 35, (n, 2)), rng.uniform(-35, 35, (n, 2))], -1) * deg


def _init_from_points(
    full: list, model: Any, cfg: dict, want: np.ndarray, angles: np.ndarray | None = None
) -> np.ndarray:
    import torch

    from hands.models.rotations import matrix_to_axis_angle

    k = model.n_betas
    dt = model.right.v_template.dtype
    out = np.zeros((2, k + 51))
    extra = [np.eye(3), np.eye(3)] if angles is None else [_camera_rotation(*angles[h]) for h in range(2)]
    rot = [_MIRROR @ extra[0] @ _R0 @ _MIRROR, extra[1] @ _R0]
    for h in range(2):
        hand = model.hands[h]
        mean = np.zeros(45) if hand.hands_mean is None else hand.hands_mean.double().numpy()
        go = matrix_to_axis_angle(torch.as_tensor(rot[h], dtype=torch.float64)).numpy()
        with torch.no_grad():
            v = hand(
                pose=torch.as_tensor(mean, dtype=dt)[None], global_orient=torch.as_tensor(go, dtype=dt)[None]
            ).vertices[0]
        out[h, k : k + 45], out[h, k + 45 : k + 48] = mean, go
        out[h, k + 48 :] = -v.double().mean(0).numpy()  # translation that puts the mesh centroid at 0
    centroid = [p.mean(0) + np.array([0.0, 0.0, cfg["depth_offset_m"]]) if len(p) else None for p in full]
    for h in range(2):
        if centroid[h] is not None:
            target = centroid[h]
        elif centroid[1 - h] is not None:
            target = centroid[1 - h] + np.array([0.15 if h == 0 else -0.15, 0.0, 0.0])
        else:
            target = np.array([0.1 if h == 0 else -0.1, 0.0, 0.5])
        if want[h]:
            out[h, k + 48 :] += target
    return out


# ------------------------------------------------------------------------------------------ fitting
def _check_inputs(frames: Any, variant: str) -> None:
    if variant not in VARIANTS:
        raise ValueError(f"depthfit: variant must be one of {VARIANTS}, got {variant!r}")
    n = len(frames)
    if n == 0:
        raise ValueError("depthfit: no frames")
    if frames.depth.shape != frames.seg.shape or frames.depth.ndim != 3 or frames.K.shape != (n, 3, 3):
        raise ValueError(
            f"depthfit: need depth (N, H, W), seg (N, H, W), K (N, 3, 3), got {frames.depth.shape}, "
            f"{frames.seg.shape}, {frames.K.shape}"
        )


def _prepare(frames: Any, idx: list[int], model: Any, cfg: dict, prev: np.ndarray, has_prev: np.ndarray, x0: Any):
    """Tensors of the frames ``idx`` (one problem each); ``prev (B, 2, P_h)``, ``has_prev (B, 2)``."""
    import torch

    dt = model.right.v_template.dtype
    pts, has, dts = [], [], []
    for i in idx:
        _, sub = _hand_points(frames.depth[i], frames.seg[i], frames.K[i], int(cfg["n_points"]))
        n_h = [(frames.seg[i] == h + 1).__and__(frames.depth[i] > 0).sum() for h in range(2)]
        has.append([float(n >= cfg["min_points"]) for n in n_h])
        pts.append(np.stack([s if s is not None else np.zeros((int(cfg["n_points"]), 3)) for s in sub]))
        dts.append(_distance_maps(frames.seg[i]))
    betas = unpack_params(x0.reshape(x0.shape[0], 2, -1), model.n_betas)[0]
    with torch.no_grad():
        radii = torch.stack([model.spheres[h].radii(betas[:, h]) for h in range(2)], 1)
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=dt)  # noqa: E731
    return _FrameData(
        points=t(np.stack(pts)),
        has_data=t(has),
        depth=t(frames.depth[idx]),
        label=torch.as_tensor(np.where(frames.depth[idx] > 0, frames.seg[idx], 0).astype(np.int64)),
        dt=t(np.stack(dts)),
        K=t(frames.K[idx]),
        prev=t(prev),
        has_prev=t(has_prev),
        radii=radii,
    )


def depth_energy(
    frames: TwoHandFrames,
    params: np.ndarray,
    model: TwoHandModel,
    config: dict | None = None,
    prev: np.ndarray | None = None,
    terms: tuple[str, ...] | None = None,
) -> dict[str, np.ndarray]:
    """The energy of given parameters on each frame, term by term (the LM cost ``1/2 sum r^2`` of each term).

    Args:
        frames: ``N`` frames.
        params: ``(N, 2, K + 51)`` parameters (:func:`pack_params`).
        model: the two-hand model.
        config: overrides of :data:`DEPTHFIT_DEFAULTS`.
        prev: ``(N, 2, K + 51)`` the previous frames' parameters for the temporal term (None: term off).
        terms: the terms to report (default all: ``d2m, m2d_depth, sil, shape, pose, sym, temporal, collision``).

    Returns:
        ``{term: (N,)}`` plus ``"total"``.
    """
    import torch

    cfg = resolve_config(config)
    params = np.asarray(params, dtype=np.float64)
    n = len(frames)
    if params.shape != (n, 2, model.n_betas + 51):
        raise ValueError(f"depth_energy: params must be ({n}, 2, {model.n_betas + 51}), got {params.shape}")
    dt = model.right.v_template.dtype
    x = torch.as_tensor(params.reshape(n, -1), dtype=dt)
    has_prev = np.full((n, 2), prev is not None, dtype=np.float64)
    data = _prepare(frames, list(range(n)), model, cfg, params if prev is None else prev, has_prev, x)
    with torch.no_grad():
        res = _Energy(model, cfg, data).terms(x)
    out = {t: 0.5 * (r.double() ** 2).sum(1).numpy() for t, r in res.items() if terms is None or t in terms}
    out["total"] = sum(out.values())
    return out


def track_depth(
    frames: TwoHandFrames,
    variant: str = "realtime",
    config: dict | None = None,
    model: TwoHandModel | None = None,
    init: np.ndarray | None = None,
    terms: tuple[str, ...] | None = None,
    fixed: np.ndarray | None = None,
) -> DepthTrack:
    """Fit the two-hand model to the depth image of every frame, each sequence in time order.

    Args:
        frames: ``N`` frames of one or several sequences (uses ``depth``, ``seg``, ``K``, ``sequence``).
        variant: ``"realtime"`` or ``"offline"`` (the budget, :data:`DEPTHFIT_DEFAULTS`).
        config: overrides of :data:`DEPTHFIT_DEFAULTS`.
        model: the two-hand model (default: the built-in one, float32).
        init: ``(n_sequences, 2, K + 51)`` start of each sequence's first frame (default: the centroid
            initialisation of the module docstring; tests pass a known start here).
        terms: the energy terms switched on (default all, see :func:`depth_energy`).
        fixed: ``(2, K + 51)`` bool, parameters kept at their start (default none; e.g. only the rigid pose free
            when a single term is tested on its own).

    Returns:
        :class:`DepthTrack`.
    """
    import torch

    from hands.fitting import solve
    from hands.models.camera import project

    _check_inputs(frames, variant)
    cfg = resolve_config(config)
    if model is None:
        from hands.models.two_hands import TwoHandModel

        model = TwoHandModel()
    if terms is not None and set(terms) - set(_TERMS):
        raise ValueError(f"depthfit: unknown terms {sorted(set(terms) - set(_TERMS))} (known: {_TERMS})")
    n, k = len(frames), model.n_betas
    ph = k + 51
    dt = model.right.v_template.dtype
    seqs = frames.sequences()
    if init is not None and np.shape(init) != (len(seqs), 2, ph):
        raise ValueError(f"depthfit: init must be ({len(seqs)}, 2, {ph}), got {np.shape(init)}")
    if fixed is not None and np.shape(fixed) != (2, ph):
        raise ValueError(f"depthfit: fixed must be (2, {ph}), got {np.shape(fixed)}")
    fixed_t = None if fixed is None else torch.as_tensor(np.asarray(fixed, dtype=bool).reshape(-1))
    iters, n_restart = int(cfg["iterations"][variant]), int(cfg["restarts"][variant])
    noise = cfg["restart_noise"]
    params = np.zeros((n, 2, ph))
    energy, runtime = np.zeros(n), np.zeros(n)
    tracked = np.zeros((n, 2), dtype=bool)
    last = [None] * len(seqs)  # (2, ph) previous result of each sequence
    have = [np.zeros(2, dtype=bool) for _ in seqs]  # hand tracked in the previous frame
    for t in range(max(len(s) for s in seqs)):
        act = [s for s in range(len(seqs)) if len(seqs[s]) > t]
        idx = [int(seqs[s][t]) for s in act]
        start_clock = time.perf_counter()
        x0 = np.zeros((len(act), 2, ph))
        prev = np.zeros((len(act), 2, ph))
        has_prev = np.zeros((len(act), 2))
        fresh_hand = np.zeros((len(act), 2), dtype=bool)
        clouds = []
        for j, (s, i) in enumerate(zip(act, idx, strict=True)):
            if t == 0 and init is not None:
                x0[j] = init[s]
                continue
            full, _ = _hand_points(frames.depth[i], frames.seg[i], frames.K[i], 1)
            fresh = _init_from_points(full, model, cfg, np.full(2, True))
            clouds.append(full)
            for h in range(2):
                if have[s][h]:
                    x0[j, h] = prev[j, h] = last[s][h]
                    has_prev[j, h] = 1.0
                elif last[s] is not None and len(full[h]) < cfg["min_points"]:
                    x0[j, h] = last[s][h]  # still no data: keep the previous estimate
                else:
                    x0[j, h] = fresh[h]
                    fresh_hand[j, h] = True
        x0r = np.repeat(x0, n_restart, axis=0)
        if n_restart > 1:
            rng = np.random.default_rng([int(cfg["seed"]), t])
            pert = np.zeros_like(x0r)
            shape = (len(act), n_restart - 1, 2)
            pert_view = pert.reshape(len(act), n_restart, 2, ph)
            pert_view[:, 1:, :, k : k + 45] = noise["pose"] * rng.standard_normal(shape + (45,))
            pert_view[:, 1:, :, k + 45 : k + 48] = noise["global_orient"] * rng.standard_normal(shape + (3,))
            pert_view[:, 1:, :, k + 48 :] = noise["transl"] * rng.standard_normal(shape + (3,))
            x0r = x0r + pert
            # a (re)initialised hand: its other starts are orientation hypotheses around "facing the camera"
            hyp = _orientation_hypotheses(rng, len(act) * (n_restart - 1)).reshape(len(act), n_restart - 1, 2, 3)
            for j in np.flatnonzero(fresh_hand.any(1)):
                for r in range(1, n_restart):
                    alt = _init_from_points(clouds[j], model, cfg, np.full(2, True), hyp[j, r - 1])
                    x0r[j * n_restart + r, fresh_hand[j]] = alt[fresh_hand[j]]
        xt = torch.as_tensor(x0r.reshape(len(x0r), -1), dtype=dt)
        data = _prepare(frames, idx, model, cfg, prev, has_prev, xt[::n_restart]).repeat(n_restart)
        fn = _Energy(model, cfg, data)
        if terms is not None:
            fn.weights = {tt: float(tt in terms) for tt in _TERMS}
        with torch.no_grad():
            fn(xt)  # records the rows of each hand (fn.owners) for the Jacobian's sparsity pattern
        res = solve(
            fn,
            xt,
            iterations=iters,
            jacobian="forward",
            jac_sparsity=fn.sparsity(ph),
            fixed=fixed_t,
            damping=float(cfg["damping"]),
            min_damping=float(cfg["min_damping"]),
            lookahead=True,
        )
        x_all = res.x.double().numpy().reshape(len(act), n_restart, 2, ph)
        x_best = x_all[:, 0]
        if n_restart > 1:  # keep, for each hand, the start whose rows of that hand have the lowest energy
            with torch.no_grad():
                r2 = fn(res.x).double() ** 2
            owner = torch.cat([torch.full((n,), h) for _, h, n in fn.owners])
            per_hand = torch.stack([r2[:, owner == h].sum(1) for h in range(2)], 1).numpy()
            best = per_hand.reshape(len(act), n_restart, 2).argmin(1)  # (A, 2)
            x_best = np.stack([x_all[np.arange(len(act)), best[:, h], h] for h in range(2)], 1)
            with torch.no_grad():
                cost = (
                    0.5
                    * (
                        fn(
                            torch.as_tensor(x_best.reshape(len(act), -1), dtype=dt).repeat_interleave(n_restart, 0)
                        ).double()
                        ** 2
                    )
                    .sum(1)
                    .numpy()[::n_restart]
                )
        else:
            cost = res.cost.double().numpy()
        elapsed = (time.perf_counter() - start_clock) * 1000.0
        for j, (s, i) in enumerate(zip(act, idx, strict=True)):
            params[i] = x_best[j]
            energy[i] = cost[j]
            runtime[i] = elapsed / len(act)
            tracked[i] = data.has_data[j * n_restart].numpy() > 0
            last[s] = x_best[j]
            have[s] = tracked[i]
    with torch.no_grad():
        b, p, g, tr = (torch.as_tensor(a, dtype=dt) for a in unpack_params(params, k))
        kp = model(betas=b, pose=p, global_orient=g, transl=tr).keypoints.double().numpy()
    kp2 = project(kp, frames.K[:, None, None].astype(np.float64))
    return DepthTrack(params, kp, kp2, energy, runtime, tracked)


def fit_depth_sequences(
    frames: TwoHandFrames, variant: str = "realtime", config: dict | None = None, model: TwoHandModel | None = None
) -> DepthFitResult:
    """The depth-fit baseline on ``frames`` (:func:`track_depth` without a given start): a :class:`DepthFitResult`.

    Args:
        frames: ``N`` frames of one or several sequences (only ``depth``, ``seg`` and ``K`` are used, no ground-truth
            pose).
        variant: ``"realtime"`` (Depth fit, real-time (Mueller et al. style)) or ``"offline"`` (Depth fit,
            offline (Tzionas et al. style)).
        config: overrides of :data:`DEPTHFIT_DEFAULTS`.
        model: the two-hand model (default: the built-in one, float32).
    """
    return track_depth(frames, variant, config, model).result()
