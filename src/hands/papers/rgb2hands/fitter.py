"""The chapter-5 tracker: two MANO-format hands fitted to the network's outputs frame by frame (thesis 5.3).

``f(nu) = Phi_dense + Phi_sil + Phi_key + Phi_intra + Phi_inter + Omega_0 + Omega_overlap + Omega_scale``
(:mod:`hands.papers.rgb2hands.energies`, weights A.5), minimised per frame by the batched Levenberg-Marquardt of
:func:`hands.fitting.solve` with a fixed number of iterations (10, Eq. 5.13) and closed-form Jacobians
(:meth:`Tracker.analytic_jacobian`), then the error recovery of A.6 (a hand whose articulation norm exceeds ``t_r``
is rescaled to norm ``t_r``: the closest pose inside the threshold; measured from the model's mean pose, see the
energies module docstring).

Time order and batching: frame ``t`` of a sequence starts from frame ``t - 1``'s result and its temporal term
(``lambda_tau``) refers to it, so the frames of one sequence are solved one after another; :func:`track_sequences`
solves frame ``t`` of *several sequences* as one LM batch (``B`` = number of sequences), which is what makes the
evaluation fast (:func:`track_batch` does it for a whole ``TwoHandFrames`` set, :func:`track_sequence` and
:func:`track_frames_online` for one sequence). ``runtime_ms`` of a frame is the wall time of its time step
(preprocessing share, boundary selection renders, LM) divided by the number of sequences in that step.

Within a frame the iterations are split into ``boundary_updates`` segments; at the start of each the silhouette's
boundary vertices are chosen from a render of the current estimate and the overlapping sphere pairs are selected
(energies module docstring). The collision radii (a function of the shape alone) are those of the shape at the start
of the frame, recomputed when it moved by more than ``FitterConfig.radius_refresh`` (a Lipschitz bound keeps the
radii within 0.1 mm of the current shape's).

Initialisation of the first frame (no previous frame; ``init`` overrides it): mean shape, mean pose; each hand
placed so that its middle-finger MCP projects onto the centroid of its segmentation, at the depth ``z = f L / l``
where ``l`` is the mean image distance wrist -> detected fingertips and ``L`` the same 3-D distance of the
mean-shape flat hand (a flat hand in the image plane gives the exact depth, a bent one is placed deeper; fallback:
the other hand's depth, else 0.5 m); the global rotation is the best of the 24 rotations of the cube group (each
hand's own dense + keypoint cost after ``init_iterations`` LM iterations of those terms from every candidate, all
candidates in one batch). No temporal term on the first frame.

Jacobian: the hand model's derivatives in closed form (:meth:`StackedPoser.jacobian
<hands.papers.rgb2hands.energies.StackedPoser.jacobian>`: the left Jacobian of SO(3) carried down the kinematic
chain, the pose correctives, the shape) chained with every term's own derivative, held per hand
(:class:`hands.fitting.lm.BlockJacobian`: the zeros between the hands are never formed, ``J^T J`` is two 61 x 61
products plus the few coupling rows). With numba the whole pass - posing, every term's residuals and rows - is two
compiled calls (:mod:`hands.papers.rgb2hands._fused`), and so are the selections' meshes (:meth:`Tracker.
posed_meshes`) and the LM's own bookkeeping (:mod:`hands.fitting._compiled`); the torch formulation
(``analytic_jacobian(backend="torch")``) runs where numba is missing and is what the fused pass is tested against.
The residuals come from the same pass (``lookahead``). The ``torch.func`` and finite-difference Jacobians remain
selectable (``FitterConfig.jacobian``) and are what the tests check the closed form against.

Speed (``python benchmarks/bench_rgb2hands_fit.py --sequences 16 --frames 6 --threads 1 --dtype float32 --jacobian
analytic --scipy-frames 2 --workers 2``, 64 px, 10 LM iterations in 2 segments, 2026-12-16; this VM's speed drifts
by ~1.5x between runs, so compare within one run): one sequence at a time 18.0 ms per frame (the 20-ms target of
the issue; 54.5 ms before the fused pass and the compiled LM loop), 16 sequences batched 14.5 ms, the same 16 on
two worker processes (:class:`~hands.papers.rgb2hands.parallel.TrackerPool`) 8.0 ms wall. What remains per frame
at one sequence: the LM (~9 ms: 12 Jacobian passes of ~0.3 ms, 10 normal-equation passes of ~0.25 ms, the steps),
the two selections (~6 ms, mostly the boundary renders and their distance transform) and the observation
preprocessing (~2 ms). One LM segment in float64 reaches its energy 31x faster than
``scipy.optimize.least_squares(method="lm")`` with its own finite differences (target 10x), 2x when scipy is given
our analytic Jacobian (the Jacobian is what makes the difference).
"""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import Tensor

from hands.papers.rgb2hands.energies import N_BETAS as N_BETAS_FIT
from hands.papers.rgb2hands.energies import (
    N_HAND,
    SPHERE_TO_SIGMA,
    Observations,
    StackedPoser,
    TermWeights,
    fit_vertex_subset,
    omega_0,
    omega_overlap,
    omega_scale,
    overlap_candidates,
    pair_overlap,
    phi_dense,
    phi_inter,
    phi_intra,
    phi_key,
    phi_sil,
    pixel_scale,
    prepare_observations,
    project_jacobian,
    project_k,
    sample_bilinear,
    select_boundary,
    select_overlap_pairs,
    split_params,
)
from hands.papers.rgb2hands.frames import FIT_KP

__all__ = [
    "FitResult",
    "FitterConfig",
    "TermSwitches",
    "Tracker",
    "observation_arrays_from_truth",
    "track_batch",
    "track_frames_online",
    "track_sequence",
    "track_sequences",
]


@dataclass(frozen=True)
class FitterConfig:
    """Everything the fitter does (A.5 weights in :attr:`weights`; each term switchable).

    Attributes:
        weights: :class:`~hands.papers.rgb2hands.energies.TermWeights` (A.5).
        use_dense, use_sil, use_key, use_intra, use_inter: the image terms (Eq. 5.4-5.8).
        use_prior: shape Tikhonov, thresholded pose and left/right symmetry of Omega_0.
        use_temporal: the temporal part of Omega_0 (against the previous frame).
        use_overlap, use_scale: Omega_overlap (5.11), Omega_scale (5.12).
        iterations: LM iterations per frame (10, 5.3.5).
        recovery: the A.6 error recovery after every frame.
        alpha: the user's palm length in metres (Eq. 5.12); ``None`` = the mean-shape palm.
        fit_vertices: vertices per hand used by the dense, silhouette and intra terms (farthest-point subset of the
            template, :func:`~hands.papers.rgb2hands.energies.fit_vertex_subset`; ``None`` = all 778 as the thesis,
            which runs on a GPU; the subset is a speed choice for 2 CPU cores).
        boundary_vertices: silhouette slots per hand.
        boundary_updates: segments of the iterations, each with a fresh boundary/overlap selection.
        overlap_pairs: sphere pairs in Omega_overlap's residual.
        key_subpixel: sub-pixel heatmap maxima (energies module docstring).
        psi_subpixel: sub-pixel refinement of the dense matches (energies module docstring).
        init_iterations: LM iterations per rotation candidate on the first frame.
        lm_mode: ``"levenberg"`` (Eq. 5.13: ``J^T J + mu I``, ``mu`` = :attr:`TermWeights.mu` at the start, then
            adapted) or ``"marquardt"``.
        jacobian: ``"analytic"`` (default): the closed form of :meth:`Tracker.analytic_jacobian`; or
            :func:`hands.fitting.solve`'s ``jacobian`` (``"forward"``: torch.func forward mode), or
            ``"forward-sparse"``: forward mode with one tangent per colour of the structural pattern
            (:meth:`Tracker.sparsity`; exact, fewer tangents; any torch Jacobian takes the ``-sparse`` suffix), or
            ``"central64-sparse"``: coloured central differences on a float64 twin (:meth:`Tracker.central64_jacobian`,
            exact at float32 precision), or ``"auto-sparse"``: central64 for batches of <= 2 problems, forward
            otherwise (the default before the closed form; 4-5x slower).
        dtype: ``"float32"`` or ``"float64"``.
        lookahead: :func:`hands.fitting.solve`'s ``lookahead`` (the Jacobian, and with ``"analytic"`` the
            residuals from the same pass, at every trial point: one model pass per iteration).
        radius_refresh: the collision radii of Omega_overlap (a function of the shape only,
            :meth:`BoneSpheres.radii`) are recomputed for a sequence when a hand's ``|beta|`` moved by more
            than this since they were last computed (0: every frame). The radius is Lipschitz in ``beta`` with a
            constant below 0.01 m per unit (``Tracker.radius_lipschitz``, tested), so at 0.01 the radii are
            within 0.1 mm of the current shape's; computing them costs more than a whole LM iteration.
    """

    weights: TermWeights = field(default_factory=TermWeights)
    use_dense: bool = True
    use_sil: bool = True
    use_key: bool = True
    use_intra: bool = True
    use_inter: bool = True
    use_prior: bool = True
    use_temporal: bool = True
    use_overlap: bool = True
    use_scale: bool = True
    iterations: int = 10
    recovery: bool = True
    alpha: float | None = None
    fit_vertices: int | None = 200
    boundary_vertices: int = 32
    boundary_updates: int = 2
    overlap_pairs: int = 32
    key_subpixel: bool = True
    psi_subpixel: bool = True
    init_iterations: int = 5
    lm_mode: str = "levenberg"
    jacobian: str = "analytic"
    dtype: str = "float32"
    radius_refresh: float = 0.01
    lookahead: bool = True

    def __post_init__(self) -> None:
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"FitterConfig: dtype must be 'float32' or 'float64', got {self.dtype!r}")
        if self.iterations < 0 or self.init_iterations < 0 or self.boundary_updates < 1:
            raise ValueError("FitterConfig: iterations, init_iterations >= 0 and boundary_updates >= 1 required")
        if not self.radius_refresh >= 0:
            raise ValueError(f"FitterConfig: radius_refresh must be >= 0, got {self.radius_refresh!r}")
        if self.alpha is not None and not self.alpha > 0:
            raise ValueError(f"FitterConfig: alpha must be a positive palm length in metres, got {self.alpha!r}")

    @classmethod
    def from_dict(cls, d: dict) -> FitterConfig:
        """From a spec's ``fit`` block: ``dense, sil, key, intra, inter, overlap, scale, temporal, prior`` switch
        the ``use_*`` terms; every other key is a field name (``weights`` may be a dict of :class:`TermWeights`
        fields). An unknown key is a ValueError."""
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {}
        for key, val in dict(d).items():
            name = key if key in names else f"use_{key}"
            if name not in names:
                raise ValueError(f"FitterConfig: unknown fit option {key!r}")
            if name == "weights" and isinstance(val, dict):
                val = TermWeights(**val)
            kw[name] = val
        return cls(**kw)

    @property
    def torch_dtype(self) -> torch.dtype:
        return torch.float64 if self.dtype == "float64" else torch.float32


