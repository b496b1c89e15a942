"""The hand model layer: a thin ``torch.nn.Module`` holding a MANO-format model's buffers (thesis section 3.4).

The forward is :func:`hands.models.lbs.lbs_prepared` (differentiable, ``torch.func``-traceable). For plain CPU
tensors (no gradient to record, no ``torch.func`` transform: inference, evaluation, the fitters' selections) it
takes a compiled path instead when numba imports (:mod:`hands.models._lbs_compiled`: the same GEMMs in torch, the
rotations, the chain and the per-vertex transforms in compiled loops; equal to the torch path to rounding, 2-4x
faster than smplx's MANO layer, ``benchmarks/bench_lbs.py``). So the same call may differ in the last bits (~1e-16
m in float64) between a plain and a gradient-recording evaluation; compare such results with a tolerance, or make
both through the same path (``hands.models.hand_model._COMPILED = False`` turns the compiled path off).

Example:
    >>> model = load_hand_model("builtin", side="right")
    >>> out = model(betas=torch.zeros(2, 10), pose=torch.zeros(2, 45))
    >>> tuple(out.vertices.shape) == (2, model.n_vertices, 3), tuple(out.keypoints.shape)
    (True, (2, 21, 3))
    >>> torch.allclose(out.keypoints[:, 0], out.joints[:, 0])  # keypoint 0 is the wrist, MANO's joint 0
    True
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hands.errors import ModelFileError
from hands.models.keypoints import KP21_FROM_MANO16, TIP_KP21
from hands.models.lbs import lbs_prepared, prepare_lbs
from hands.models.mano_io import HandModelData, hand_model_id, load_hand_model_data
from hands.models.rotations import axis_angle_to_matrix

__all__ = ["HandModel", "HandModelData", "HandOutput", "hand_model_id", "load_hand_model"]

POSE_SPACES = ("axis-angle", "pca")


@dataclass
class HandOutput:
    """Output of :class:`HandModel`, metres, in the model's (camera or world) frame.

    Attributes:
        vertices: ``(B, V, 3)`` posed mesh vertices.
        joints: ``(B, 16, 3)`` posed joints, MANO order.
        keypoints: ``(B, 21, 3)`` wrist, thumb, index, middle, ring, pinky (base..tip).
        transforms: ``(B, 16, 4, 4)`` LBS-ready joint transforms (``A_j``: rest-pose point of the shaped
            template -> posed point, global orientation and translation included).
        rest_joints: ``(B, 16, 3)`` shaped rest-pose joints ``J(beta)``.
        full_pose: ``(B, 48)`` axis-angle actually applied (global orientation + 45 articulation).
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    keypoints: torch.Tensor
    transforms: torch.Tensor
    rest_joints: torch.Tensor | None = None
    full_pose: torch.Tensor | None = None


def _reprepare_lbs(module: HandModel, _incompatible) -> None:
    """Load-state-dict post hook: rebuild the LBS layouts (a module-level function, so the model pickles)."""
    module._prepare_lbs()


_COMPILED = True  # the compiled inference path of HandModel.forward (_compiled_ok)


def _compiled_ok(*tensors: torch.Tensor) -> bool:
    """Whether :meth:`HandModel.forward` may take its compiled path (:mod:`hands.models._lbs_compiled`):
    :func:`hands._numba.plain_cpu` tensors."""
    from hands._numba import plain_cpu

    return _COMPILED and plain_cpu(*tensors)


def _compiled_constants(prep, model) -> tuple:
    """Index arrays of the compiled path, from a :class:`~hands.models.lbs.PreparedLBS`: level order, parents in
    level positions, MANO joint -> level position, the fingertips and the keypoint order."""
    order = prep.level_perm.tolist()
    pos = {j: i for i, j in enumerate(order)}
    parents = model._parents_tuple
    parents_lvl = np.array([pos[parents[j]] if parents[j] >= 0 else -1 for j in order], dtype=np.int64)
    return (
        prep.level_perm.numpy().astype(np.int64),
        parents_lvl,
        prep.level_inv.numpy().astype(np.int64),
        model.fingertip_ids.numpy().astype(np.int64),
        model._kp_index.numpy().astype(np.int64),
    )


def _batch_size(*tensors: torch.Tensor | None) -> int:
    sizes = {t.shape[0] for t in tensors if t is not None}
    if len(sizes) > 1:
        raise ValueError(f"HandModel: inconsistent batch sizes {sorted(sizes)}")
    return sizes.pop() if sizes else 1


