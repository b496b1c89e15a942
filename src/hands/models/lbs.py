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

Two entry points: :func:`lbs` (the readable reference: shape, joints, pose correctives, chain, skinning)
and the hot path :func:`prepare_lbs` once per model + :func:`lbs_prepared` per call (what
:class:`~hands.models.HandModel` runs; same results to ~1e-16 m in float64, tested against :func:`lbs`).
"""

from __future__ import annotations

from functools import lru_cache

import torch

from hands.models.rotations import axis_angle_to_matrix

__all__ = [
    "PreparedLBS",
    "batch_rigid_transform",
    "blend_shapes",
    "lbs",
    "lbs_prepared",
    "pose_features",
    "prepare_lbs",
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


# ---------------------------------------------------------------- the fast path (precomputed layouts)


class PreparedLBS:
    """Model arrays rearranged once for :func:`lbs_prepared` (the hot path of :class:`~hands.models.HandModel`).

    Joints are kept in *level order* (root, then every joint of depth 1, depth 2, ...; within a level by
    joint index), so each level of the kinematic chain is one batched matmul on a contiguous slice, and
    everything linear in the inputs is precomputed as two GEMM right-hand sides:

    * ``level_perm (J,)``: level-order position -> joint index; ``level_inv (J,)`` its inverse.
    * Shape and pose correctives are one GEMM: ``[betas (K), R_1..R_{J-1} flattened (level order)] @ basis +
      offset`` with ``basis (K + 9 (J-1), 3 V)`` and ``offset (3 V,)`` = the template minus the pose basis at
      ``R = I`` (so the features ``R_j - I`` need no subtraction); the vertices are *planar* (all x, all y,
      all z), so skinning is a multiply-and-sum over contiguous rows.
    * The joints are a second small GEMM: ``[transl (3), betas (K)] @ joint_t + joint0`` with ``joint_t
      (3 + K, 22 J + 12)``: the rest joints ``J(beta)`` in MANO order (``3 J``), then in level order the local chain
      offsets ``J_j(beta) - J_parent(j)(beta)`` with ``transl`` added to the root's (``3 J``) and the flattened
      ``[[I, -J_j(beta)], [0, 1]]`` (``16 J``) — ``J_regressor`` folded into the shape basis — and
      ``[0 | transl]`` flattened (12).
    * ``weights_t (J + 1, V)`` = ``lbs_weights`` transposed, rows in level order, plus a row ``1 - sum_j w_vj``
      that skins a pure-translation "joint" ``[0 | transl]`` (exact translation for weights that do not sum
      to exactly 1).
    * ``levels``: per depth ``d >= 1`` the level-order slice ``(start, stop)`` of its joints and the positions
      of their parents inside level ``d - 1`` (``None`` when they are exactly that level in order, or the root).

    All tensors have the dtype/device of the arrays passed to :func:`prepare_lbs`.
    """

    __slots__ = (
        "basis",
        "bottom",
        "level_inv",
        "level_perm",
        "levels",
        "n_betas",
        "n_joints",
        "joint0",
        "joint_t",
        "offset",
        "weights_t",
    )

    def tensors(self) -> dict[str, torch.Tensor]:
        """The tensor fields by name (to register them as buffers)."""
        return {k: getattr(self, k) for k in self.__slots__ if isinstance(getattr(self, k), torch.Tensor)}

    def with_tensors(self, tensors: dict[str, torch.Tensor]) -> PreparedLBS:
        """A copy whose tensor fields are replaced (e.g. by a module's moved/cast buffers)."""
        out = PreparedLBS()
        for k in self.__slots__:
            setattr(out, k, tensors.get(k, getattr(self, k)))
        return out


def prepare_lbs(
    v_template: torch.Tensor,
    shapedirs: torch.Tensor,
    posedirs: torch.Tensor,
    j_regressor: torch.Tensor,
    parents: torch.Tensor | list[int] | tuple[int, ...],
    lbs_weights: torch.Tensor,
) -> PreparedLBS:
    """Precompute the layouts of :class:`PreparedLBS` (same arguments and shapes as :func:`lbs`).

    The products (``J_regressor @ shapedirs`` etc.) are formed in float64 and cast back to the input dtype.
    """
    par = tuple(int(p) for p in (parents.tolist() if isinstance(parents, torch.Tensor) else parents))
    levels = _tree_levels(par)
    n, v = len(par), v_template.shape[0]
    if j_regressor.shape != (n, v) or lbs_weights.shape != (v, n) or posedirs.shape != (v, 3, 9 * (n - 1)):
        raise ValueError(
            f"prepare_lbs: inconsistent sizes J_regressor {tuple(j_regressor.shape)}, lbs_weights "
            f"{tuple(lbs_weights.shape)}, posedirs {tuple(posedirs.shape)} for {n} joints and {v} vertices"
        )
    dt, dev = v_template.dtype, v_template.device
    d64 = torch.float64
    order = [0] + [j for children, _ in levels for j in children]
    pos = {j: i for i, j in enumerate(order)}
    prep = PreparedLBS()
    prep.n_joints = n
    prep.level_perm = torch.tensor(order, dtype=torch.long, device=dev)
    prep.level_inv = torch.tensor([pos[j] for j in range(n)], dtype=torch.long, device=dev)
    feat_rows = torch.tensor([9 * (j - 1) + e for j in order[1:] for e in range(9)], dtype=torch.long, device=dev)
    # rest joints and chain offsets as linear functions of (transl, betas), in level order
    jr = j_regressor.to(d64)[order]  # (J, V) level order
    jt = v_template.to(d64)
    js = shapedirs.to(d64)
    k = js.shape[2]
    par_lvl = [pos[par[j]] if par[j] >= 0 else -1 for j in order]
    diff = torch.eye(n, dtype=d64, device=dev)
    for i, p in enumerate(par_lvl):
        if p >= 0:
            diff[i, p] -= 1.0
    j0 = jr @ jt  # (J, 3) level order
    jsd = torch.einsum("jv,vck->kjc", jr, js)  # (K, J, 3)
    inv_order = [pos[j] for j in range(n)]
    tr = torch.zeros(3, n, 3, dtype=d64, device=dev)
    tr[:, 0, :] = torch.eye(3, dtype=d64, device=dev)  # transl moves the root offset only
    # T(-J_j) = [[I, -J_j], [0, 1]] flattened (16 per joint): constant part and -J's shape part
    inv0 = torch.eye(4, dtype=d64, device=dev).repeat(n, 1, 1)
    inv0[:, :3, 3] = -j0
    inv_s = torch.zeros(k, n, 4, 4, dtype=d64, device=dev)
    inv_s[:, :, :3, 3] = -jsd
    joint_t = torch.cat(
        [
            torch.cat([torch.zeros(3, n, 3, dtype=d64, device=dev), tr], dim=1).reshape(3, -1),
            torch.zeros(3, n * 16, dtype=d64, device=dev),
        ],
        dim=1,
    )
    shape_part = torch.cat([jsd[:, inv_order].reshape(k, -1), (diff @ jsd).reshape(k, -1), inv_s.reshape(k, -1)], dim=1)
    joint_t = torch.cat([joint_t, shape_part], dim=0)  # (3 + K, J (3 + 3 + 16))
    # + 12 columns: the pure translation [0 | transl] as a flattened 3x4 (an extra "joint" for skinning)
    tvec = torch.zeros(3 + k, 3, 4, dtype=d64, device=dev)
    tvec[[0, 1, 2], [0, 1, 2], 3] = 1.0
    joint_t = torch.cat([joint_t, tvec.reshape(3 + k, 12)], dim=1)
    joint0 = torch.cat([j0[inv_order].reshape(-1), (diff @ j0).reshape(-1), inv0.reshape(-1)])
    joint0 = torch.cat([joint0, torch.zeros(12, dtype=d64, device=dev)])
    prep.joint_t = joint_t.to(dt).contiguous()
    prep.joint0 = joint0.to(dt)
    # shape and pose correctives in one GEMM: rows [betas (K), pose features (9 (J-1), level order)], columns
    # the planar vertices (3 V: all x, all y, all z)
    p_feat = posedirs.shape[2]
    vert = torch.cat(
        [
            shapedirs.to(d64).permute(2, 1, 0).reshape(k, 3 * v),
            posedirs.to(d64).permute(2, 1, 0).reshape(p_feat, 3 * v)[feat_rows],
        ]
    )
    prep.basis = vert.to(dt).contiguous()
    # the features are (R_j - I): the constant -I part moves into the offset, so the GEMM takes R_j as is
    eye_feat = torch.eye(3, dtype=d64, device=dev).reshape(-1).repeat(n - 1)
    prep.offset = (v_template.to(d64).T.reshape(-1) - eye_feat @ vert[k:]).to(dt)
    prep.n_betas = k
    # level-order rows + one row 1 - sum_j w_vj for the translation "joint" (exact transl where sum_j w != 1)
    deficit = 1.0 - lbs_weights.to(d64).sum(1)
    prep.weights_t = torch.cat([lbs_weights.to(d64).T[order], deficit[None]]).to(dt).contiguous()
    prep.bottom = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=dt, device=dev)
    out_levels = []
    start = 1
    prev = (0, 1)
    for children, pars in levels:
        stop = start + len(children)
        ppos = tuple(pos[p] - prev[0] for p in pars)
        identity = ppos == tuple(range(prev[1] - prev[0])) or prev == (0, 1)
        out_levels.append(((start, stop), None if identity else ppos))
        prev = (start, stop)
        start = stop
    prep.levels = tuple(out_levels)
    return prep


