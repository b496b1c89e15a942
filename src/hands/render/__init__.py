"""Rendering by ray casting: depth, face-id, hand-label and barycentric buffers, attributes, gradients.

``render_buffers`` (a numpy z-buffer rasteriser by default, or ray casting with Embree) decides visibility;
``interpolate`` / ``uv_lookup`` turn the buffers into dense-matching colours, relative depth, normals or textures
(Eq. 3.12); the ``*_torch`` functions recompute the same quantities in torch for fixed visibility, with gradients
to vertices, attributes, textures (Eq. 7.7).
The torch functions are imported lazily so that ``import hands.render`` does not import torch.
"""

from __future__ import annotations

from typing import Any

from hands.render.attributes import (
    bilinear_sample,
    composite,
    interpolate,
    unproject_depth,
    uv_lookup,
    vertex_normals,
)
from hands.render.raycast import (
    BACKENDS,
    RenderBuffers,
    available_backends,
    camera_rays,
    first_hit,
    moller_trumbore,
    render_buffers,
)

_TORCH = ("interpolate_torch", "ray_triangle_torch", "render_depth_torch", "texture_sample_torch")

__all__ = [
    "BACKENDS",
    "RenderBuffers",
    "available_backends",
    "bilinear_sample",
    "camera_rays",
    "composite",
    "first_hit",
    "interpolate",
    "moller_trumbore",
    "render_buffers",
    "unproject_depth",
    "uv_lookup",
    "vertex_normals",
    *_TORCH,
]


def __getattr__(name: str) -> Any:
    if name in _TORCH:
        from hands.render import differentiable

        return getattr(differentiable, name)
    raise AttributeError(f"module 'hands.render' has no attribute {name!r}")
