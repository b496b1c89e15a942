"""Tests of hands.render.raycast on trimesh primitives with hand-computed depths, areas and pixels."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hands.models.camera import depth_to_points, project
from hands.render import (
    available_backends,
    camera_rays,
    first_hit,
    render_buffers,
    unproject_depth,
)


def _k(f: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def _box(extents, center):
    m = trimesh.creation.box(extents=extents)
    return np.asarray(m.vertices) + np.asarray(center), np.asarray(m.faces)


def _face_normals(v, f):
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_box_front_face_depth_and_pixels():
    # front face of a 0.2 x 0.2 x 0.1 box at z = 0.5; f = 100 -> |u - cx| < 100 * 0.1 / 0.5 = 20 px
    v, f = _box((0.2, 0.2, 0.1), (0.0, 0.0, 0.55))
    K = _k(100.0, 31.7, 32.3)
    b = render_buffers([(v, f)], K, 64, 64)
    cols = np.arange(64)
    rows = np.arange(64)
    expected = (np.abs(rows - 32.3)[:, None] < 20) & (np.abs(cols - 31.7)[None, :] < 20)
    assert expected.sum() == 40 * 40
    np.testing.assert_array_equal(b.mask, expected)
    # depth is the camera-frame z (the plane z = 0.5), not the ray length, also at off-axis pixels
    np.testing.assert_allclose(b.depth[expected], 0.5, atol=1e-12)
    assert (b.depth[~expected] == 0).all() and (b.face_id[~expected] == -1).all()
    assert (b.mesh_id[expected] == 0).all() and (b.mesh_id[~expected] == -1).all()
    # every visible face is on the front side (outward normal -z, towards the camera)
    normals = _face_normals(v, f)[b.face_id[expected]]
    np.testing.assert_allclose(normals, np.tile([0.0, 0.0, -1.0], (len(normals), 1)), atol=1e-12)


def test_tilted_plane_depth_matches_hand_computed():
    # plane z = 0.5 + 0.3 x: along the ray (x, y, z) = z * ((c - cx) / f, ., 1), z = 0.5 / (1 - 0.3 (c - cx) / f)
    x = np.array([-0.3, 0.3, 0.3, -0.3])
    y = np.array([-0.3, -0.3, 0.3, 0.3])
    v = np.stack([x, y, 0.5 + 0.3 * x], axis=1)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    K = _k(80.0, 20.0, 16.0)
    b = render_buffers([(v, f)], K, 40, 32)
    assert b.mask.all()
    c = np.arange(40)
    expected = 0.5 / (1.0 - 0.3 * (c - 20.0) / 80.0)
    np.testing.assert_allclose(b.depth, np.broadcast_to(expected, (32, 40)), rtol=1e-12)


def test_bary_sums_to_one_and_reproduces_hit_point():
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    v = np.asarray(m.vertices) + [0.01, -0.02, 0.4]
    f = np.asarray(m.faces)
    K = _k(150.0, 32.0, 30.0)
    b = render_buffers([(v, f)], K, 64, 60)
    assert b.mask.sum() > 500
    bary = b.bary[b.mask]
    np.testing.assert_allclose(bary.sum(-1), 1.0, atol=1e-12)
    assert bary.min() > -1e-6 and bary.max() < 1 + 1e-6
    assert (b.bary[~b.mask] == 0).all()
    points = np.einsum("pk,pkc->pc", bary, v[f[b.face_id[b.mask]]])
    np.testing.assert_allclose(points, unproject_depth(b.depth, K)[b.mask], atol=1e-12)
    # the rendered depth image is consistent with the camera layer's back-projection (same pixel centres)
    np.testing.assert_allclose(depth_to_points(b.depth, K), points, atol=1e-12)
    # the hit point lies on the sphere's visible (front) half: inscribed polyhedron, so r * cos(edge) < |p| <= r
    dist = np.linalg.norm(points - [0.01, -0.02, 0.4], axis=1)
    assert (dist <= 0.05 + 1e-9).all() and (dist > 0.045).all()
    assert (points[:, 2] < 0.4 + 0.01).all()


def test_two_meshes_nearer_wins_and_mesh_id():
    near = _box((0.1, 0.1, 0.02), (-0.03, 0.0, 0.40))  # front at z = 0.39, spans x in [-0.08, 0.02]
    far = _box((0.1, 0.1, 0.02), (0.03, 0.0, 0.50))  # front at z = 0.49, spans x in [-0.02, 0.08]
    K = _k(200.0, 40.0, 40.0)
    b = render_buffers([near, far], K, 80, 80)
    assert set(np.unique(b.mesh_id)) == {-1, 0, 1}
    np.testing.assert_allclose(b.depth[b.mesh_id == 0], 0.39, atol=1e-12)
    np.testing.assert_allclose(b.depth[b.mesh_id == 1], 0.49, atol=1e-12)
    # the centre column sees both boxes' footprints: the nearer one wins
    assert b.mesh_id[40, 40] == 0
    # face ids index each mesh's own faces (both boxes have 12)
    assert b.face_id.max() < 12 and (b.face_id[b.mask] >= 0).all()
    # swapping the order swaps the labels and nothing else
    s = render_buffers([far, near], K, 80, 80)
    np.testing.assert_array_equal(s.mesh_id[b.mask], 1 - b.mesh_id[b.mask])
    np.testing.assert_array_equal(s.face_id, b.face_id)
    np.testing.assert_array_equal(s.depth, b.depth)
    np.testing.assert_array_equal(b.face_id_of(1)[b.mesh_id != 1], -1)


def test_sphere_silhouette_area():
    r, z, f = 0.05, 0.5, 200.0
    m = trimesh.creation.icosphere(subdivisions=4, radius=r)
    v = np.asarray(m.vertices) + [0.0, 0.0, z]
    b = render_buffers([(v, np.asarray(m.faces))], _k(f, 63.5, 63.5), 128, 128)
    expected = np.pi * r**2 * f**2 / z**2  # 1256.6 px; the exact perspective disc is 1 % larger
    assert abs(b.mask.sum() / expected - 1.0) < 0.03


def test_pixel_convention_matches_camera_project():
    # a pixel is covered iff its centre lies inside the triangle projected by hands.models.camera.project
    v = np.array([[-0.05, -0.04, 0.5], [0.06, -0.03, 0.6], [0.0, 0.07, 0.55]])
    K = _k(120.0, 15.3, 14.6)
    b = render_buffers([(v, np.array([[0, 1, 2]]))], K, 32, 30)
    uv = project(v, K)
    rr, cc = np.mgrid[0:30, 0:32]
    p = np.stack([cc, rr], -1).astype(float)

    def edge(a, c):  # signed area of (a, c, p)
        return (c[0] - a[0]) * (p[..., 1] - a[1]) - (c[1] - a[1]) * (p[..., 0] - a[0])

    e = np.stack([edge(uv[0], uv[1]), edge(uv[1], uv[2]), edge(uv[2], uv[0])])
    inside = (e > 0).all(0) | (e < 0).all(0)
    margin = np.abs(e).min(0) > 1e-6
    assert inside.sum() > 50
    np.testing.assert_array_equal(b.mask[margin], inside[margin])
    # a vertex's own pixel (rounded projection) is covered when the vertex is interior to a larger mesh:
    u0, v0 = project(np.array([0.0, 0.0, 0.5]), K)
    assert b.mask[int(round(v0)), int(round(u0))]


def test_near_and_far_clipping():
    v, f = _box((0.2, 0.2, 0.1), (0.0, 0.0, 0.55))  # front z = 0.5, back z = 0.6
    K = _k(100.0, 16.0, 16.0)
    full = render_buffers([(v, f)], K, 32, 32)
    cut = render_buffers([(v, f)], K, 32, 32, near=0.55)
    # faces are two-sided: cutting the front away reveals the inside of the back face at z = 0.6
    np.testing.assert_allclose(cut.depth[full.mask & cut.mask], 0.6, atol=1e-12)
    assert cut.mask[16, 16]
    gone = render_buffers([(v, f)], K, 32, 32, far=0.45)
    assert not gone.mask.any()
    kept = render_buffers([(v, f)], K, 32, 32, near=0.1, far=0.65)
    np.testing.assert_array_equal(kept.depth, full.depth)


def test_orthographic_box():
    # scaled orthographic: u = fx x + cx with fx = 200 px/m -> |x| < 0.1 m is |u - cx| < 20 px
    v, f = _box((0.2, 0.2, 0.1), (0.0, 0.0, 0.55))
    K = _k(200.0, 31.7, 32.3)
    b = render_buffers([(v, f)], K, 64, 64, orthographic=True)
    cols = np.arange(64)
    rows = np.arange(64)
    expected = (np.abs(rows - 32.3)[:, None] < 20) & (np.abs(cols - 31.7)[None, :] < 20)
    np.testing.assert_array_equal(b.mask, expected)
    np.testing.assert_allclose(b.depth[expected], 0.5, atol=1e-12)


@pytest.mark.parametrize("backend", [b for b in available_backends() if b != "embree"])
def test_backends_agree_with_embree(backend):
    if "embree" not in available_backends():
        pytest.skip("embreex not installed")
    m = trimesh.creation.icosphere(subdivisions=1, radius=0.04)
    v = np.asarray(m.vertices) + [0.005, 0.003, 0.3]
    f = np.asarray(m.faces)
    K = _k(100.0, 12.2, 11.9)
    ref = render_buffers([(v, f)], K, 24, 24, backend="embree")
    got = render_buffers([(v, f)], K, 24, 24, backend=backend)
    np.testing.assert_array_equal(got.mask, ref.mask)
    same = got.face_id == ref.face_id
    assert same.mean() > 0.99  # a pixel ray exactly on a shared edge may pick either face
    np.testing.assert_allclose(got.depth, ref.depth, atol=1e-9)


def test_numpy_raster_with_mesh_behind_camera_and_brute_force_first_hit():
    if "embree" not in available_backends():
        pytest.skip("embreex not installed")
    # a long box from z = -0.2 (behind the camera) to z = 0.6, seen from inside plus a sphere in front
    box = _box((0.3, 0.3, 0.8), (0.05, 0.0, 0.2))
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    ball = (np.asarray(m.vertices) + [0.0, 0.01, 0.3], np.asarray(m.faces))
    K = _k(40.0, 15.6, 16.3)
    for ortho in (False, True):
        ref = render_buffers([box, ball], K, 32, 32, orthographic=ortho, backend="embree")
        got = render_buffers([box, ball], K, 32, 32, orthographic=ortho, backend="numpy")
        assert ref.mask.sum() > 100
        np.testing.assert_array_equal(got.mesh_id, ref.mesh_id)
        np.testing.assert_allclose(got.depth, ref.depth, atol=1e-9)
    origins, dirs = camera_rays(K, 32, 32)
    v, f = ball
    brute = first_hit(v, f, origins, dirs, backend="numpy")
    bvh = first_hit(v, f, origins, dirs, backend="embree")
    assert (brute >= 0).sum() > 20 and (brute == bvh).mean() > 0.99


def test_camera_rays_cached_and_read_only():
    K = _k(50.0, 8.0, 6.0)
    o1, d1 = camera_rays(K, 16, 12)
    o2, d2 = camera_rays(K.copy(), 16, 12)
    assert d1 is d2 and o1 is o2
    assert d1.shape == (16 * 12, 3) and not d1.flags.writeable
    np.testing.assert_array_equal(d1[:, 2], 1.0)
    # row-major pixel order: ray index r * W + c points at pixel (r, c)
    np.testing.assert_allclose(project(d1[5 * 16 + 3], K), [3, 5])


def test_empty_scene_and_miss():
    K = _k(50.0, 8.0, 8.0)
    b = render_buffers([], K, 16, 16)
    assert not b.mask.any() and b.bary.shape == (16, 16, 3)
    v, f = _box((0.1, 0.1, 0.1), (0.0, 0.0, -1.0))  # behind the camera
    assert not render_buffers([(v, f)], K, 16, 16).mask.any()
    assert (first_hit(v, f, np.zeros((3, 3)), np.tile([0.0, 0.0, 1.0], (3, 1))) == -1).all()


def test_bad_arguments():
    v, f = _box((0.1, 0.1, 0.1), (0.0, 0.0, 1.0))
    K = _k(50.0, 8.0, 8.0)
    with pytest.raises(ValueError, match="K must have shape"):
        render_buffers([(v, f)], K[:2], 16, 16)
    with pytest.raises(ValueError, match="faces index outside"):
        render_buffers([(v, f + 100)], K, 16, 16)
    with pytest.raises(ValueError, match=r"vertices must have shape \(V, 3\)"):
        render_buffers([(v[:, :2], f)], K, 16, 16)
    with pytest.raises(ValueError, match="sequence of"):
        render_buffers((v, f), K, 16, 16)
    with pytest.raises(ValueError, match="backend"):
        render_buffers([(v, f)], K, 16, 16, backend="opengl")


def test_docstring_examples_and_trimesh_input():
    import doctest

    import hands.render.attributes
    import hands.render.raycast

    for module in (hands.render.raycast, hands.render.attributes):
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.attempted > 0 and result.failed == 0
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.1))
    box.apply_translation([0.0, 0.0, 0.55])
    b = render_buffers([box], _k(100.0, 31.5, 31.5), 64, 64)
    assert b.mask.sum() == 1600


@pytest.mark.parametrize("backend", available_backends())
def test_mesh_outside_the_image(backend):
    v, f = _box((0.1, 0.1, 0.1), (-2.0, -2.0, 1.0))  # projects far to the top-left of the image
    b = render_buffers([(v, f)], _k(50.0, 8.0, 8.0), 16, 16, backend=backend)
    assert not b.mask.any()


def test_import_does_not_load_torch():
    import subprocess
    import sys

    code = "import sys, hands.render; assert 'torch' not in sys.modules; hands.render.interpolate_torch"
    subprocess.run([sys.executable, "-c", code], check=True)
