"""The textured hand model layer and the self-supervised photometric loss (thesis section 7.3.2, Eq. 7.7).

:class:`TexturedHand` maps MANO-style parameters ``(betas, pose, global_orient, transl)`` and a texture (the
decoded appearance ``t(alpha)`` of the parametric texture model, or any ``(S, S, 3)`` image in the hand's UV
atlas) to a shaded RGB image:

1. pose the hand (LBS, :class:`hands.models.hand_model.HandModel`, differentiable);
2. decide visibility WITHOUT gradient: the vectorised z-buffer rasteriser (:func:`hands.render.render_buffers`,
   backend ``"raster"``) gives each pixel's face id;
3. for that fixed visibility recompute each covered pixel's barycentric coordinates differentiably (the
   ray-triangle hit of :func:`hands.render.differentiable.ray_triangle_torch`, perspective-correct);
4. interpolate per pixel the UV (through ``uv_faces``, so seams are kept), the 3D position and the vertex normal;
5. sample the texture bilinearly (``torch.nn.functional.grid_sample``, UV convention :func:`uv_to_grid`);
6. shade with one fixed point light (:class:`PointLight`: ambient + Lambert).

Gradients reach ``betas``, ``pose``, ``global_orient``, ``transl`` (through the barycentrics, the UVs, positions
and normals) and the texture (so the texture parameters ``alpha`` through a linear decode). Visibility (which
pixels the hand covers, occlusions) is held fixed, as with any rasteriser without soft edges: the silhouette
itself carries no gradient.

Conventions: camera frame and pixel centres as in :mod:`hands.render.raycast` (OpenCV: x right, y down,
z forward, metres; pixel ``(row r, column c)`` at ``(u, v) = (c, r)``). Texture: ``(S, S, 3)`` RGB in ``[0, 1]``,
row 0 = ``v = 1`` (see :func:`uv_to_grid`). The thesis renders with a scaled orthographic camera; the layer takes
pinhole intrinsics ``K`` by default and the scaled orthographic camera with ``orthographic=True``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hands.models.hand_model import HandModel
from hands.render.differentiable import ray_triangle_torch
from hands.render.raycast import render_buffers

__all__ = ["DEFAULT_LIGHT", "PointLight", "RenderOutput", "TexturedHand", "photometric_loss", "uv_to_grid"]


@dataclass(frozen=True)
class PointLight:
    """One point light in the camera frame; colour = albedo * (ambient + diffuse * max(0, n . l)).

    ``n`` is the unit (interpolated, outward) surface normal and ``l`` the unit direction from the surface point
    to the light. No distance fall-off (the hand spans a few centimetres at tens of centimetres from the light)
    and no specular term: the thesis assumes "illumination from a single fixed point source" (section 7.3.2).
    Faces turned away from the light get the ambient term only. With ``ambient + diffuse = 1`` a surface facing
    the light shows its albedo unchanged, so shaded colours stay in ``[0, 1]``.

    Attributes:
        position: ``(3,)`` light position in the camera frame, metres.
        ambient: ambient intensity (unitless, multiplies the albedo).
        diffuse: Lambertian intensity (unitless).
    """

    position: tuple[float, float, float] = (0.0, -0.1, 0.0)
    ambient: float = 0.4
    diffuse: float = 0.6


# The layer's fixed light: 10 cm above the camera centre (camera y points down), ambient 0.4, Lambert 0.6.
DEFAULT_LIGHT = PointLight()


class RenderOutput(NamedTuple):
    """Output of :class:`TexturedHand` for ``B`` images of ``H x W`` pixels.

    Attributes:
        image: ``(B, H, W, 3)`` shaded RGB (the model's float dtype), 0 on background; differentiable.
        mask: ``(B, H, W)`` bool, True where the hand is visible (the rasteriser's coverage).
        face_id: ``(B, H, W)`` int64 visible face index into ``hand_model.faces``, -1 on background.
        bary: ``(B, H, W, 3)`` barycentric coordinates of each pixel's ray on its face (differentiable
            w.r.t. the vertices), 0 on background.
    """

    image: torch.Tensor
    mask: torch.Tensor
    face_id: torch.Tensor
    bary: torch.Tensor


def uv_to_grid(uv: torch.Tensor) -> torch.Tensor:
    """UV atlas coordinates -> ``grid_sample`` coordinates (``align_corners=False``): the texture's v flip.

    The texture convention of chapter 7 (and of :func:`hands.render.attributes.bilinear_sample` /
    :func:`hands.render.differentiable.texture_sample_torch`): a texture is an ``(S, S, C)`` image whose row 0
    is the top, ``v = 1``; texel ``(row r, column c)`` has its centre at ``u = (c + 0.5) / S``,
    ``v = 1 - (r + 0.5) / S``. ``grid_sample`` addresses ``x = -1`` at the left edge of column 0 and ``y = -1``
    at the top edge of row 0, hence ``x = 2 u - 1`` and ``y = 1 - 2 v``.

    Args:
        uv: ``(..., 2)`` UV coordinates, ``[0, 1]`` inside the atlas.

    Returns:
        ``(..., 2)`` ``(x, y)`` in ``[-1, 1]``, same dtype.
    """
    return torch.stack([2.0 * uv[..., 0] - 1.0, 1.0 - 2.0 * uv[..., 1]], dim=-1)


def _shape_error(name: str, expected: str, t: torch.Tensor) -> ValueError:
    return ValueError(f"TexturedHand: {name} must have shape {expected}, got {tuple(t.shape)}")


def _image_size(image_px: int | tuple[int, int]) -> tuple[int, int]:
    """``(H, W)`` from an int (square) or a pair."""
    hw = (image_px, image_px) if isinstance(image_px, (int, np.integer)) else tuple(image_px)
    if len(hw) != 2 or not all(isinstance(n, (int, np.integer)) and n > 0 for n in hw):
        raise ValueError(f"TexturedHand: image_px must be a positive int or (H, W), got {image_px!r}")
    return int(hw[0]), int(hw[1])


def vertex_normals_torch(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals (torch version of :func:`hands.render.attributes.vertex_normals`).

    Args:
        vertices: ``(B, V, 3)`` positions, metres.
        faces: ``(F, 3)`` long, counter-clockwise seen from outside.

    Returns:
        ``(B, V, 3)`` unit outward normals (zero for vertices in no face).
    """
    b, nf = vertices.shape[0], faces.shape[0]
    tri = vertices.index_select(1, faces.reshape(-1)).reshape(b, nf, 3, 3)
    face_n = torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])  # length = 2 area
    normals = torch.zeros_like(vertices)
    for k in range(3):
        normals = normals.index_add(1, faces[:, k], face_n)
    return normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-30)