TermSwitches = ("use_dense", "use_sil", "use_key", "use_intra", "use_inter", "use_overlap", "use_scale")


@dataclass
class FitResult:
    """The fit of ``N`` frames of one sequence (CH5 contract). Hands: axis 1 = left, right.

    Attributes:
        keypoints3d: ``(N, 2, 21, 3)`` metres, camera frame.
        keypoints2d: ``(N, 2, 21, 2)`` pixels.
        betas: ``(N, 2, 10)``.
        pose: ``(N, 2, 45)`` articulation axis-angle, radians.
        global_orient: ``(N, 2, 3)`` axis-angle, radians.
        transl: ``(N, 2, 3)`` metres.
        runtime_ms: ``(N,)`` wall time per frame (module docstring).
        missed: ``(N,)`` bool, always False (the method always gives an estimate).
        energy: ``(N,)`` final ``f = sum lambda r^2`` of the frame.
    """

    keypoints3d: np.ndarray
    keypoints2d: np.ndarray
    betas: np.ndarray
    pose: np.ndarray
    global_orient: np.ndarray
    transl: np.ndarray
    runtime_ms: np.ndarray
    missed: np.ndarray
    energy: np.ndarray


def _cube_rotations() -> np.ndarray:
    """The 24 proper rotations of the cube as axis-angle vectors ``(24, 3)``."""
    from itertools import permutations, product

    from scipy.spatial.transform import Rotation

    mats = []
    for perm in permutations(range(3)):
        for signs in product((-1.0, 1.0), repeat=3):
            m = np.zeros((3, 3))
            for i, p in enumerate(perm):
                m[i, p] = signs[i]
            if np.linalg.det(m) > 0:
                mats.append(m)
    return Rotation.from_matrix(np.stack(mats)).as_rotvec()