def lbs_prepared(
    prep: PreparedLBS,
    betas: torch.Tensor,
    pose: torch.Tensor,
    transl: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`lbs` on a :class:`PreparedLBS`, plus the translation and the shaped rest joints.

    Same results as :func:`lbs` followed by adding ``transl`` (to rounding: ~1e-16 m in float64), in about
    30 tensor operations (plus views) for any batch size: no Python loop over joints, shape + pose
    correctives as one GEMM and the joints as another, the chain composed one tree level at a time (one
    batched matmul per level), skinning as one ``(B, 12, J + 1) @ (J + 1, V)`` matmul over flattened 3x4
    transforms and three multiply-adds on planar coordinates. Differentiable and usable under ``torch.func``
    (``jacfwd``, ``jacrev``, ``vmap``; no op without a batching rule).

    Args:
        prep: from :func:`prepare_lbs` (its tensors' dtype/device are the computation's).
        betas: ``(B, K')`` shape coefficients, ``K' <= K``.
        pose: ``(B, 3 J)`` axis-angle per joint in radians (joint 0 = global orientation), MANO joint order, or
            ``(B, J, 3, 3)`` the local rotation matrices themselves (e.g. from a 6-D representation).
        transl: ``(B, 3)`` translation in metres, or ``None`` (zero).

    Returns:
        ``vertices (B, V, 3)``, posed ``joints (B, J, 3)``, ``rel_transforms (B, J, 4, 4)`` (translation
        included), the shaped rest joints ``J(beta) (B, J, 3)``, all metres in MANO joint order, and the posed
        joints in level order ``(B, J, 3)`` (a view; ``joints = that[:, prep.level_inv]``).
    """
    b, k = betas.shape
    n = prep.n_joints
    if pose.shape != (b, 3 * n) and pose.shape != (b, n, 3, 3):
        raise ValueError(f"lbs expects pose ({b}, {3 * n}) or rotations ({b}, {n}, 3, 3), got {tuple(pose.shape)}")
    if k > prep.n_betas:
        raise ValueError(f"lbs: {k} shape coefficients but only {prep.n_betas} shape directions")
    if transl is None:
        transl = betas.new_zeros(b, 3)
    if pose.dim() == 4:
        rot = pose.index_select(1, prep.level_perm)  # (B, J, 3, 3) level order
    else:
        rot = axis_angle_to_matrix(pose.reshape(b, n, 3).index_select(1, prep.level_perm))
    if k < prep.n_betas:
        betas = torch.nn.functional.pad(betas, (0, prep.n_betas - k))  # zero rows: the same sums
    # [transl, betas, R_1..R_{J-1} flattened]; the pose features (R_j - I) of eq. 3.10 have their -I in offset
    x = torch.cat([transl, betas, rot[:, 1:].reshape(b, -1)], dim=1)
    v_posed = torch.addmm(prep.offset, x[:, 3:], prep.basis).reshape(b, 1, 3, -1)  # eqs. 3.9-3.10, planar
    jj = torch.addmm(prep.joint0, x[:, : 3 + prep.n_betas], prep.joint_t)
    rest, offsets, inv, tvec = jj[:, : 3 * n], jj[:, 3 * n : 6 * n], jj[:, 6 * n : 22 * n], jj[:, 22 * n :]
    # local transforms [[R_j, J_j - J_parent(j)], [0, 1]] (root: [R_0, J_0 + transl]), 4x4
    local = torch.cat([torch.cat([rot, offsets.reshape(b, n, 3, 1)], dim=3), prep.bottom.expand(b, n, 1, 4)], dim=2)
    chain = [local[:, :1]]  # global transforms G, per level
    for (start, stop), ppos in prep.levels:
        parent = chain[-1] if ppos is None else chain[-1][:, list(ppos)]
        chain.append(torch.matmul(parent, local[:, start:stop]))
    g = torch.cat(chain, dim=1)  # (B, J, 4, 4) level order
    a = torch.matmul(g, inv.reshape(b, n, 4, 4))  # A_j = G_j [[I, -J_j], [0, 1]]
    # skinning, eq. 3.11: per vertex T = sum_j w_vj A_j[:3] as 12 planes (B, 3, 4, V), then T [v; 1]
    a12 = torch.cat([a.reshape(b, n, 16)[:, :, :12], tvec[:, None]], dim=1)  # + the translation "joint"
    t = torch.matmul(a12.transpose(1, 2), prep.weights_t).reshape(b, 3, 4, -1)
    t0, t1, t2, t3 = t.unbind(2)
    x, y, z = v_posed.unbind(2)
    # (out of place: vmap/jacfwd have batching rules for addcmul, not for addcmul_)
    out = torch.addcmul(torch.addcmul(torch.addcmul(t3, t0, x), t1, y), t2, z)
    vertices = out.transpose(1, 2).contiguous()
    joints_lvl = g[:, :, :3, 3]
    joints = joints_lvl.index_select(1, prep.level_inv)
    return vertices, joints, a.index_select(1, prep.level_inv), rest.reshape(b, n, 3), joints_lvl