class TexturedHand(nn.Module):
    """Textured hand model layer ``M(beta, theta, alpha)`` rendered to an image (thesis section 7.3.2).

    Args:
        hand_model: the posed hand (its data must carry the UV atlas ``uv_coords (T, 2)``, ``uv_faces (F, 3)``,
            as the built-in hand does; the left built-in hand shares the right one's UV space).
        texture_px: texture side ``S`` in texels (config ``texture_px``: tiny 32, smoke 64, full 128).
        light: the fixed point light (default :data:`DEFAULT_LIGHT`).

    Raises:
        ValueError: the model has no UV atlas or ``texture_px < 1``.
    """

    def __init__(self, hand_model: HandModel, texture_px: int, light: PointLight = DEFAULT_LIGHT):
        super().__init__()
        data = hand_model.data
        if data.uv_coords is None or data.uv_faces is None:
            raise ValueError(f"TexturedHand: the hand model {data.source!r} has no UV atlas (uv_coords/uv_faces)")
        if int(texture_px) < 1:
            raise ValueError(f"TexturedHand: texture_px must be >= 1, got {texture_px}")
        self.hand_model = hand_model
        self.texture_px = int(texture_px)
        self.light = light
        dt = hand_model.v_template.dtype
        self.register_buffer("uv_coords", torch.tensor(np.asarray(data.uv_coords), dtype=dt), persistent=False)
        self.register_buffer("uv_faces", torch.tensor(np.asarray(data.uv_faces), dtype=torch.long), persistent=False)
        # (F, 3, 2) UV of every face corner, gathered once
        self.register_buffer("_face_uv", self.uv_coords[self.uv_faces], persistent=False)
        self._faces_np = np.ascontiguousarray(np.asarray(data.f, dtype=np.int64))

    def visibility(
        self, vertices: torch.Tensor, K: torch.Tensor, image_px: int | tuple[int, int], orthographic: bool = False
    ) -> torch.Tensor:
        """Face id of every pixel, without gradient (the vectorised float64 rasteriser, one call per image).

        Args:
            vertices: ``(B, V, 3)`` camera-frame vertices, metres.
            K: ``(B, 3, 3)`` intrinsics, pixels.
            image_px: ``H = W`` or ``(H, W)`` in pixels.
            orthographic: scaled orthographic camera instead of the pinhole.

        Returns:
            ``(B, H, W)`` int64 face ids on ``vertices.device``, -1 on background.
        """
        h, w = _image_size(image_px)
        v_np = vertices.detach().to("cpu", torch.float64).numpy()
        k_np = K.detach().to("cpu", torch.float64).numpy()
        fid = np.stack(
            [
                render_buffers([(v_np[b], self._faces_np)], k_np[b], w, h, orthographic=orthographic).face_id
                for b in range(len(v_np))
            ]
        )
        return torch.from_numpy(fid).to(vertices.device)

    def forward(
        self,
        betas: torch.Tensor | None,
        pose: torch.Tensor | None,
        global_orient: torch.Tensor | None,
        transl: torch.Tensor | None,
        texture: torch.Tensor,
        K: torch.Tensor,
        image_px: int | tuple[int, int],
        light: PointLight | None = None,
        orthographic: bool = False,
        face_id: torch.Tensor | None = None,
    ) -> RenderOutput:
        """Render the textured, shaded hand.

        Args:
            betas: ``(B, K')`` shape coefficients (None: zeros).
            pose: ``(B, 45)`` articulation axis-angle, radians (or the model's PCA pose; None: zeros).
            global_orient: ``(B, 3)`` root axis-angle, radians (None: zeros).
            transl: ``(B, 3)`` translation, metres, camera frame (None: zeros).
            texture: ``(B, S, S, 3)`` RGB albedo in ``[0, 1]`` in the right hand's UV atlas, ``S = texture_px``
                (row 0 = ``v = 1``, :func:`uv_to_grid`); ``(S, S, 3)`` is shared by the batch.
            K: ``(B, 3, 3)`` (or ``(3, 3)``, shared) intrinsics, pixels.
            image_px: ``H = W`` or ``(H, W)`` in pixels.
            light: point light (None: the layer's fixed light).
            orthographic: scaled orthographic camera ``u = fx x + cx`` (the thesis' choice) instead of the pinhole.
            face_id: optional ``(B, H, W)`` face ids to reuse (visibility of an earlier call); None rasterises.

        Returns:
            :class:`RenderOutput` in the hand model's float dtype.

        Raises:
            ValueError: a shape does not match (one line naming the argument).
        """
        model = self.hand_model
        dt, dev = self.uv_coords.dtype, self.uv_coords.device
        s = self.texture_px
        if texture.dim() == 3:
            texture = texture.unsqueeze(0)
        if texture.dim() != 4 or tuple(texture.shape[1:]) != (s, s, 3):
            raise _shape_error("texture", f"(B, {s}, {s}, 3) or ({s}, {s}, 3)", texture)
        K = torch.as_tensor(K, dtype=dt, device=dev)
        if K.dim() == 2:
            K = K.unsqueeze(0)
        if K.dim() != 3 or tuple(K.shape[1:]) != (3, 3):
            raise _shape_error("K", "(B, 3, 3) or (3, 3)", K)
        h, w = _image_size(image_px)
        out = model(betas=betas, pose=pose, global_orient=global_orient, transl=transl)
        verts = out.vertices  # (B, V, 3)
        b = verts.shape[0]
        if texture.shape[0] not in (1, b) or K.shape[0] not in (1, b):
            raise ValueError(f"TexturedHand: batch sizes differ: hand {b}, texture {texture.shape[0]}, K {K.shape[0]}")
        K = K.expand(b, -1, -1)
        texture = texture.to(dt).expand(b, -1, -1, -1)
        if face_id is None:
            face_id = self.visibility(verts, K, (h, w), orthographic)
        elif tuple(face_id.shape) != (b, h, w):
            raise _shape_error("face_id", f"({b}, {h}, {w})", face_id)
        face_id = face_id.to(dev).long()

        # differentiable barycentrics for the fixed visibility, then gather the visible pixels (P of them)
        bary, _ = ray_triangle_torch(face_id, verts, model.faces, K, orthographic)  # (B, H, W, 3)
        flat_fid = face_id.reshape(-1)
        lin = torch.nonzero(flat_fid >= 0).squeeze(1)  # (P,) into B*H*W, ascending
        batch = torch.div(lin, h * w, rounding_mode="floor")
        fid = flat_fid.index_select(0, lin)
        bary_p = bary.reshape(-1, 3).index_select(0, lin).unsqueeze(1)  # (P, 1, 3)

        # per-corner attributes (P, 3, 8) = UV (2), position (3), vertex normal (3); one batched product
        corners = (model.faces.index_select(0, fid) + (batch * verts.shape[1]).unsqueeze(1)).reshape(-1)  # (3P,)
        per_vertex = torch.cat([verts, vertex_normals_torch(verts, model.faces)], -1).reshape(-1, 6)
        attrs = torch.cat(
            [self._face_uv.index_select(0, fid), per_vertex.index_select(0, corners).reshape(-1, 3, 6)], -1
        )
        uv, pos, nrm = torch.bmm(bary_p, attrs).squeeze(1).split([2, 3, 3], dim=-1)  # pos: camera frame, m
        nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-30)

        albedo = self._sample(texture, uv, batch)  # (P, 3)
        light = self.light if light is None else light
        to_light = torch.as_tensor(light.position, dtype=dt, device=dev) - pos
        to_light = to_light / to_light.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        lambert = (nrm * to_light).sum(-1).clamp_min(0.0)
        colour = albedo * (light.ambient + light.diffuse * lambert).unsqueeze(-1)  # (P, 3)
        image = colour.new_zeros(b * h * w, 3).index_copy(0, lin, colour).reshape(b, h, w, 3)
        return RenderOutput(image=image, mask=face_id >= 0, face_id=face_id, bary=bary)

    @staticmethod
    def _sample(texture: torch.Tensor, uv: torch.Tensor, batch: torch.Tensor) -> torch.Tensor:
        """Bilinear texture colours ``(P, 3)`` of ``P`` pixels with UVs ``(P, 2)`` in images ``batch (P,)``.

        The pixels of each image are packed into one row of a ``(B, 1, P_max)`` sampling grid, so only covered
        pixels are sampled (border texels repeated outside the atlas).
        """
        b = texture.shape[0]
        p = uv.shape[0]
        counts = torch.bincount(batch, minlength=b)
        p_max = int(counts.max()) if p else 0
        start = torch.cumsum(counts, 0) - counts
        slot = torch.arange(p, device=uv.device) - start.index_select(0, batch)
        flat = batch * p_max + slot  # (P,) into B * P_max
        grid = uv.new_zeros(b * max(p_max, 1), 2).index_copy(0, flat, uv_to_grid(uv)).reshape(b, 1, -1, 2)
        sampled = F.grid_sample(
            texture.permute(0, 3, 1, 2), grid, mode="bilinear", padding_mode="border", align_corners=False
        )  # (B, 3, 1, P_max)
        return sampled[:, :, 0].permute(0, 2, 1).reshape(-1, 3).index_select(0, flat)