class HandModel(nn.Module):
    """MANO-format hand model: ``(betas, pose, global_orient, transl) -> HandOutput``.

    Buffers (in ``dtype``): ``v_template (V, 3)``, ``shapedirs (V, 3, K)``, ``posedirs (V, 3, 135)``,
    ``J_regressor (16, V)``, ``lbs_weights (V, 16)``, ``parents (16,)`` long, ``faces (F, 3)`` long,
    ``fingertip_ids (5,)`` long, and when present ``hands_components (N, 45)``, ``hands_mean (45,)``,
    ``sphere_centers_rest (S, 3)``, ``sphere_radii (S,)``, ``sphere_joints (S,)``.

    Args:
        data: the model arrays.
        dtype: float dtype of the buffers and outputs.
        pose_space: ``"axis-angle"``: ``pose`` is the full 45-d articulation (MANO's ``hands_mean`` is NOT
            added, i.e. MANO's "flat hand mean"); ``"pca"``: ``pose`` is ``(B, N)`` PCA coefficients,
            articulation = ``hands_mean + pose @ hands_components[:N]`` as in MANO.
    """

    def __init__(self, data: HandModelData, dtype: torch.dtype = torch.float32, pose_space: str = "axis-angle"):
        super().__init__()
        if pose_space not in POSE_SPACES:
            raise ValueError(f"pose_space must be one of {POSE_SPACES}, got {pose_space!r}")
        if pose_space == "pca" and data.hands_components is None:
            raise ModelFileError(f"{data.source}: pose_space='pca' needs hands_components/hands_mean in the file")
        self.data = data
        self.pose_space = pose_space

        def buf(name: str, a: np.ndarray | None, kind: torch.dtype) -> None:
            self.register_buffer(name, None if a is None else torch.tensor(np.asarray(a), dtype=kind))

        buf("v_template", data.v_template, dtype)
        buf("shapedirs", data.shapedirs, dtype)
        buf("posedirs", data.posedirs, dtype)
        buf("J_regressor", data.J_regressor, dtype)
        buf("lbs_weights", data.weights, dtype)
        buf("parents", data.parents, torch.long)
        buf("faces", data.f, torch.long)
        buf("fingertip_ids", data.fingertip_ids, torch.long)
        buf("hands_components", data.hands_components, dtype)
        buf("hands_mean", data.hands_mean, dtype)
        buf("sphere_centers_rest", data.sphere_centers, dtype)
        buf("sphere_radii", data.sphere_radii, dtype)
        buf("sphere_joints", data.sphere_joints, torch.long)
        # J(0): rest joints of the mean shape (sphere centres are given relative to it).
        self.register_buffer("rest_joints_mean", self.J_regressor @ self.v_template)
        # J(beta) = J(0) + (J_regressor S) beta, precomputed (16, 3, K)
        self.register_buffer("joint_shapedirs", torch.einsum("jv,vck->jck", self.J_regressor, self.shapedirs))
        self._parents_tuple = tuple(int(p) for p in data.parents)
        self._prepare_lbs()
        # loading a state dict replaces the model arrays: derive the hot path's layouts from them again
        self.register_load_state_dict_post_hook(_reprepare_lbs)
        kp_idx = [j if j >= 0 else 16 + TIP_KP21.index(k) for k, j in enumerate(KP21_FROM_MANO16)]
        self.register_buffer("_kp_index", torch.tensor(kp_idx, dtype=torch.long), persistent=False)

    def _prepare_lbs(self) -> None:
        """(Re)build the LBS hot path's layouts (:class:`hands.models.lbs.PreparedLBS`) from the model buffers.

        They are non-persistent buffers (so ``.to()`` moves/casts them); call this after changing the model
        arrays in place.
        """
        prep = prepare_lbs(
            self.v_template, self.shapedirs, self.posedirs, self.J_regressor, self._parents_tuple, self.lbs_weights
        )
        self._lbs_prep = prep
        self._lbs_names = tuple(prep.tensors())
        for name, t in prep.tensors().items():
            self.register_buffer(f"_lbs_{name}", t, persistent=False)

    @property
    def n_vertices(self) -> int:
        """Number of vertices ``V``."""
        return int(self.v_template.shape[0])

    @property
    def n_betas(self) -> int:
        """Number of shape coefficients ``K``."""
        return int(self.shapedirs.shape[2])

    @property
    def side(self) -> str:
        """``"right"`` or ``"left"``."""
        return self.data.side

    def articulation(self, pose: torch.Tensor) -> torch.Tensor:
        """45-d axis-angle articulation from the ``pose`` argument.

        Args:
            pose: ``(B, 45)`` axis-angle (``pose_space="axis-angle"``) or ``(B, N)`` PCA coefficients.

        Returns:
            ``(B, 45)`` axis-angle of joints 1..15, radians.
        """
        if self.pose_space == "axis-angle":
            if pose.dim() != 2 or pose.shape[1] != 45:
                raise ValueError(f"HandModel: pose must be (B, 45) axis-angle, got {tuple(pose.shape)}")
            return pose
        n = self.hands_components.shape[0]
        if pose.dim() != 2 or not 1 <= pose.shape[1] <= n:
            raise ValueError(f"HandModel: pca pose must be (B, N) with 1 <= N <= {n}, got {tuple(pose.shape)}")
        return self.hands_mean + pose @ self.hands_components[: pose.shape[1]]

    def forward(
        self,
        betas: torch.Tensor | None = None,
        pose: torch.Tensor | None = None,
        global_orient: torch.Tensor | None = None,
        transl: torch.Tensor | None = None,
        rotations: torch.Tensor | None = None,
    ) -> HandOutput:
        """Pose and shape the hand.

        Args:
            betas: ``(B, K')`` shape coefficients, ``K' <= K`` (zeros by default). Inputs are cast to the
                model's dtype and device.
            pose: ``(B, 45)`` articulation axis-angle (radians) or ``(B, N)`` PCA coefficients (zeros by default;
                in pca space zeros mean ``hands_mean``).
            global_orient: ``(B, 3)`` root axis-angle (zeros by default).
            transl: ``(B, 3)`` translation in metres (zeros by default).
            rotations: ``(B, 16, 3, 3)`` local joint rotation matrices (root first, MANO joint order) instead of
                ``pose`` and ``global_orient`` (which must then be None); the output's ``full_pose`` is None.

        Returns:
            :class:`HandOutput`.
        """
        if rotations is not None and (pose is not None or global_orient is not None):
            raise ValueError("HandModel: give either rotations or pose/global_orient, not both")
        b = _batch_size(betas, pose, global_orient, transl, rotations)
        prep = self._lbs_prep
        if prep.basis is not self._lbs_basis:  # buffers moved/cast (.to) or swapped (functional_call)
            prep = self._lbs_prep = prep.with_tensors({k: getattr(self, f"_lbs_{k}") for k in self._lbs_names})
        dt, dev = prep.basis.dtype, prep.basis.device

        def zeros(n: int) -> torch.Tensor:
            return torch.zeros(b, n, dtype=dt, device=dev)

        betas, pose, global_orient, transl = (
            t if t is None or (t.dtype == dt and t.device == dev) else t.to(dtype=dt, device=dev)
            for t in (betas, pose, global_orient, transl)
        )
        if rotations is not None and (rotations.dtype != dt or rotations.device != dev):
            rotations = rotations.to(dtype=dt, device=dev)
        betas = zeros(prep.n_betas) if betas is None else betas
        if betas.dim() != 2 or betas.shape[1] > prep.n_betas:
            raise ValueError(f"HandModel: betas must be (B, K<={prep.n_betas}), got {tuple(betas.shape)}")
        if pose is None:
            pose = zeros(45 if self.pose_space == "axis-angle" else self.hands_components.shape[0])
        global_orient = zeros(3) if global_orient is None else global_orient
        transl = zeros(3) if transl is None else transl
        for name, t in (("global_orient", global_orient), ("transl", transl)):
            if t.dim() != 2 or t.shape[1] != 3:
                raise ValueError(f"HandModel: {name} must be (B, 3), got {tuple(t.shape)}")
        if rotations is None:
            full_pose = torch.cat([global_orient, self.articulation(pose)], dim=1)
        else:
            full_pose = None
            if rotations.shape != (b, prep.n_joints, 3, 3):
                raise ValueError(
                    f"HandModel: rotations must be (B, {prep.n_joints}, 3, 3), got {tuple(rotations.shape)}"
                )
        if rotations is None and _compiled_ok(prep.basis, betas, full_pose, transl):
            return self._forward_compiled(prep, betas, full_pose, transl)
        lbs_pose = full_pose if rotations is None else rotations
        vertices, joints, transforms, rest_joints, _ = lbs_prepared(prep, betas, lbs_pose, transl)
        keypoints = torch.cat([joints, vertices.index_select(1, self.fingertip_ids)], dim=1).index_select(
            1, self._kp_index
        )
        return HandOutput(vertices, joints, keypoints, transforms, rest_joints=rest_joints, full_pose=full_pose)

    def _forward_compiled(self, prep, betas, full_pose, transl) -> HandOutput:
        """:meth:`forward` through :mod:`hands.models._lbs_compiled` (plain CPU tensors; same results to
        rounding): the three GEMMs of :func:`~hands.models.lbs.lbs_prepared` in torch, the rotations, the chain
        and the per-vertex transform compiled."""
        from hands.models import _lbs_compiled as comp

        consts = getattr(self, "_compiled_consts", None)
        if consts is None or consts[0] is not prep:
            consts = self._compiled_consts = (prep, *_compiled_constants(prep, self))
        _, level_perm, parents_lvl, level_inv, tips, kp_index = consts
        b, n, k = betas.shape[0], prep.n_joints, prep.n_betas
        dt = prep.basis.dtype
        rot = torch.empty(b, n, 3, 3, dtype=dt)
        x = torch.empty(b, 3 + k + 9 * (n - 1), dtype=dt)
        comp.rotations_and_features(
            np.ascontiguousarray(full_pose.detach().reshape(b, n, 3).numpy()),
            level_perm,
            np.ascontiguousarray(transl.detach().numpy()),
            np.ascontiguousarray(betas.detach().numpy()),
            k,
            rot.numpy(),
            x.numpy(),
        )
        v_posed = torch.addmm(prep.offset, x[:, 3:], prep.basis)  # (B, 3 V) planar, eqs. 3.9-3.10
        jj = torch.addmm(prep.joint0, x[:, : 3 + k], prep.joint_t)
        nv = v_posed.shape[1] // 3
        a12 = torch.empty(b, n + 1, 12, dtype=dt)
        joints = torch.empty(b, n, 3, dtype=dt)
        transforms = torch.empty(b, n, 4, 4, dtype=dt)
        comp.chain(rot.numpy(), jj.numpy(), parents_lvl, level_inv, a12.numpy(), joints.numpy(), transforms.numpy())
        t = torch.matmul(a12.transpose(1, 2), prep.weights_t)  # (B, 12, V) skinning, eq. 3.11
        vertices = torch.empty(b, nv, 3, dtype=dt)
        keypoints = torch.empty(b, kp_index.shape[0], 3, dtype=dt)
        comp.skin(t.numpy(), v_posed.numpy(), joints.numpy(), tips, kp_index, vertices.numpy(), keypoints.numpy())
        rest = jj[:, : 3 * n].reshape(b, n, 3)
        return HandOutput(vertices, joints, keypoints, transforms, rest_joints=rest, full_pose=full_pose)

    def sphere_centers(self, output: HandOutput) -> torch.Tensor:
        """Posed collision/SoG sphere centres.

        Each rest centre ``c_s`` (template coordinates, mean shape) is shifted by its joint's shape offset
        ``J_j(beta) - J_j(0)`` and then moved by its joint's LBS transform: ``A_j [c_s + J_j(beta) - J_j(0); 1]``.

        Args:
            output: a :class:`HandOutput` of this model.

        Returns:
            ``(B, S, 3)`` centres in metres (radii: ``self.sphere_radii`` ``(S,)``).

        Raises:
            ModelFileError: the model file has no spheres.
        """
        if self.sphere_centers_rest is None:
            raise ModelFileError(
                f"{self.data.source}: this hand model has no sphere_centers/sphere_radii/sphere_joints "
                "(only the built-in model ships them)"
            )
        j = self.sphere_joints
        offset = output.rest_joints[:, j] - self.rest_joints_mean[j]
        c = self.sphere_centers_rest + offset  # (B, S, 3)
        a = output.transforms[:, j]  # (B, S, 4, 4)
        return torch.einsum("bsij,bsj->bsi", a[..., :3, :3], c) + a[..., :3, 3]

    def rotation_matrices(self, output: HandOutput) -> torch.Tensor:
        """Local joint rotations of an output: ``(B, 16, 3, 3)``."""
        return axis_angle_to_matrix(output.full_pose.reshape(-1, 16, 3))


def load_hand_model(
    source: str | Path = "builtin",
    side: str = "right",
    dtype: torch.dtype = torch.float32,
    pose_space: str = "axis-angle",
) -> HandModel:
    """Load a MANO-format hand model as a :class:`HandModel`.

    Args:
        source: ``"builtin"`` (packaged procedural hand), a MANO ``.pkl`` / ``.npz`` file, or a folder with
            ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``.
        side: ``"right"`` or ``"left"`` (the left hand is the mirrored right one unless a left file is given).
        dtype: ``torch.float32`` or ``torch.float64``.
        pose_space: ``"axis-angle"`` or ``"pca"`` (see :class:`HandModel`).

    Returns:
        The model (on CPU; move it with ``.to(device)``).

    Raises:
        ModelFileError: missing, corrupt, unsafe or malformed model file.
    """
    return HandModel(load_hand_model_data(source, side), dtype=dtype, pose_space=pose_space)
