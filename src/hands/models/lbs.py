"""Linear blend skinning for MANO-format hand models (thesis section 3.4, eqs. 3.9-3.11).

Pure, batched torch functions in the style of smplx's ``lbs.py``. Every function works in float32 and
float64 and is differentiable; sizes (vertices ``V``, joints ``J``, shape coefficients ``K``) come from the
arguments, nothing assumes MANO's 778 vertices. Lengths are in metres, angles in radians.

Conventions (MANO / SMPL):
    * ``shapedirs`` and ``posedirs`` are stored as ``(V, 3, K)`` and ``(V, 3, P)`` like in the MANO file.
    * The pose feature of joint ``j >= 1`` is ``(R_j - I)`` flattened row-major, so ``P = 9 (J - 1)``.
    * ``parents[0] == -1`` and ``parents[j] < j`` (topologically sorted kinematic tree).
    * Rotations act on column vectors: ``x' = R x``; axis-angle becomes a matrix by
      :func:`hands.models.rotations.axis_angle_to_matrix` (the project's one Rodrigues formula).
"""

from __future__ import annotations

from functools import lru_cache

import torch

from hands.models.rotations import axis_angle_to_matrix

__all__ = [
    "batch_rigid_transform",
    "blend_shapes",
    "lbs",
    "pose_features",
    "skin_vertices",
    "transform_mat",
    "vertices2joints",
]


def blend_shapes(betas: torch.Tensor, shapedirs: torch.Tensor) -> torch.Tensor:
    """Shape blend shapes ``sum_n beta_n S_n`` (eq. 3.9).

    Args:
        betas: ``(B, K)`` shape coefficients (K may be smaller than the number of stored directions).
        shapedirs: ``(V, 3, K')`` per-vertex displacement basis in metres, ``K' >= K``.

    Returns:
        ``(B, V, 3)`` per-vertex displacements in metres.
    """
    if betas.dim() != 2 or shapedirs.dim() != 3 or shapedirs.shape[1] != 3:
        raise ValueError(
            f"blend_shapes expects betas (B, K) and shapedirs (V, 3, K), got {tuple(betas.shape)} "
            f"and {tuple(shapedirs.shape)}"
        )
    k = betas.shape[1]
    if k > shapedirs.shape[2]:
        raise ValueError(f"blend_shapes: {k} coefficients but only {shapedirs.shape[2]} shape directions")
    return torch.einsum("bk,vck->bvc", betas, shapedirs[:, :, :k])