def photometric_loss(image: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Self-supervised photometric loss, Eq. 7.7: mean over the hand's pixels of the colour distance.

    ``L_photo = 1 / |Gamma| * sum_{(u, v) in Gamma} || render(M(beta, theta, alpha))(u, v) - I(u, v) ||_2``,
    the (unsquared) Euclidean norm of the RGB difference, ``Gamma`` = the pixels the estimated hand mesh
    projects to (``RenderOutput.mask``), pooled over the batch. An empty ``Gamma`` gives 0 (still in the graph).
    At a zero difference the norm's subgradient 0 is used (no NaN).

    Args:
        image: ``(B, H, W, 3)`` rendered colours (``RenderOutput.image``).
        target: ``(B, H, W, 3)`` input image ``I``, float, same range as the texture (``[0, 1]``).
        mask: ``(B, H, W)`` bool ``Gamma``.

    Returns:
        Scalar tensor (colour units: ``[0, 1]`` RGB distance).

    Raises:
        ValueError: shapes do not match.
    """
    if image.dim() != 4 or image.shape[-1] != 3:
        raise ValueError(f"photometric_loss: image must have shape (B, H, W, 3), got {tuple(image.shape)}")
    if tuple(target.shape) != tuple(image.shape):
        raise ValueError(f"photometric_loss: target shape {tuple(target.shape)} != image shape {tuple(image.shape)}")
    if tuple(mask.shape) != tuple(image.shape[:3]):
        raise ValueError(f"photometric_loss: mask must have shape {tuple(image.shape[:3])}, got {tuple(mask.shape)}")
    sel = mask.to(image.dtype)
    dist = torch.linalg.vector_norm(image - target.to(image.dtype), dim=-1)  # (B, H, W)
    return (dist * sel).sum() / sel.sum().clamp_min(1.0)  # Eq. 7.7; 0 for an empty Gamma