class Tracker:
    """The fitter's model-side state (poser, features, candidates), built once per model/config.

    Args:
        model: :class:`~hands.models.two_hands.TwoHandModel` (copied to the config's dtype when it differs).
        config: :class:`FitterConfig`.
    """

    def __init__(self, model, config: FitterConfig) -> None:
        from hands.render.two_hands import dense_features

        dt = config.torch_dtype
        if model.right.v_template.dtype != dt:
            model = copy.deepcopy(model).to(dt)
        self.model = model
        self.config = config
        self.dtype = dt
        self.vidx = fit_vertex_subset(model, config.fit_vertices)
        self.vidx_t = torch.as_tensor(self.vidx)
        self.poser = StackedPoser(model, self.vidx)
        self.features = dense_features(model.right)
        self.faces = tuple(m.faces.numpy() for m in model.hands)
        self.candidates = overlap_candidates(model)
        self.candidate_pairs = torch.nonzero(self.candidates)  # (Nc, 2)
        zero = torch.zeros(1, 2, 10, dtype=dt)
        rkp = self.poser.rest_keypoints(zero)[0]
        self.mean_palm = float((rkp[1, 9] - rkp[1, 0]).norm())
        self.mean_reach = float((rkp[:, list(FIT_KP[1:])] - rkp[:, :1]).norm(dim=-1).mean())
        means = [m.hands_mean if m.hands_mean is not None else torch.zeros(45, dtype=dt) for m in model.hands]
        self.pose_mean = torch.stack(means).to(dt)  # (2, 45) the mean pose of Omega_0's prior and A.6

    @property
    def alpha(self) -> float:
        """The palm length of Eq. 5.12, metres."""
        return self.mean_palm if self.config.alpha is None else float(self.config.alpha)

    # ---------------------------------------------------------------- residuals
    def residual_fn(
        self,
        obs: Observations,
        K: Tensor,
        cfg: FitterConfig,
        prev: Tensor | None = None,
        boundary: tuple[Tensor, Tensor, Tensor] | None = None,
        overlap: tuple[Tensor, Tensor, Tensor] | None = None,
        symmetric: bool = True,
    ):
        """The weighted residual function ``x (B, 122) -> (B, R)`` of the enabled terms (energies docstring).

        Args:
            obs: observations of the ``B`` problems.
            K: ``(3, 3)`` intrinsics.
            cfg: switches and weights.
            prev: ``(B, 122)`` previous frame (temporal term; ``None`` = none).
            boundary: ``index (B, 2, Nb)`` into the fit vertices, ``weight (B, 2, Nb)`` and ``visible (B, 2, Vf)``
                (the current estimate's visible fit vertices, gating dense and intra; ``None``: no gate).
            overlap: ``pairs (B, k, 2)``, ``mask (B, k)``, ``sigmas (B, 2, S)`` (``use_overlap``).
            symmetric: include the left/right shape symmetry of Omega_0.
        """
        tw, vidx = cfg.weights, self.vidx_t
        fit_kp = list(FIT_KP)
        prev_t = prev if cfg.use_temporal else None

        active = None if boundary is None else boundary[2]

        def heads(p, x: Tensor) -> Tensor:  # the terms on already posed points p = self.poser(x)
            b = x.shape[0]
            parts = []
            uv = project_k(p.vertices, K) if (cfg.use_dense or cfg.use_sil) else None
            if cfg.use_dense:
                parts.append(phi_dense(uv, obs, vidx, tw, active))
            if cfg.use_sil and boundary is not None:
                bi, bw, _ = boundary
                uv_b = torch.gather(uv, 2, bi[..., None].expand(-1, -1, -1, 2))
                parts.append(phi_sil(uv_b, bw, obs, tw))
            if cfg.use_key:
                kp = p.keypoints[:, :, fit_kp].reshape(b, 12, 3)
                parts.append(phi_key(project_k(kp, K), obs, tw))
            roots = p.keypoints[:, :, 0]
            if cfg.use_intra:
                parts.append(phi_intra(p.vertices, roots, obs, vidx, tw, active))
            if cfg.use_inter:
                parts.append(phi_inter(roots, obs, tw))
            if cfg.use_prior or prev_t is not None:
                r0 = omega_0(x, prev_t, tw, prior=cfg.use_prior, pose_mean=self.pose_mean)
                if cfg.use_prior and not symmetric:
                    r0 = torch.cat([r0[:, :110], r0[:, 120:]], 1)
                parts.append(r0)
            if cfg.use_overlap and overlap is not None:
                pairs, mask, sig = overlap
                parts.append(omega_overlap(p.centres, sig, pairs, mask, tw))
            if cfg.use_scale:
                parts.append(omega_scale(p.palm, obs.alpha, tw))
            return torch.cat(parts, 1)

        def fn(x: Tensor) -> Tensor:
            return heads(self.poser(x), x)

        fn.from_posed = heads
        return fn

    def analytic_jacobian(
        self,
        obs: Observations,
        K: Tensor,
        cfg: FitterConfig,
        prev: Tensor | None = None,
        boundary: tuple[Tensor, Tensor, Tensor] | None = None,
        overlap: tuple[Tensor, Tensor, Tensor] | None = None,
        symmetric: bool = True,
        with_residual: bool = False,
        backend: str = "auto",
    ):
        """``x (B, 122) ->`` the Jacobian of :meth:`residual_fn` (same arguments) in closed form, as a
        :class:`~hands.fitting.lm.BlockJacobian` (one block per hand; inter-hand depth, shape symmetry and
        overlap rows couple the hands): the hand model's derivatives from :meth:`StackedPoser.jacobian` chained
        with each term's own (projection, bilinear silhouette lookup, depth differences, Gaussian overlap, palm
        length; the prior and temporal rows are constant up to the pose prior's threshold mask). One pass of
        the model per Jacobian, no tangents; agrees with ``torch.func`` forward mode to rounding
        (tests/papers/test_rgb2hands_jacobian.py). With ``with_residual`` the callable returns ``(J, r)``, the
        residuals from the same posed points (``returns_residual`` is set: :func:`hands.fitting.solve` then
        needs no separate residual pass with ``lookahead``).

        ``backend``: ``"fused"`` (the whole pass in two compiled calls, :mod:`hands.papers.rgb2hands._fused`;
        needs numba), ``"torch"`` (the assembly before the fused pass: the model's derivatives from
        :meth:`StackedPoser.jacobian` and each term's rows written term by term in torch, with the compiled loops
        of :mod:`hands.papers.rgb2hands._kernels` where numba has them; the reference the fused pass is tested
        against), ``"auto"``: fused when numba imports."""
        from hands.fitting.lm import BlockJacobian

        if backend not in ("auto", "fused", "torch"):
            raise ValueError(f"analytic_jacobian: backend must be 'auto', 'fused' or 'torch', got {backend!r}")

        tw, vidx = cfg.weights, self.vidx_t
        fit_kp = list(FIT_KP)
        prev_t = prev if cfg.use_temporal else None
        active = None if boundary is None else boundary[2]
        dt = self.dtype
        n_p = N_HAND
        scale = pixel_scale(obs.width)
        eye = torch.eye(n_p, dtype=dt)
        need_centres = cfg.use_overlap and overlap is not None
        n_fit = int(vidx.numel())

        # the residual layout of residual_fn: (rows per hand, or None for a coupling term) in order
        layout: list[tuple[str, int]] = []
        if cfg.use_dense:
            layout.append(("dense", 2 * n_fit))
        if cfg.use_sil and boundary is not None:
            layout.append(("sil", boundary[0].shape[2]))
        if cfg.use_key:
            layout.append(("key", 2 * len(fit_kp)))
        if cfg.use_intra:
            layout.append(("intra", n_fit))
        if cfg.use_inter:
            layout.append(("inter", -1))
        if cfg.use_prior:
            layout += [("beta", 10), ("pose", 45)]
            if symmetric:
                layout.append(("sym", -10))
        if prev_t is not None:
            layout.append(("temporal", n_p))
        if cfg.use_overlap and overlap is not None:
            layout.append(("overlap", -overlap[0].shape[1]))
        if cfg.use_scale:
            layout.append(("scale", 1))
        block_rows, dense_rows, off = [], [], 0
        for _, n in layout:
            if n >= 0:
                block_rows.append(off + torch.arange(2 * n).reshape(2, n))
                off += 2 * n
            else:
                dense_rows.append(off + torch.arange(-n))
                off += -n
        block_rows_t = torch.cat(block_rows, 1)
        dense_rows_t = torch.cat(dense_rows) if dense_rows else torch.zeros(0, dtype=torch.long)
        valid = None
        if cfg.use_dense or cfg.use_intra:
            valid = obs.psi_valid[:, :, vidx]
            valid = (valid if active is None else valid & active).to(dt)

        heads = self.residual_fn(obs, K, cfg, prev, boundary, overlap, symmetric).from_posed

        rows_of = {}  # each per-hand term's first row in the blocks
        n_rows = 0
        for name, n in layout:
            if n >= 0:
                rows_of[name] = n_rows
                n_rows += n
        kern = _kernels_if_available()
        if backend == "fused" or (backend == "auto" and kern is not None):
            if kern is None:
                raise ValueError("analytic_jacobian: backend 'fused' needs numba")
            return self._fused_jacobian(
                obs, K, cfg, prev_t, boundary, overlap, layout, valid, block_rows_t, dense_rows_t, with_residual
            )
        k_np = K.numpy()
        c_dense = tw.lambda_d**0.5 * scale

        def jac(x: Tensor) -> tuple[BlockJacobian, Tensor] | BlockJacobian:
            p, dp = self.poser.jacobian(x, centres=need_centres)
            b = x.shape[0]
            blocks = x.new_empty(b, 2, n_rows, n_p)
            dense = []
            droot = dp.keypoints[:, :, 0, 2]  # (B, 2, 61) d z_root
            fused = kern is not None and cfg.use_dense and cfg.use_intra
            if fused:  # dense and intra rows in one compiled pass
                kern.vertex_rows(
                    dp.vertices.numpy(),  # strided views (the tips follow the fit vertices): no copies
                    p.vertices.numpy(),
                    k_np,
                    valid.contiguous().numpy(),
                    c_dense,
                    tw.lambda_intra**0.5,
                    droot.contiguous().numpy(),
                    blocks.numpy(),
                    rows_of["dense"],
                    rows_of["intra"],
                )
            duv = None
            if cfg.use_dense and not fused:
                duv = project_jacobian(p.vertices, K) @ dp.vertices  # (B, 2, Vf, 2, 61)
            for name, n in layout:
                o = rows_of.get(name)
                rows = slice(o, None if o is None else o + n)
                if name == "dense" and not fused:
                    blocks[:, :, rows] = (c_dense * valid[..., None, None] * duv).reshape(b, 2, -1, n_p)
                elif name == "sil":
                    bi, bw, _ = boundary
                    xb = torch.gather(p.vertices, 2, bi[..., None].expand(-1, -1, -1, 3))
                    dxb = torch.gather(dp.vertices, 2, bi[..., None, None].expand(-1, -1, -1, 3, n_p))
                    _, grad = sample_bilinear(obs.sdf, project_k(xb, K), with_grad=True)  # (B, 2, Nb, 2)
                    jr = ((grad[..., None, :] @ project_jacobian(xb, K)) @ dxb)[..., 0, :]  # (B, 2, Nb, 61)
                    blocks[:, :, rows] = (tw.lambda_sil**0.5 * scale) * bw[..., None] * jr
                elif name == "key":
                    kp = p.keypoints[:, :, fit_kp]
                    dk = project_jacobian(kp, K) @ dp.keypoints[:, :, fit_kp]  # (B, 2, 6, 2, 61)
                    kv = obs.key_valid.reshape(b, 2, len(fit_kp)).to(dt)
                    blocks[:, :, rows] = ((tw.lambda_key**0.5 * scale) * kv[..., None, None] * dk).reshape(
                        b, 2, -1, n_p
                    )
                elif name == "intra" and not fused:
                    dz = dp.vertices[..., 2, :] - droot[:, :, None]
                    blocks[:, :, rows] = -(tw.lambda_intra**0.5) * valid[..., None] * dz
                elif name == "inter":
                    dense.append(tw.lambda_inter**0.5 * torch.cat([droot[:, 0], -droot[:, 1]], -1)[:, None])
                elif name == "beta":
                    blocks[:, :, rows] = tw.lambda_beta**0.5 * eye[:10]
                elif name == "pose":
                    _, pose, _, _ = split_params(x)
                    on = ((pose - self.pose_mean).norm(dim=-1) > tw.t_theta).to(dt)  # (B, 2)
                    blocks[:, :, rows] = tw.lambda_theta**0.5 * on[..., None, None] * eye[10:55]
                elif name == "sym":
                    e2 = torch.eye(2 * n_p, dtype=dt)
                    dense.append((tw.lambda_sym**0.5 * (e2[0:10] - e2[61:71])).expand(b, -1, -1))
                elif name == "temporal":
                    blocks[:, :, rows] = -(tw.lambda_tau**0.5) * eye
                elif name == "overlap":
                    dense.append(self._overlap_rows(p, dp, overlap, tw))
                elif name == "scale":
                    blocks[:, :, rows] = 0.0
                    blocks[:, :, o, :10] = tw.lambda_s**0.5 * dp.palm
            dense_t = torch.cat(dense, 1) if dense else x.new_zeros(b, 0, 2 * n_p)
            out = BlockJacobian(blocks, block_rows_t, dense_t, dense_rows_t)
            return (out, heads(p, x)) if with_residual else out

        jac.returns_residual = with_residual
        return jac

    def _fused_constants(self, centres: bool) -> tuple:
        """The model-side arguments of :func:`hands.papers.rgb2hands._fused.posed_points`, made once."""
        key = "_fused_c" if centres else "_fused_nc"
        if getattr(self, key, None) is not None:
            return getattr(self, key)
        from hands.papers.rgb2hands import _kernels as kern

        ps = self.poser
        jb = ps._jacobian_buffers()
        nj = len(ps.parents)
        n3 = jb["rest_dirs"].shape[-1]
        sj, sw = kern.sparse_skin(ps.w.numpy())
        n_rigid = jb["rigid_j"].shape[1] if centres else nj

        def arr(t) -> np.ndarray:
            return np.ascontiguousarray(t.numpy() if isinstance(t, Tensor) else t)

        pdirs = jb["pdirs"] if jb["has_correctives"] else torch.zeros(0, 9, n3, dtype=self.dtype)
        consts = (
            arr(ps.rest),
            arr(ps.jdirs),
            np.asarray(ps.parents, dtype=np.int64),
            arr(jb["rest_dirs"]),
            arr(ps.v0),
            arr(pdirs),
            arr(ps.sdirs),
            sj,
            sw,
            jb["desc"].numpy().astype(sw.dtype),
            jb["cor"].numpy().astype(np.uint8),
            arr(ps.rest_tip0),
            arr(ps.rest_tipd),
            arr(ps.kp_index),
            arr(ps.sph_w),
            arr(jb["rigid_dirs"][:, :n_rigid]),
            arr(jb["rigid_j"][:, :n_rigid]),
            arr(jb["kp_rest_dirs"]),
        )
        setattr(self, key, (consts, n_rigid))
        return consts, n_rigid

    def _fused_jacobian(
        self, obs, K, cfg, prev_t, boundary, overlap, layout, valid, block_rows_t, dense_rows_t, with_residual
    ):
        """:meth:`analytic_jacobian` by :mod:`hands.papers.rgb2hands._fused` (same contract, same layout)."""
        from hands.fitting.lm import BlockJacobian
        from hands.papers.rgb2hands import _fused

        tw, vidx, dt = cfg.weights, self.vidx_t, self.dtype
        npd = np.float32 if dt == torch.float32 else np.float64
        b = len(obs)
        n_fit = int(vidx.numel())
        centres = cfg.use_overlap and overlap is not None
        consts, n_rigid = self._fused_constants(centres)
        n_v = consts[4].shape[1]
        nj = len(self.poser.parents)
        # the layout as term codes: first block / dense row and first residual of each term
        lay = np.full((len(_fused.TERM_CODES), 2), -1, dtype=np.int64)
        block_off = dense_off = r_off = 0
        for name, n in layout:
            code = _fused.TERM_CODES[name]
            if n >= 0:
                lay[code] = (block_off, r_off)
                block_off += n
                r_off += 2 * n
            else:
                lay[code] = (dense_off, r_off)
                dense_off += -n
                r_off += -n
        n_rows, n_dense, n_res = block_off, dense_off, r_off
        scale = pixel_scale(obs.width)
        coef = np.zeros(_fused.N_COEF, dtype=npd)
        coef[_fused.C_DENSE] = tw.lambda_d**0.5 * scale
        coef[_fused.C_SIL] = tw.lambda_sil**0.5 * scale
        coef[_fused.C_KEY] = tw.lambda_key**0.5 * scale
        coef[_fused.C_INTRA] = tw.lambda_intra**0.5
        coef[_fused.C_INTER] = tw.lambda_inter**0.5
        coef[_fused.C_BETA] = tw.lambda_beta**0.5
        coef[_fused.C_THETA] = tw.lambda_theta**0.5
        coef[_fused.T_THETA] = tw.t_theta
        coef[_fused.C_SYM] = tw.lambda_sym**0.5
        coef[_fused.C_TAU] = tw.lambda_tau**0.5
        coef[_fused.C_N] = tw.lambda_n**0.5
        coef[_fused.C_S] = tw.lambda_s**0.5

        def arr(t: Tensor, dtype=None) -> np.ndarray:
            return np.ascontiguousarray(t.to(dt if dtype is None else dtype).numpy())

        zeros3 = np.zeros((b, 2, 0), dtype=npd)
        if valid is not None:
            psi, val, q_in = arr(obs.psi_uv[:, :, vidx]), arr(valid), arr(obs.q_intra[:, :, vidx])
        else:
            psi, val, q_in = np.zeros((b, 2, 0, 2), dtype=npd), zeros3, zeros3
        h, w = obs.height, obs.width
        sil_consts = np.array([0, 1, w - 1, h - 1, w - 2, h - 2], dtype=npd)
        if cfg.use_sil and boundary is not None:
            sdf, bidx, bw = arr(obs.sdf), arr(boundary[0], torch.long), arr(boundary[1])
        else:
            sdf, bidx, bw = np.zeros((b, 2, 2, 2), dtype=npd), np.zeros((b, 2, 0), np.int64), zeros3
        key_uv, key_valid = arr(obs.key_uv), arr(obs.key_valid)
        q_inter, alpha = arr(obs.q_inter), arr(obs.alpha)
        prev = arr(prev_t) if prev_t is not None else np.zeros((b, 2 * N_HAND), dtype=npd)
        pose_mean = arr(self.pose_mean)
        if centres:
            pairs, mask, sig = overlap
            pairs, pmask, sig = arr(pairs, torch.long), arr(mask), arr(sig.reshape(b, -1))
        else:
            pairs, pmask = np.zeros((b, 0, 2), np.int64), np.zeros((b, 0), dtype=npd)
            sig = np.zeros((b, 2), dtype=npd)
        kmat = np.ascontiguousarray(K.numpy(), dtype=npd)
        kp_index = consts[13]
        fit_kp = np.asarray(FIT_KP, dtype=np.int64)

        def jac(x: Tensor) -> tuple[BlockJacobian, Tensor] | BlockJacobian:
            nb = x.shape[0]
            xn = np.ascontiguousarray(x.detach().numpy())
            xv = np.empty((nb, 2, n_v, 3), dtype=npd)
            jv = np.empty((nb, 2, n_v, 3, N_HAND), dtype=npd)
            xr = np.empty((nb, 2, n_rigid, 3), dtype=npd)
            jr = np.empty((nb, 2, n_rigid, 3, N_HAND), dtype=npd)
            palm = np.empty((nb, 2), dtype=npd)
            dpalm = np.empty((nb, 2, 10), dtype=npd)
            _fused.posed_points(xn, *consts, xv, jv, xr, jr, palm, dpalm)
            blocks = torch.zeros(nb, 2, n_rows, N_HAND, dtype=dt)
            dense = torch.zeros(nb, n_dense, 2 * N_HAND, dtype=dt)
            r = torch.zeros(nb, n_res, dtype=dt)
            _fused.term_rows(
                xn, xv, jv, xr, jr, palm, dpalm, n_fit, nj, kp_index, fit_kp, kmat, coef, lay,
                psi, val, q_in, sdf, sil_consts, bidx, bw, key_uv, key_valid, q_inter, alpha, prev, pose_mean,
                pairs, pmask, sig, blocks.numpy(), dense.numpy(), r.numpy(),
            )  # fmt: skip
            out = BlockJacobian(blocks, block_rows_t, dense, dense_rows_t)
            return (out, r) if with_residual else out

        jac.returns_residual = with_residual
        return jac

    @staticmethod
    def _overlap_rows(p, dp, overlap, tw: TermWeights) -> Tensor:
        """``(B, k, 122)`` rows of Omega_overlap (Eq. 5.11): ``d o_ij = -o_ij (c_i - c_j) . (dc_i - dc_j) /
        (s_i^2 + s_j^2)`` (the widths are constants of the segment)."""
        pairs, mask, sig = overlap
        b, _, n_s = p.centres.shape[:3]
        n_p = dp.centres.shape[-1]
        c = p.centres.reshape(b, -1, 3)
        sg = sig.reshape(b, -1)
        i, j = pairs[..., 0], pairs[..., 1]
        ci = torch.gather(c, 1, i[..., None].expand(-1, -1, 3))
        cj = torch.gather(c, 1, j[..., None].expand(-1, -1, 3))
        si, sj = torch.gather(sg, 1, i), torch.gather(sg, 1, j)
        o = pair_overlap(ci, si, cj, sj)
        do = (-(tw.lambda_n**0.5) * mask.to(o.dtype) * o / (si * si + sj * sj))[..., None] * (ci - cj)  # (B, k, 3)
        # each sphere's derivative w.r.t. its own hand, read at the pairs' spheres only (dp.centres is a strided
        # view: reshaping it to (B, 2 S, 3, 61) would copy all of it)
        rows = torch.arange(b)[:, None]
        di = (do[..., None, :] @ dp.centres[rows, i // n_s, i % n_s])[..., 0, :]  # (B, k, 61)
        dj = (do[..., None, :] @ dp.centres[rows, j // n_s, j % n_s])[..., 0, :]
        out = di.new_zeros(b, i.shape[1], 2, n_p)  # d o / d c_i on c_i's hand, minus the same on c_j's
        out.scatter_add_(2, (i // n_s)[..., None, None].expand(-1, -1, 1, n_p), di[:, :, None])
        out.scatter_add_(2, (j // n_s)[..., None, None].expand(-1, -1, 1, n_p), -dj[:, :, None])
        return out.reshape(b, -1, 2 * n_p)

    @staticmethod
    def _jacobian_mode(cfg: FitterConfig, b: int, batch_only: bool = False) -> str:
        """The Jacobian of ``cfg`` for a batch of ``b`` problems: ``"auto"`` = ``"central64"`` for ``b <= 2``
        (dispatch-bound, central differences win), else ``"forward"`` (measured crossover, fitter docstring);
        ``"central64"`` becomes ``"forward"`` with ``batch_only`` (the first-frame candidate batch)."""
        jac = cfg.jacobian.removesuffix("-sparse")
        if jac == "auto":
            jac = "central64" if b <= 2 else "forward"
        return "forward" if batch_only and jac == "central64" else jac

    def central64_jacobian(
        self,
        obs: Observations,
        K: Tensor,
        cfg: FitterConfig,
        prev: Tensor | None = None,
        boundary: tuple[Tensor, Tensor, Tensor] | None = None,
        overlap: tuple[Tensor, Tensor, Tensor] | None = None,
        pattern: Tensor | None = None,
        symmetric: bool = True,
    ):
        """``x (B, 122) -> J (B, R, 122)`` of :meth:`residual_fn` (same arguments) by central differences in
        float64 (a float64 twin of the model and the observations; step ``6.1e-6 max(1, |x_p|)``, relative error
        ~1e-10, i.e. exact at float32 precision), one pair of points per colour of ``pattern (R, 122)`` (the
        structural sparsity, :meth:`sparsity`; ``None`` = one pair per column), all in one ``vmap`` ed call. The
        perturbed points are plain forward passes (no ``torch.func.jvp``), which are several times cheaper than
        forward-mode tangents for this dispatch-bound residual; float64 removes the float32 cancellation."""
        from hands.fitting.lm import _jacobian_central, color_columns

        f64 = torch.float64
        twin = self._twin64()
        cast = None if boundary is None else (boundary[0], boundary[1].to(f64), boundary[2])
        ov = None if overlap is None else (overlap[0], overlap[1], overlap[2].to(f64))
        fn64 = twin.residual_fn(
            obs.to(f64), K.to(f64), cfg, None if prev is None else prev.to(f64), cast, ov, symmetric=symmetric
        )
        colors = None if pattern is None else torch.tensor(color_columns(pattern), dtype=torch.long)
        cols = torch.arange(2 * N_HAND)
        step = torch.finfo(f64).eps ** (1.0 / 3.0)

        def jac(x: Tensor) -> Tensor:
            return _jacobian_central(fn64, x.to(f64), cols, step, None, pattern, colors).to(x.dtype)

        return jac

    def _twin64(self) -> Tracker:
        """A float64 copy of this tracker (same fit vertices), made once."""
        if self.dtype == torch.float64:
            return self
        if getattr(self, "_twin", None) is None:
            twin = copy.copy(self)
            twin.model = copy.deepcopy(self.model).to(torch.float64)
            twin.dtype = torch.float64
            twin.poser = StackedPoser(twin.model, self.vidx)
            twin.pose_mean = self.pose_mean.to(torch.float64)
            twin._twin = None
            self._twin = twin
        return self._twin

    def _dependencies(self) -> tuple[Tensor, Tensor, Tensor]:
        """Structural dependencies on one hand's 61 parameters: of each fit vertex ``(Vf, 61)``, each keypoint
        ``(21, 61)`` and each collision sphere ``(S, 61)`` (shape, global rotation and translation always; an
        articulation joint when it is one of the point's skinning joints, an ancestor of one, or, for the pose
        correctives, a joint whose ``posedirs`` rows for the point are nonzero)."""
        if getattr(self, "_deps", None) is not None:
            return self._deps
        m = self.model.right
        parents = m._parents_tuple

        def chain(joints) -> set[int]:
            out: set[int] = set()
            for j in joints:
                while j >= 0:
                    out.add(j)
                    j = parents[j]
            return out

        pdn = (m.posedirs != 0).any(1).reshape(m.n_vertices, 15, 9).any(-1)  # (V, 15)
        skin = [set(torch.nonzero(m.lbs_weights[v] != 0).flatten().tolist()) for v in range(m.n_vertices)]

        def row(joints: set[int]) -> Tensor:
            r = torch.zeros(N_HAND, dtype=torch.bool)
            r[:10] = True
            r[55:61] = True
            for j in joints:
                if j > 0:
                    r[10 + 3 * (j - 1) : 13 + 3 * (j - 1)] = True
            return r

        def vert(v: int) -> Tensor:
            pj = {j + 1 for j in torch.nonzero(pdn[v]).flatten().tolist()}
            return row(chain(skin[v]) | chain(pj))

        verts = torch.stack([vert(int(v)) for v in self.vidx])
        tips = m.fingertip_ids.tolist()
        kps = []
        for src in m._kp_index.tolist():
            kps.append(row(chain([parents[src]]) if src > 0 else set()) if src < 16 else vert(tips[src - 16]))
        sph = torch.stack([row(chain([int(j)])) for j in self.model.spheres[1].joints])
        self._deps = (verts, torch.stack(kps), sph)
        return self._deps

    def sparsity(
        self,
        cfg: FitterConfig,
        prev: Tensor | None = None,
        boundary: tuple[Tensor, Tensor, Tensor] | None = None,
        overlap: tuple[Tensor, Tensor, Tensor] | None = None,
        symmetric: bool = True,
    ) -> Tensor:
        """``(R, 122)`` bool Jacobian pattern of :meth:`residual_fn` with the same arguments (the union over the
        batch; rows in the order of the residual), for the coloured forward-mode Jacobian of ``hands.fitting``."""
        verts, kps, sph = self._dependencies()
        p = 2 * N_HAND

        def on(h: int, dep: Tensor) -> Tensor:  # (..., 61) of hand h -> (..., 122)
            out = torch.zeros(*dep.shape[:-1], p, dtype=torch.bool)
            out[..., h * N_HAND : (h + 1) * N_HAND] = dep
            return out

        root = [on(h, kps[0]) for h in range(2)]
        rows = []
        if cfg.use_dense:
            rows.append(torch.cat([on(h, verts).repeat_interleave(2, 0) for h in range(2)]))
        if cfg.use_sil and boundary is not None:
            bi = boundary[0]  # (B, 2, Nb)
            for h in range(2):
                rows.append(on(h, verts[bi[:, h]].any(0)))
        if cfg.use_key:
            rows.append(torch.cat([on(h, kps[list(FIT_KP)]).repeat_interleave(2, 0) for h in range(2)]))
        if cfg.use_intra:
            rows.append(torch.cat([on(h, verts) | root[h] for h in range(2)]))
        if cfg.use_inter:
            rows.append((root[0] | root[1])[None])
        eye = torch.eye(p, dtype=torch.bool)
        prev_t = prev if cfg.use_temporal else None
        if cfg.use_prior:
            rows.append(torch.cat([eye[0:10], eye[61:71], eye[10:55], eye[71:116]]))
            if symmetric:
                rows.append(eye[0:10] | eye[61:71])
        if prev_t is not None:
            rows.append(eye)
        if cfg.use_overlap and overlap is not None:
            pairs, mask, _ = overlap
            both = torch.cat([on(0, sph), on(1, sph)])  # (2S, 122) stacked spheres
            rows.append(both[pairs[..., 0]].any(0) | both[pairs[..., 1]].any(0))
        if cfg.use_scale:
            rows.append(torch.stack([on(h, torch.arange(N_HAND) < 10) for h in range(2)]))
        return torch.cat(rows)

    def _selections(self, x: Tensor, obs: Observations, K: np.ndarray, cfg: FitterConfig, sigmas: Tensor | None = None):
        """Boundary vertices (renders of the current estimates) and overlap pairs at ``x (B, 122)``; ``sigmas
        (B, 2, S)``: the overlap Gaussians' widths to reuse (``None``: from the radii of the current shape)."""
        boundary = overlap = None
        if not (cfg.use_sil or cfg.use_overlap or cfg.use_dense or cfg.use_intra):
            return boundary, overlap
        betas = split_params(x)[0]
        verts, centres = self.posed_meshes(x)
        if cfg.use_sil or cfg.use_dense or cfg.use_intra:
            verts = verts.numpy().astype(np.float64)
            sel = [
                select_boundary(v, self.faces, K, obs.width, obs.height, self.vidx, cfg.boundary_vertices)
                for v in verts
            ]
            boundary = (
                torch.as_tensor(np.stack([s[0] for s in sel])),
                torch.as_tensor(np.stack([s[1] for s in sel]), dtype=self.dtype),
                torch.as_tensor(np.stack([s[2] for s in sel])),
            )
        if cfg.use_overlap:
            with torch.no_grad():
                sig = self.overlap_sigmas(betas) if sigmas is None else sigmas
                pairs, mask = select_overlap_pairs(centres, sig, self.candidate_pairs, cfg.overlap_pairs)
            overlap = (pairs, mask, sig)
        return boundary, overlap

    def posed_meshes(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``x (B, 122)`` -> both hands' full meshes ``(B, 2, V, 3)`` and collision sphere centres ``(B, 2, S,
        3)``, metres (no gradient): one compiled pass (:func:`hands.papers.rgb2hands._fused.posed_forward`), or
        the model's forward and :class:`StackedPoser` without numba."""
        if _kernels_if_available() is None:
            betas, pose, go, tr = split_params(x)
            with torch.no_grad():
                out = self.model(betas=betas, pose=pose, global_orient=go, transl=tr)
                return out.vertices, self.poser(x).centres
        from hands.papers.rgb2hands import _fused

        consts = self._mesh_constants()
        b = x.shape[0]
        verts = torch.empty(b, 2, consts[4].shape[1], 3, dtype=self.dtype)
        centres = torch.empty(b, 2, consts[-1].shape[1], 3, dtype=self.dtype)
        xn = np.ascontiguousarray(x.detach().to(self.dtype).numpy())
        _fused.posed_forward(xn, *consts, verts.numpy(), centres.numpy())
        return verts, centres

    def _mesh_constants(self) -> tuple:
        """The model-side arguments of :func:`hands.papers.rgb2hands._fused.posed_forward`, made once."""
        if getattr(self, "_mesh_c", None) is not None:
            return self._mesh_c
        from hands.papers.rgb2hands import _kernels as kern

        ps, hands = self.poser, self.model.hands
        n = N_BETAS_FIT
        rest_dirs = torch.stack(
            [
                torch.cat([m.shapedirs[..., :n].reshape(-1, n).T, m.posedirs.reshape(-1, m.posedirs.shape[-1]).T])
                for m in hands
            ]
        )  # (2, 10 + 135, 3 V), column 3 v + axis
        sj, sw = kern.sparse_skin(torch.stack([m.lbs_weights for m in hands]).numpy())
        has_cor = bool(any(bool((m.posedirs != 0).any()) for m in hands))
        self._mesh_c = (
            np.ascontiguousarray(ps.rest.numpy()),
            np.ascontiguousarray(ps.jdirs.contiguous().numpy()),
            np.asarray(ps.parents, dtype=np.int64),
            np.ascontiguousarray(rest_dirs.numpy()),
            np.ascontiguousarray(torch.stack([m.v_template for m in hands]).numpy()),
            has_cor,
            sj,
            sw,
            np.ascontiguousarray(ps.rest_tip0.numpy()),
            np.ascontiguousarray(ps.rest_tipd.contiguous().numpy()),
            np.ascontiguousarray(ps.kp_index.numpy()),
            np.ascontiguousarray(ps.sph_w.numpy()),
            np.ascontiguousarray(ps.sph_j.numpy().astype(np.int64)),
        )
        return self._mesh_c

    def overlap_sigmas(self, betas: Tensor) -> Tensor:
        """``betas (B, 2, 10)`` -> ``(B, 2, S)`` the widths ``r / 3`` of the overlap Gaussians (energies docstring)."""
        with torch.no_grad():
            r = torch.stack([self.model.spheres[h].radii(betas[:, h].to(self.dtype)) for h in range(2)], 1)
        return r * SPHERE_TO_SIGMA

    @property
    def radius_lipschitz(self) -> float:
        """An upper bound of how fast any collision radius of either hand changes with the shape, metres per unit
        ``|beta|`` (:attr:`BoneSpheres.radius_lipschitz <hands.models.two_hands.BoneSpheres.radius_lipschitz>`)."""
        return max(sph.radius_lipschitz for sph in self.model.spheres)

    def solve_frame(
        self,
        x0: Tensor,
        obs: Observations,
        K: np.ndarray,
        prev: Tensor | None,
        cfg: FitterConfig | None = None,
        sigmas: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """``cfg.iterations`` LM iterations (in ``boundary_updates`` segments) from ``x0 (B, 122)``; then A.6.
        ``sigmas (B, 2, S)``: the overlap Gaussians' widths (:meth:`overlap_sigmas`; ``None``: from the start
        shape).

        Returns:
            ``x (B, 122)`` and the final energy ``(B,)`` (``sum lambda r^2``, before the recovery).
        """
        from hands.fitting import solve

        cfg = cfg or self.config
        k_t = torch.as_tensor(K, dtype=self.dtype)
        x = x0.to(self.dtype)
        n_seg = max(1, min(cfg.boundary_updates, cfg.iterations))
        its = [cfg.iterations // n_seg + (i < cfg.iterations % n_seg) for i in range(n_seg)]
        energy = None
        if sigmas is None and cfg.use_overlap:
            sigmas = self.overlap_sigmas(x.reshape(-1, 2, N_HAND)[..., :10])
        for n_it in its:
            boundary, overlap = self._selections(x, obs, K, cfg, sigmas)
            fn = self.residual_fn(obs, k_t, cfg, prev, boundary, overlap)
            jac = self._jacobian_mode(cfg, len(obs))
            pattern = None
            if jac == "analytic":
                jac = self.analytic_jacobian(obs, k_t, cfg, prev, boundary, overlap, with_residual=cfg.lookahead)
            elif cfg.jacobian.endswith("-sparse"):
                pattern = self.sparsity(cfg, prev, boundary, overlap)
            if jac == "central64":
                jac = self.central64_jacobian(obs, k_t, cfg, prev, boundary, overlap, pattern)
            res = solve(
                fn,
                x,
                jac_sparsity=pattern,
                iterations=n_it,
                jacobian=jac,
                mode=cfg.lm_mode,
                damping=cfg.weights.mu,
                ftol=0.0,
                xtol=0.0,
                lookahead=cfg.lookahead,
            )
            x, energy = res.x, 2.0 * res.cost
        if cfg.recovery:
            x = recover(x, cfg.weights.t_r, self.pose_mean)
        return x, energy

    # ---------------------------------------------------------------- initialisation
    def initialise(self, obs: Observations, K: np.ndarray) -> Tensor:
        """First-frame start ``(B, 122)`` (module docstring)."""
        from hands.fitting import solve

        b = len(obs)
        dt = self.dtype
        fx = float(K[0, 0])
        seg = obs.seg.numpy()
        x = torch.zeros(b, 2, N_HAND, dtype=dt)
        x[..., 10:55] = self.pose_mean
        depth = np.full((b, 2), np.nan)
        centroid = np.zeros((b, 2, 2))
        kuv = obs.key_uv.numpy().reshape(b, 2, 6, 2)
        kval = obs.key_valid.numpy().reshape(b, 2, 6)
        for i in range(b):
            for h in range(2):
                rr, cc = np.nonzero(seg[i] == h + 1)
                centroid[i, h] = (cc.mean(), rr.mean()) if rr.size else (K[0, 2], K[1, 2])
                if kval[i, h, 0] and kval[i, h, 1:].sum() >= 2:
                    reach = np.linalg.norm(kuv[i, h, 1:][kval[i, h, 1:]] - kuv[i, h, 0], axis=1).mean()
                    depth[i, h] = fx * self.mean_reach / max(reach, 1e-6)
            for h in range(2):
                if not np.isfinite(depth[i, h]):
                    depth[i, h] = depth[i, 1 - h] if np.isfinite(depth[i, 1 - h]) else 0.5
        rots = torch.as_tensor(_cube_rotations(), dtype=dt)  # (C, 3)
        c = rots.shape[0]
        xc = x[:, None].repeat(1, c, 1, 1)  # (B, C, 2, 61)
        xc[..., 55:58] = rots[None, :, None]
        flat = xc.reshape(b * c, 2, N_HAND)
        with torch.no_grad():
            out = self.model(
                betas=flat[..., :10].contiguous(),
                pose=flat[..., 10:55].contiguous(),
                global_orient=flat[..., 55:58].contiguous(),
            )
        kp9 = out.keypoints[:, :, 9].reshape(b, c, 2, 3)
        z = torch.as_tensor(depth, dtype=dt)[:, None, :]
        cen = torch.as_tensor(centroid, dtype=dt)[:, None]
        target = torch.stack(
            [(cen[..., 0] - K[0, 2]) * z / fx, (cen[..., 1] - K[1, 2]) * z / float(K[1, 1]), z.expand_as(cen[..., 0])],
            -1,
        )
        xc[..., 58:61] = target - kp9
        xflat = xc.reshape(b * c, 2 * N_HAND)
        idx = torch.arange(b).repeat_interleave(c)
        obs_c = obs.take(idx)
        init_cfg = replace(
            self.config,
            use_sil=False,
            use_intra=False,
            use_inter=False,
            use_overlap=False,
            use_temporal=False,
            use_scale=True,
            use_prior=True,
        )
        k_t = torch.as_tensor(K, dtype=dt)
        fn = self.residual_fn(obs_c, k_t, init_cfg, symmetric=False)
        jac = self._jacobian_mode(self.config, b * c, batch_only=True)
        sparse = self.config.jacobian.endswith("-sparse") and jac != "analytic"
        if jac == "analytic":
            jac = self.analytic_jacobian(obs_c, k_t, init_cfg, symmetric=False)
        res = solve(
            fn,
            xflat,
            iterations=self.config.init_iterations,
            jacobian=jac,
            jac_sparsity=self.sparsity(init_cfg, symmetric=False) if sparse else None,
            mode=self.config.lm_mode,
            damping=self.config.weights.mu,
            ftol=0.0,
            xtol=0.0,
        )
        xs = res.x
        cost_cfg = replace(init_cfg, use_prior=False, use_scale=False)
        with torch.no_grad():
            p = self.poser(xs)
            uv = project_k(p.vertices, k_t)
            rd = phi_dense(uv, obs_c, self.vidx_t, cost_cfg.weights).reshape(b * c, 2, -1)
            kp = project_k(p.keypoints[:, :, list(FIT_KP)].reshape(b * c, 12, 3), k_t)
            rk = phi_key(kp, obs_c, cost_cfg.weights).reshape(b * c, 2, -1)
            per_hand = (rd**2).sum(-1) + (rk**2).sum(-1)  # (B C, 2)
        best = per_hand.reshape(b, c, 2).argmin(1)  # (B, 2)
        xs = xs.reshape(b, c, 2, N_HAND)
        return torch.stack([xs[torch.arange(b), best[:, h], h] for h in range(2)], 1).reshape(b, 2 * N_HAND)


def _kernels_if_available():
    """The compiled loops (:mod:`hands.papers.rgb2hands._kernels`) or ``None`` when numba does not import."""
    from hands.papers.rgb2hands import _kernels

    return _kernels if _kernels.AVAILABLE else None


def recover(x: Tensor, t_r: float, pose_mean: Tensor | None = None) -> Tensor:
    """A.6: each hand's articulation whose distance from ``pose_mean (2, 45)`` (default 0) exceeds ``t_r`` is moved
    to distance ``t_r`` along the same direction (the closest pose inside the threshold). ``x (B, 122)``."""
    xh = x.reshape(x.shape[0], 2, N_HAND).clone()
    mean = torch.zeros(2, 45, dtype=x.dtype) if pose_mean is None else pose_mean.to(x.dtype)
    pose = xh[..., 10:55] - mean
    n = pose.norm(dim=-1, keepdim=True)
    xh[..., 10:55] = mean + torch.where(n > t_r, pose * (t_r / n.clamp_min(1e-12)), pose)
    return xh.reshape(x.shape[0], -1)


# the network outputs the fitter reads, in the order of prepare_observations' arguments
NET_FIELDS = ("seg_prob", "dense", "heat", "intra", "inter")


def _arrays(net_out) -> tuple[np.ndarray, ...]:
    if isinstance(net_out, dict):
        return tuple(np.asarray(net_out[n]) for n in NET_FIELDS)
    return tuple(np.asarray(getattr(net_out, n)) for n in NET_FIELDS)


def _check_k(K) -> np.ndarray:
    k = np.asarray(K, dtype=np.float64)
    if k.ndim == 3:
        if not np.allclose(k, k[:1]):
            raise ValueError("track: the camera must be fixed within a sequence (K differs between frames)")
        k = k[0]
    if k.shape != (3, 3):
        raise ValueError(f"track: K must be (3, 3) or (N, 3, 3), got {k.shape}")
    return k


def _solve_guarded(
    tr: Tracker,
    x0: Tensor,
    obs: Observations,
    k: np.ndarray,
    prev_t: Tensor | None,
    cfg: FitterConfig,
    sigmas: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """:meth:`Tracker.solve_frame` on the batch; if the energy is not finite at the start of some sequence (its
    previous estimate cannot be evaluated on this frame's observations, seen once without the temporal term), those
    sequences are solved one at a time and a sequence that still cannot start is re-initialised from this frame
    (:meth:`Tracker.initialise`, as on a first frame) — the spirit of the automatic recovery of A.6."""
    try:
        return tr.solve_frame(x0, obs, k, prev_t, cfg, sigmas)
    except ValueError as e:
        if "not finite at x0" not in str(e):
            raise
    xs, es = [], []
    for j in range(len(x0)):
        one = obs.take(slice(j, j + 1))
        prev = None if prev_t is None else prev_t[j : j + 1]
        try:
            x, en = tr.solve_frame(x0[j : j + 1], one, k, prev, cfg, None if sigmas is None else sigmas[j : j + 1])
        except ValueError as e:
            if "not finite at x0" not in str(e):
                raise
            x, en = tr.solve_frame(tr.initialise(one, k), one, k, None, cfg)
        xs.append(x)
        es.append(en)
    return torch.cat(xs), torch.cat(es)


def track_sequences(
    net_outs: list,
    K,
    config: FitterConfig,
    model,
    inits: list | None = None,
    tracker: Tracker | None = None,
    progress=None,
) -> list[FitResult]:
    """Track several sequences at once: frame ``t`` of every sequence that has one is one LM batch.

    Args:
        net_outs: per sequence a ``NetOutput`` (or a dict) with ``seg_prob (N, 3, H, W)``, ``dense (N, 3, H, W)``,
            ``heat (N, 12, H, W)``, ``intra (N, H, W)``, ``inter (N, H, W)`` (frames in time order; all sequences
            of one image size).
        K: ``(3, 3)`` intrinsics (or ``(N, 3, 3)``, all equal), pixels; the same camera for every sequence.
        config: :class:`FitterConfig`.
        model: :class:`~hands.models.two_hands.TwoHandModel`.
        inits: per sequence ``None`` or a ``(122,)`` start vector for its first frame (layout of
            :func:`~hands.papers.rgb2hands.energies.split_params`).
        tracker: a :class:`Tracker` to reuse (built from ``model`` and ``config`` otherwise).
        progress: called as ``progress(t + 1, T)`` after each time step.

    Returns:
        One :class:`FitResult` per sequence.
    """
    k = _check_k(K)
    if inits is not None and len(inits) != len(net_outs):
        raise ValueError(f"track_sequences: {len(inits)} inits for {len(net_outs)} sequences")
    tr = tracker or Tracker(model, config)
    cfg = config
    dt = tr.dtype
    n_seq = len(net_outs)
    if n_seq == 0:
        return []
    t0 = time.perf_counter()
    obs_all = []
    for no in net_outs:
        arrs = _arrays(no)
        obs_all.append(
            prepare_observations(
                *arrs,
                tr.features,
                tr.alpha,
                cfg.weights,
                cfg.key_subpixel,
                dtype=dt,
                psi_subpixel=cfg.psi_subpixel,
                vertices=tr.vidx,
            )
        )
    lengths = [len(o) for o in obs_all]
    prep_ms = 1e3 * (time.perf_counter() - t0) / max(sum(lengths), 1)
    t_max = max(lengths)
    xs = [torch.zeros(n, 2 * N_HAND, dtype=dt) for n in lengths]
    energy = [np.zeros(n) for n in lengths]
    runtime = [np.full(n, prep_ms) for n in lengths]
    sig_ref: list[Tensor | None] = [None] * n_seq
    beta_ref: list[Tensor | None] = [None] * n_seq
    for t in range(t_max):
        tic = time.perf_counter()
        live = [s for s in range(n_seq) if lengths[s] > t]
        obs = _stack([obs_all[s].take(slice(t, t + 1)) for s in live])
        if t == 0:
            given = [inits is not None and inits[s] is not None for s in live]
            x0 = torch.zeros(len(live), 2 * N_HAND, dtype=dt)
            if not all(given):
                x0 = tr.initialise(obs, k)
            for j, s in enumerate(live):
                if given[j]:
                    x0[j] = _init_vector(inits[s], dt)
            prev_t = None
        else:
            x0 = torch.stack([xs[s][t - 1] for s in live])
            prev_t = x0.clone()
        sigmas = None
        if cfg.use_overlap:  # the collision radii, refreshed when the shape moved (FitterConfig.radius_refresh)
            b0 = x0.reshape(-1, 2, N_HAND)[..., :10]
            stale = [
                j
                for j, s in enumerate(live)
                if sig_ref[s] is None or float((b0[j] - beta_ref[s]).norm(dim=-1).max()) > cfg.radius_refresh
            ]
            if stale:
                fresh = tr.overlap_sigmas(b0[stale])
                for i, j in enumerate(stale):
                    sig_ref[live[j]], beta_ref[live[j]] = fresh[i], b0[j].clone()
            sigmas = torch.stack([sig_ref[s] for s in live])
        x, e = _solve_guarded(tr, x0, obs, k, prev_t, cfg, sigmas)
        ms = 1e3 * (time.perf_counter() - tic) / len(live)
        for j, s in enumerate(live):
            xs[s][t] = x[j]
            energy[s][t] = float(e[j])
            runtime[s][t] += ms
        if progress is not None:
            progress(t + 1, t_max)
    results = []
    k_t = torch.as_tensor(k, dtype=dt)
    for s in range(n_seq):
        betas, pose, go, trn = split_params(xs[s])
        with torch.no_grad():
            out = tr.model(betas=betas, pose=pose, global_orient=go, transl=trn)
            kp2 = project_k(out.keypoints, k_t)
        results.append(
            FitResult(
                keypoints3d=out.keypoints.double().numpy(),
                keypoints2d=kp2.double().numpy(),
                betas=betas.double().numpy(),
                pose=pose.double().numpy(),
                global_orient=go.double().numpy(),
                transl=trn.double().numpy(),
                runtime_ms=runtime[s],
                missed=np.zeros(lengths[s], dtype=bool),
                energy=energy[s],
            )
        )
    return results


def _init_vector(init, dt: torch.dtype) -> Tensor:
    v = torch.as_tensor(np.asarray(init, dtype=np.float64), dtype=dt).reshape(-1)
    if v.numel() != 2 * N_HAND or not bool(torch.isfinite(v).all()):
        raise ValueError(f"track: init must be {2 * N_HAND} finite numbers (split_params layout), got {v.numel()}")
    return v


def _stack(parts: list[Observations]) -> Observations:
    names = ("seg", "psi_uv", "psi_valid", "q_intra", "sdf", "key_uv", "key_valid", "d_hand", "q_inter", "alpha")
    return Observations(
        **{n: torch.cat([getattr(p, n) for p in parts]) for n in names}, width=parts[0].width, height=parts[0].height
    )


def track_sequence(net_out, K, config: FitterConfig, model, init=None) -> FitResult:
    """Track the frames of ONE sequence in time order (:func:`track_sequences` with one sequence)."""
    return track_sequences([net_out], K, config, model, None if init is None else [init])[0]


def track_frames_online(net_out, K, config: FitterConfig, model, progress=None) -> FitResult:
    """One sequence in time order with a progress callback ``progress(done, total)`` (``hands track``)."""
    return track_sequences([net_out], K, config, model, progress=progress)[0]


def _take(net_out, index: np.ndarray) -> dict[str, np.ndarray]:
    return dict(zip(NET_FIELDS, (a[index] for a in _arrays(net_out)), strict=True))


def track_batch(net_out, frames, config: FitterConfig, model, tracker: Tracker | None = None) -> FitResult:
    """Track every sequence of a frame set, all sequences batched (:func:`track_sequences`).

    Args:
        net_out: network outputs of all ``N`` frames (``NetOutput`` or a dict of its five arrays).
        frames: the :class:`~hands.papers.rgb2hands.frames.TwoHandFrames` they belong to (``sequence``,
            ``frame`` order and ``K`` are read; every sequence is tracked from its own first frame).
        config: :class:`FitterConfig`.
        model: :class:`~hands.models.two_hands.TwoHandModel`.
        tracker: a :class:`Tracker` to reuse.

    Returns:
        One :class:`FitResult` of the ``N`` frames in the order of ``frames``.
    """
    seqs = frames.sequences()
    n = len(frames)
    if _arrays(net_out)[0].shape[0] != n:
        raise ValueError(f"track_batch: net_out has {_arrays(net_out)[0].shape[0]} frames, frames has {n}")
    ks = [_check_k(frames.K[idx]) for idx in seqs]
    if not all(np.allclose(k, ks[0]) for k in ks):
        raise ValueError("track_batch: sequences with different cameras (K) cannot share one batch")
    order = [idx[np.argsort(frames.frame[idx], kind="stable")] for idx in seqs]
    parts = track_sequences([_take(net_out, idx) for idx in order], ks[0], config, model, tracker=tracker)
    out = {}
    for f in (
        "keypoints3d",
        "keypoints2d",
        "betas",
        "pose",
        "global_orient",
        "transl",
        "runtime_ms",
        "missed",
        "energy",
    ):
        first = getattr(parts[0], f)
        arr = np.zeros((n, *first.shape[1:]), dtype=first.dtype)
        for idx, res in zip(order, parts, strict=True):
            arr[idx] = getattr(res, f)
        out[f] = arr
    return FitResult(**out)


def observation_arrays_from_truth(
    vertices: np.ndarray, keypoints: np.ndarray, K: np.ndarray, width: int, height: int, model
) -> dict[str, np.ndarray]:
    """Perfect network outputs rendered from true meshes (for tests and the benchmark; the table's oracle row
    uses ``NetOutput.from_frames``, which follows the same definitions).

    Args:
        vertices: ``(N, 2, V, 3)`` metres; keypoints: ``(N, 2, 21, 3)`` metres.
        K, width, height: the camera.
        model: :class:`~hands.models.two_hands.TwoHandModel` (faces, dense features).

    Returns:
        ``{"seg_prob" (N, 3, H, W) one-hot, "dense" (N, 3, H, W), "heat" (N, 12, H, W) Gaussians of radius
        0.07 x the longer edge of each hand's projected box (peak 1), "intra" (N, H, W), "inter" (N, H, W)}``
        float32, normalised by each pixel's hand palm length.
    """
    from hands.models.camera import project
    from hands.models.keypoints import palm_length
    from hands.render.two_hands import dense_features, render_two_hands

    feats = dense_features(model.right)
    faces = tuple(m.faces.numpy() for m in model.hands)
    n = vertices.shape[0]
    out = {
        "seg_prob": np.zeros((n, 3, height, width), np.float32),
        "dense": np.zeros((n, 3, height, width), np.float32),
        "heat": np.zeros((n, 12, height, width), np.float32),
        "intra": np.zeros((n, height, width), np.float32),
        "inter": np.zeros((n, height, width), np.float32),
    }
    yy, xx = np.mgrid[0:height, 0:width]
    for i in range(n):
        maps = render_two_hands(vertices[i], faces, K, width, height, feats, keypoints[i, :, 0])
        palm = palm_length(keypoints[i])  # (2,)
        for c in range(3):
            out["seg_prob"][i, c] = maps.seg == c
        out["dense"][i] = maps.dense.transpose(2, 0, 1)
        hand = np.clip(maps.seg.astype(int) - 1, 0, 1)
        fg = maps.seg > 0
        out["intra"][i] = np.where(fg, maps.rel_depth_m / palm[hand], 0.0)
        out["inter"][i] = np.where(fg, maps.inter_m / palm[hand], 0.0)
        uv = project(vertices[i], K)
        kuv = project(keypoints[i], K)
        for h in range(2):
            edge = float((uv[h].max(0) - uv[h].min(0)).max())
            sig = 0.07 * edge
            for j, kpi in enumerate(FIT_KP):
                d2 = (xx - kuv[h, kpi, 0]) ** 2 + (yy - kuv[h, kpi, 1]) ** 2
                out["heat"][i, 6 * h + j] = np.exp(-d2 / (2 * sig * sig))
    return out