def vertices2joints(j_regressor: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
    """Regress joint locations from vertices, ``J = R_J V``.

    Args:
        j_regressor: ``(J, V)`` dense joint regressor (rows usually sum to 1).
        vertices: ``(B, V, 3)`` vertices in metres.

    Returns:
        ``(B, J, 3)`` joint locations in metres.

    Example:
        >>> reg = torch.tensor([[0.5, 0.5, 0.0], [0.0, 0.0, 1.0]])  # joint 0: midpoint of vertices 0 and 1
        >>> vertices2joints(reg, torch.tensor([[[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, 0.01, 0.0]]]))
        tensor([[[0.0100, 0.0000, 0.0000],
                 [0.0000, 0.0100, 0.0000]]])
    """
    if j_regressor.dim() != 2 or vertices.dim() != 3 or vertices.shape[1] != j_regressor.shape[1]:
        raise ValueError(
            f"vertices2joints expects J_regressor (J, V) and vertices (B, V, 3), got "
            f"{tuple(j_regressor.shape)} and {tuple(vertices.shape)}"
        )
    return torch.einsum("jv,bvc->bjc", j_regressor, vertices)


def pose_features(rot_mats: torch.Tensor) -> torch.Tensor:
    """MANO pose-corrective features ``alpha(theta)`` of eq. 3.10: ``(R_j - I)`` for every non-root joint.

    Args:
        rot_mats: ``(B, J, 3, 3)`` local joint rotations (joint 0 = global orientation, excluded).

    Returns:
        ``(B, 9 (J - 1))`` features, joint-major, each ``(R_j - I)`` flattened row-major.
    """
    if rot_mats.dim() != 4 or rot_mats.shape[-2:] != (3, 3):
        raise ValueError(f"pose_features expects (B, J, 3, 3) rotations, got {tuple(rot_mats.shape)}")
    eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
    return (rot_mats[:, 1:] - eye).reshape(rot_mats.shape[0], -1)


def transform_mat(rot: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
    """Stack rotations and translations into homogeneous transforms.

    Args:
        rot: ``(N, 3, 3)`` rotations.
        trans: ``(N, 3)`` translations in metres.

    Returns:
        ``(N, 4, 4)`` transforms ``[[R, t], [0, 1]]``.
    """
    top = torch.cat([rot, trans[:, :, None]], dim=2)
    bottom = torch.zeros_like(top[:, :1, :])
    bottom[:, :, 3] = 1.0
    return torch.cat([top, bottom], dim=1)


@lru_cache(maxsize=32)
def _tree_levels(parents: tuple[int, ...]) -> tuple[tuple[tuple[int, ...], tuple[int, ...]], ...]:
    """Group the non-root joints of a kinematic tree by depth: ``((children, their parents), ...)``."""
    if not parents or parents[0] != -1:
        raise ValueError(f"kinematic tree must have parents[0] == -1, got {list(parents)}")
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        p = parents[j]
        if not 0 <= p < j:
            raise ValueError(f"kinematic tree must be topologically sorted (0 <= parents[j] < j), got {list(parents)}")
        depth[j] = depth[p] + 1
    levels = []
    for d in range(1, max(depth) + 1):
        children = tuple(j for j in range(len(parents)) if depth[j] == d)
        levels.append((children, tuple(parents[j] for j in children)))
    return tuple(levels)


def batch_rigid_transform(
    rot_mats: torch.Tensor, joints: torch.Tensor, parents: torch.Tensor | list[int] | tuple[int, ...]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward kinematics along the kinematic tree.

    The chain ``G_j = G_parent(j) [[R_j, J_j - J_parent(j)], [0, 1]]`` is evaluated one tree level at a time.

    Args:
        rot_mats: ``(B, J, 3, 3)`` local joint rotations (joint 0 = global orientation).
        joints: ``(B, J, 3)`` rest-pose joint locations in metres.
        parents: ``(J,)`` parent index of every joint, ``parents[0] == -1``, ``parents[j] < j``.

    Returns:
        ``posed_joints (B, J, 3)`` in metres and ``rel_transforms (B, J, 4, 4)``: the global transforms with
        the rest joint location removed, ``A_j = G_j [[I, -J_j], [0, 1]]``, which map rest-pose points to
        posed points (LBS-ready).
    """
    if rot_mats.dim() != 4 or joints.dim() != 3 or rot_mats.shape[:2] != joints.shape[:2]:
        raise ValueError(
            f"batch_rigid_transform expects rot_mats (B, J, 3, 3) and joints (B, J, 3), got "
            f"{tuple(rot_mats.shape)} and {tuple(joints.shape)}"
        )
    par = tuple(int(p) for p in (parents.tolist() if isinstance(parents, torch.Tensor) else parents))
    if len(par) != joints.shape[1]:
        raise ValueError(f"batch_rigid_transform: {len(par)} parents for {joints.shape[1]} joints")
    b, n = joints.shape[:2]
    rel_joints = joints.clone()
    rel_joints[:, 1:] = joints[:, 1:] - joints[:, list(par[1:])]
    local = transform_mat(rot_mats.reshape(-1, 3, 3), rel_joints.reshape(-1, 3)).reshape(b, n, 4, 4)
    chain = [None] * n
    chain[0] = local[:, 0]
    for children, pars in _tree_levels(par):
        parent_t = torch.stack([chain[p] for p in pars], dim=1)
        child_t = torch.matmul(parent_t, local[:, list(children)])
        for i, c in enumerate(children):
            chain[c] = child_t[:, i]
    transforms = torch.stack(chain, dim=1)
    posed_joints = transforms[:, :, :3, 3]
    # A_j = G_j - [0 | G_j [J_j; 0]]
    shift = torch.matmul(transforms[:, :, :3, :3], joints[..., None])[..., 0]
    rel_transforms = transforms.clone()
    rel_transforms[:, :, :3, 3] = transforms[:, :, :3, 3] - shift
    return posed_joints, rel_transforms


def skin_vertices(vertices: torch.Tensor, weights: torch.Tensor, rel_transforms: torch.Tensor) -> torch.Tensor:
    """Linear blend skinning ``v' = sum_j w_vj A_j v`` (eq. 3.11).

    Args:
        vertices: ``(B, V, 3)`` rest-pose (shaped and pose-corrected) vertices in metres.
        weights: ``(V, J)`` skinning weights, rows sum to 1.
        rel_transforms: ``(B, J, 4, 4)`` LBS-ready transforms from :func:`batch_rigid_transform`.

    Returns:
        ``(B, V, 3)`` posed vertices in metres.
    """
    b, n = rel_transforms.shape[:2]
    t = torch.matmul(weights, rel_transforms[:, :, :3, :].reshape(b, n, 12)).reshape(b, -1, 3, 4)
    return torch.einsum("bvij,bvj->bvi", t[..., :3], vertices) + t[..., 3]


def lbs(
    betas: torch.Tensor,
    pose: torch.Tensor,
    v_template: torch.Tensor,
    shapedirs: torch.Tensor,
    posedirs: torch.Tensor,
    j_regressor: torch.Tensor,
    parents: torch.Tensor | list[int] | tuple[int, ...],
    lbs_weights: torch.Tensor,
    pose2rot: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Full MANO/SMPL forward pass: shape blend shapes, pose correctives, forward kinematics, skinning.

    Args:
        betas: ``(B, K)`` shape coefficients.
        pose: ``(B, 3 J)`` axis-angle per joint (joint 0 = global orientation) if ``pose2rot``,
            else ``(B, J, 3, 3)`` rotation matrices.
        v_template: ``(V, 3)`` template in metres.
        shapedirs: ``(V, 3, K')`` shape basis, ``K' >= K``.
        posedirs: ``(V, 3, 9 (J - 1))`` pose-corrective basis.
        j_regressor: ``(J, V)`` joint regressor.
        parents: ``(J,)`` kinematic tree.
        lbs_weights: ``(V, J)`` skinning weights.
        pose2rot: whether ``pose`` is axis-angle.

    Returns:
        ``vertices (B, V, 3)``, ``joints (B, J, 3)`` (posed) and ``rel_transforms (B, J, 4, 4)``.
    """
    b = betas.shape[0]
    n_joints = j_regressor.shape[0]
    if pose2rot:
        if pose.dim() != 2 or pose.shape != (b, 3 * n_joints):
            raise ValueError(f"lbs expects pose (B, {3 * n_joints}) = ({b}, {3 * n_joints}), got {tuple(pose.shape)}")
        rot_mats = axis_angle_to_matrix(pose.reshape(b, n_joints, 3))  # Rodrigues, exact at 0
    else:
        if pose.shape != (b, n_joints, 3, 3):
            raise ValueError(f"lbs expects rotations ({b}, {n_joints}, 3, 3), got {tuple(pose.shape)}")
        rot_mats = pose
    v_shaped = v_template + blend_shapes(betas, shapedirs)  # eq. 3.9
    joints = vertices2joints(j_regressor, v_shaped)
    feats = pose_features(rot_mats)
    v_posed = v_shaped + torch.matmul(feats, posedirs.reshape(-1, posedirs.shape[-1]).T).reshape(b, -1, 3)  # 3.10
    posed_joints, rel_transforms = batch_rigid_transform(rot_mats, joints, parents)
    vertices = skin_vertices(v_posed, lbs_weights, rel_transforms)  # eq. 3.11
    return vertices, posed_joints, rel_transforms
