"""One pixel convention (integer pixel centres) across camera, ray caster, depth crop and quadtree.

A 3-D point is projected (``hands.models.camera.project``), a small sphere is ray cast around it
(``hands.render.render_buffers``), and its quadtree Gaussians (``hands.data.quadtree``) are found: their
area-weighted mean centre is the sphere's image centre. All three agree within 0.1 px, in the full image and in
the pre-processed crop (``hands.data.depth``). With "pixel i covers [i, i+1)" anywhere they are 0.5 px apart.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hands.data.depth import keypoints_to_crop, preprocess_depth
from hands.data.quadtree import quadtree_gaussians, quadtree_gaussians_batch
from hands.models.camera import project
from hands.render import render_buffers

K = np.array([[588.03, 0.0, 320.0], [0.0, 587.07, 240.0], [0.0, 0.0, 1.0]])
SPHERE = trimesh.creation.icosphere(subdivisions=5, radius=0.025)  # ~27 px radius in the image
BALL = trimesh.creation.icosphere(subdivisions=5, radius=0.05)  # ~21 px radius in a 128 px crop at 0.55 m


def _gaussian_centre(centres: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """Area-weighted mean of the quadtree cell centres, ``(2,)`` px."""
    w = (2.0 * sigmas) ** 2
    return (centres * w[:, None]).sum(0) / w.sum()


@pytest.mark.parametrize("point", [[0.0022, -0.0017, 0.55], [-0.0035, 0.0043, 0.6]])
def test_projection_ray_caster_and_quadtree_agree_in_the_image(point):
    X = np.array(point)
    uv = project(X, K)
    assert np.abs(uv - np.round(uv)).min() > 0.1  # a fractional pixel position
    depth_mm = render_buffers([(SPHERE.vertices + X, SPHERE.faces)], K, 640, 480).depth * 1000.0
    g = quadtree_gaussians(depth_mm)
    np.testing.assert_allclose(_gaussian_centre(g.centres, g.sigmas), uv, atol=0.1)
    rows, cols = np.nonzero(depth_mm > 0)  # the sphere's pixels, centres at integers
    np.testing.assert_allclose([cols.mean(), rows.mean()], uv, atol=0.1)


def test_projection_ray_caster_and_quadtree_agree_in_the_crop():
    X = np.array([0.0022, -0.0017, 0.55])
    full = render_buffers([(BALL.vertices + X, BALL.faces)], K, 640, 480).depth * 1000.0
    offsets = np.random.default_rng(0).uniform(-0.015, 0.015, (12, 3)) * [1.0, 1.0, 0.0]
    errors = []
    for k, off in enumerate(offsets):  # cubes not centred on the sphere
        crop = preprocess_depth(full, K, X + off, recentre=False)
        uv_crop = keypoints_to_crop(X, crop.transform)[:2]
        np.testing.assert_allclose(project(X, crop.transform.K_crop), uv_crop, atol=1e-9)  # one crop intrinsics
        resampled = np.where(crop.depth < 1.0, crop.transform.centre_mm + crop.depth * 150.0, 0.0)
        g = quadtree_gaussians_batch(resampled[None], n_max=2048)
        errors.append(_gaussian_centre(g.centres[0][g.mask[0]], g.sigmas[0][g.mask[0]]) - uv_crop)
        if k < 2:  # the sphere ray cast straight into the crop (as the synthetic data are made)
            direct = render_buffers([(BALL.vertices + X, BALL.faces)], crop.transform.K_crop, 128, 128).depth
            gd = quadtree_gaussians(direct * 1000.0)
            np.testing.assert_allclose(_gaussian_centre(gd.centres, gd.sigmas), uv_crop, atol=0.1)
    # nearest-neighbour resampling (a crop pixel is ~2.3 image pixels) jitters each crop by up to ~0.15 px;
    # on average over the crops the sphere sits where the point projects (a half-pixel slip is ~0.2 px here)
    errors = np.array(errors)
    assert np.abs(errors).max() < 0.2, errors
    assert np.abs(errors.mean(0)).max() < 0.1, errors.mean(0)
